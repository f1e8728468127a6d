"""File decoding with checks: images, 16-bit maps and velodyne scans (OpenCV + numpy).

cv2.imread returns None for an unreadable file but silently decodes a truncated JPEG (grey
rows, a warning on stderr); the end-of-image markers are therefore checked before decoding.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
import threading
from typing import Dict, FrozenSet

import cv2
import numpy as np

from jaxdepth.data.errors import DataError, ImageError, MissingFrameError

_JPEG_SOI, _JPEG_EOI = b"\xff\xd8", b"\xff\xd9"
_PNG_SIG, _PNG_IEND = b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82"


def _read_bytes(path) -> np.ndarray:
    try:
        return np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise MissingFrameError("file not found", path) from None
    except OSError as err:
        raise ImageError(f"cannot read ({err.strerror})", path) from None


def check_complete(buf: np.ndarray, path) -> None:
    """Raises ImageError if a JPEG / PNG byte string lacks its end marker (truncated file)."""
    head, tail = buf[:8].tobytes(), buf[-64:].tobytes()
    if buf.size == 0:
        raise ImageError("empty file", path)
    if head.startswith(_JPEG_SOI):
        if _JPEG_EOI not in tail.rstrip(b"\x00\r\n "):
            raise ImageError("truncated JPEG (no end-of-image marker)", path)
    elif head.startswith(_PNG_SIG):
        if _PNG_IEND not in tail:
            raise ImageError("truncated PNG (no IEND chunk)", path)


def read_rgb(path) -> np.ndarray:
    """(H, W, 3) uint8 RGB; ImageError / MissingFrameError naming the file."""
    path = os.fspath(path)
    buf = _read_bytes(path)
    check_complete(buf, path)
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if img is None:
        raise ImageError("not a decodable image", path)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_uint16_png(path) -> np.ndarray:
    """(H, W) uint16 map (KITTI depth PNGs store metres * 256)."""
    path = os.fspath(path)
    buf = _read_bytes(path)
    check_complete(buf, path)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ImageError("not a decodable PNG", path)
    if img.ndim != 2 or img.dtype != np.uint16:
        raise ImageError(f"expected a single-channel 16-bit PNG, got {img.dtype} "
                         f"{img.shape}", path)
    return img


def read_depth_png(path) -> np.ndarray:
    """KITTI depth PNG -> (H, W) float32 metres, 0 where unknown."""
    return read_uint16_png(path).astype(np.float32) / 256.0


def read_label_png(path) -> np.ndarray:
    """(H, W) int32 ids from an 8- or 16-bit single-channel PNG."""
    path = os.fspath(path)
    buf = _read_bytes(path)
    check_complete(buf, path)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 2:
        raise ImageError("expected a single-channel PNG of ids", path)
    return img.astype(np.int32)


def read_velodyne(path) -> np.ndarray:
    """KITTI velodyne scan: (N, 4) float32 x, y, z, reflectance (velodyne frame)."""
    path = os.fspath(path)
    buf = _read_bytes(path)
    if buf.size % 16:
        raise DataError(f"velodyne scan has {buf.size} bytes, not a multiple of 16 "
                        "(4 float32 per point): truncated?", path)
    return buf.view(np.float32).reshape(-1, 4)


class DirCache:
    """Thread-safe cache of directory listings, so existence checks over a 40k-line split cost
    one listdir per folder instead of a stat per file."""

    def __init__(self):
        self._lock = threading.Lock()
        self._dirs: Dict[str, FrozenSet[str]] = {}

    def exists(self, path) -> bool:
        folder, name = os.path.split(os.fspath(path))
        with self._lock:
            names = self._dirs.get(folder)
        if names is None:
            try:
                names = frozenset(os.listdir(folder))
            except OSError:
                names = frozenset()
            with self._lock:
                self._dirs[folder] = names
        return name in names


@contextlib.contextmanager
def atomic_open(path: str, mode: str = "w"):
    """A file object for writing `path` through a temporary file beside it, renamed over `path`
    when the block ends without error (removed otherwise): a reader, or a crash, never sees a
    half-written file. The temporary is ``.<name>.<random>`` in the same folder."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix="." + os.path.basename(path) + ".")
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)          # mkstemp's 0600 -> what open() would give
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
