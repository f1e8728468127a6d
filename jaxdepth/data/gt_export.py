"""Ground-truth depth for KITTI evaluation, in Monodepth2's `gt_depths.npz` format.

Velodyne ground truth (Eigen protocol, as Monodepth2's export_gt_depth.py): the scan of each
split line is projected into camera 2 *always* (whatever the line's side) with
P_rect_02 · R_rect_00 · [R | T]_velo_to_cam; points with velodyne x < 0 are dropped; depth is
the point's forward distance (velodyne x); the pixel is round(coordinate) - 1 (the devkit's
MATLAB indexing, with numpy's round-half-to-even as in Monodepth2); points outside the image
are dropped; where several points land in one pixel the nearest is kept. Maps have the native
size S_rect_02 of the drive and are 0 where no point lands.

Improved ground truth (eigen_benchmark): `<drive>/proj_depth/groundtruth/image_02/<frame>.png`
as uint16 metres * 256.
"""
from __future__ import annotations

import io as io_lib
import os
import pickle
import zipfile
from typing import Dict, List, Sequence, Tuple

import numpy as np

try:  # numpy >= 2
    from numpy._core.multiarray import _reconstruct
except ImportError:  # numpy 1.x
    from numpy.core.multiarray import _reconstruct

from jaxdepth.data import calib as calib_lib
from jaxdepth.data import io
from jaxdepth.data.errors import DataError
from jaxdepth.data.splits import SplitLine, read_split_file, shipped_split_file

# The reference numbers of the literature use these ground truths per named split.
DEFAULT_GT = {"eigen": "velodyne", "eigen_benchmark": "improved"}


def velo_to_image_matrix(P_rect: np.ndarray, R_rect_00: np.ndarray,
                         velo_to_cam: np.ndarray) -> np.ndarray:
    """(3, 4) projection of homogeneous velodyne points into a rectified camera's pixels."""
    R = np.eye(4)
    R[:3, :3] = R_rect_00
    return P_rect @ R @ velo_to_cam


def project_velodyne(points: np.ndarray, P_velo_to_img: np.ndarray,
                     image_shape: Tuple[int, int], vel_depth: bool = True) -> np.ndarray:
    """Sparse depth map from a scan.

    points: (N, >=3) velodyne x, y, z (reflectance ignored); P_velo_to_img: (3, 4);
    image_shape: (H, W). Depth is the velodyne forward distance x (vel_depth=True, the Eigen
    protocol) or the projected camera z (vel_depth=False; ~0.27 m less on KITTI's rig).
    Returns (H, W) float32, 0 where no point lands.
    """
    height, width = int(image_shape[0]), int(image_shape[1])
    pts = np.asarray(points, np.float64)[:, :3]
    pts = pts[pts[:, 0] >= 0]
    proj = np.concatenate([pts, np.ones((pts.shape[0], 1))], axis=1) @ P_velo_to_img.T
    # Points at or behind the image plane (z <= 0) would divide into mirrored pixels; with
    # x >= 0 they only occur within centimetres of the scanner, never in real scans.
    front = proj[:, 2] > 0
    proj = proj[front]
    depth = pts[front, 0] if vel_depth else proj[:, 2]
    u = np.round(proj[:, 0] / proj[:, 2]) - 1
    v = np.round(proj[:, 1] / proj[:, 2]) - 1
    inside = (u >= 0) & (v >= 0) & (u < width) & (v < height)
    u, v, depth = u[inside].astype(np.int64), v[inside].astype(np.int64), depth[inside]
    flat = v * width + u
    order = np.lexsort((depth, flat))          # by pixel, nearest point first
    flat, depth = flat[order], depth[order]
    first = np.ones(flat.shape, bool)
    first[1:] = flat[1:] != flat[:-1]
    out = np.zeros(height * width, np.float32)
    out[flat[first]] = depth[first]
    return out.reshape(height, width)


def _date_calib(data_path: str, date: str, cache: Dict) -> Tuple[np.ndarray, Tuple[int, int]]:
    """(P_velo_to_img for camera 2, (H, W) = S_rect_02 reversed) of one recording date."""
    if date not in cache:
        c2c_path = os.path.join(data_path, date, "calib_cam_to_cam.txt")
        v2c_path = os.path.join(data_path, date, "calib_velo_to_cam.txt")
        c2c = calib_lib.read_calib_file(c2c_path)
        P = calib_lib.calib_matrix(c2c, "P_rect_02", (3, 4), c2c_path)
        R0 = calib_lib.calib_matrix(c2c, "R_rect_00", (3, 3), c2c_path)
        w, h = calib_lib.calib_matrix(c2c, "S_rect_02", (2,), c2c_path)
        v2c = calib_lib.rigid_from_RT(calib_lib.read_calib_file(v2c_path), v2c_path)
        cache[date] = (velo_to_image_matrix(P, R0, v2c), (int(h), int(w)))
    return cache[date]


def velodyne_depth(data_path: str, line: SplitLine, cache: Dict = None,
                   vel_depth: bool = True) -> np.ndarray:
    """Velodyne ground truth of one split line (camera 2, native size)."""
    cache = {} if cache is None else cache
    date = line.folder.split("/")[0]
    P, shape = _date_calib(data_path, date, cache)
    scan = os.path.join(data_path, line.folder, "velodyne_points", "data",
                        f"{line.frame_index:010d}.bin")
    points = io.read_velodyne(scan)
    if not len(points):
        raise DataError("velodyne scan has no point (0 bytes)", scan)
    depth = project_velodyne(points, P, shape, vel_depth)
    if not _has_valid_pixel(depth):
        # An empty map would be written and only fail (without a file name) at evaluation.
        raise DataError(f"none of the {len(points)} points of the velodyne scan lands in "
                        f"camera 2's {shape[1]}x{shape[0]} image with a finite depth > 0",
                        scan)
    return depth


def _has_valid_pixel(depth: np.ndarray) -> bool:
    return bool(np.any(np.isfinite(depth) & (depth > 0)))


def check_gt_maps(depths: Sequence[np.ndarray], lines: Sequence[SplitLine], source: str
                  ) -> None:
    """DataError naming `source` (the ground-truth file) and the split line of the first
    map without a valid (finite, > 0) pixel, or when maps and lines differ in number."""
    if len(depths) != len(lines):
        raise DataError(f"{len(depths)} ground-truth maps for {len(lines)} split lines "
                        f"({lines[0].source if lines else 'no split line'})", source)
    for i, (depth, line) in enumerate(zip(depths, lines)):
        if not _has_valid_pixel(np.asarray(depth)):
            raise DataError(f"map {i} (split line {line.source}:{line.line} '{line}') has no "
                            "valid ground-truth pixel", source)


def improved_depth(data_path: str, line: SplitLine) -> np.ndarray:
    """KITTI's improved (annotated) ground truth of one split line, camera 2."""
    path = os.path.join(data_path, line.folder, "proj_depth", "groundtruth", "image_02",
                        f"{line.frame_index:010d}.png")
    return io.read_depth_png(path)


def export_gt_depths(data_path, lines: Sequence[SplitLine], gt: str = "velodyne"
                     ) -> List[np.ndarray]:
    """One (H, W) float32 ground-truth map per split line, in split order."""
    if gt not in ("velodyne", "improved"):
        raise ValueError(f"gt must be 'velodyne' or 'improved', got {gt!r}")
    data_path, cache = os.fspath(data_path), {}
    out = []
    for line in lines:
        try:
            if gt == "velodyne":
                out.append(velodyne_depth(data_path, line, cache))
            else:
                out.append(improved_depth(data_path, line))
                if not _has_valid_pixel(out[-1]):
                    raise DataError("ground-truth PNG has no valid pixel (all 0)", os.path.join(
                        data_path, line.folder, "proj_depth", "groundtruth", "image_02",
                        f"{line.frame_index:010d}.png"))
        except DataError as err:
            # Re-raised with the split line that asked for the file.
            raise type(err)(f"{line}: {err}", line.source, line.line) from err
    return out


def save_gt_depths(path, depths: Sequence[np.ndarray]) -> None:
    """Writes Monodepth2's format: `data` = 1-D object array, one depth map per line."""
    data = np.empty(len(depths), dtype=object)
    for i, d in enumerate(depths):
        data[i] = np.asarray(d, np.float32)
    path = os.path.abspath(os.fspath(path))
    if not path.endswith(".npz"):
        path += ".npz"             # what np.savez_compressed(name) does
    # temp file + rename: an interrupted export never leaves a truncated .npz at `path`
    with io.atomic_open(path, "wb") as fh:   # a file object: np.savez would append '.npz' to a name
        np.savez_compressed(fh, data=data)


class _NumpyOnlyUnpickler(pickle.Unpickler):
    """Unpickles numpy arrays and nothing else.

    An object array in a .npy is a pickle, and a pickle can name any callable (an element
    whose `__reduce__` returns `(os.system, ...)` runs it on load). Only the three globals
    numpy writes for arrays of arrays are resolved, to numpy's own objects (whatever module
    name the file spells: numpy.core in numpy 1.x files, numpy._core in 2.x); every other
    global is refused before anything is called."""

    _ALLOWED = {("numpy.core.multiarray", "_reconstruct"),
                ("numpy._core.multiarray", "_reconstruct"),
                ("numpy", "ndarray"), ("numpy", "dtype")}

    def find_class(self, module, name):
        if (module, name) not in self._ALLOWED:
            raise pickle.UnpicklingError(f"refused to load '{module}.{name}'")
        if name == "_reconstruct":
            return _reconstruct
        return getattr(np, name)


def _read_npy(f) -> np.ndarray:
    """One .npy member: plain arrays by numpy (no pickle), object arrays by the restricted
    unpickler."""
    version = np.lib.format.read_magic(f)
    if version == (1, 0):
        _, _, dtype = np.lib.format.read_array_header_1_0(f)
    else:
        _, _, dtype = np.lib.format.read_array_header_2_0(f)
    if not dtype.hasobject:
        f.seek(0)
        return np.lib.format.read_array(f, allow_pickle=False)
    obj = _NumpyOnlyUnpickler(f, encoding="latin1").load()
    if not isinstance(obj, np.ndarray):
        raise pickle.UnpicklingError(f"holds a {type(obj).__name__}, not an array")
    return obj


def load_gt_depths(path) -> List[np.ndarray]:
    """Reads a `gt_depths.npz` (jaxdepth's or Monodepth2's) into a list of (H, W) float32.

    `data` is either an (N, H, W) array or Monodepth2's 1-D object array of per-image maps
    (a pickle inside the npz); the latter is read without executing anything it names
    (`_NumpyOnlyUnpickler`), so a crafted file is refused, not run."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise DataError("no such ground-truth file (export one with bin/export_gt_depth.py)",
                        path)
    try:
        with zipfile.ZipFile(path) as z:
            member = "data.npy"
            if member not in z.namelist():
                raise DataError(f"no 'data' array (holds {sorted(z.namelist())[:5]}); "
                                "expected Monodepth2's gt_depths.npz format", path)
            with z.open(member) as f:
                data = _read_npy(io_lib.BytesIO(f.read()))
    except (pickle.UnpicklingError, zipfile.BadZipFile, ValueError, EOFError, TypeError,
            AttributeError) as err:
        if isinstance(err, DataError):
            raise
        raise DataError(f"not a ground-truth depth file this loader accepts ({err}); only "
                        "numpy arrays are read from it, nothing it names is run. Re-export it "
                        "with bin/export_gt_depth.py", path) from None
    maps = list(data) if data.ndim in (1, 3) else None
    if maps is None or not all(isinstance(d, np.ndarray) and d.ndim == 2
                               and d.dtype.kind in "fiu" for d in maps):
        raise DataError("'data' must hold one 2-D numeric depth map per image", path)
    return [np.asarray(d, np.float32) for d in maps]


def export_split(data_path, output, split: str = "", split_file: str = "",
                 gt: str = "auto") -> int:
    """Exports the ground truth of a shipped split (`split`) or a split file; returns the
    number of maps written. gt='auto' picks the split's usual ground truth."""
    if bool(split) == bool(split_file):
        raise ValueError("give exactly one of split (a shipped split name) or split_file")
    path = shipped_split_file(split) if split else split_file
    lines, _ = read_split_file(path)
    if not lines:
        raise DataError("the split file has no sample line (empty, or only blank and '#' "
                        "lines)", path)
    if gt == "auto":
        gt = DEFAULT_GT.get(split, "velodyne")
    depths = export_gt_depths(data_path, lines, gt)
    save_gt_depths(output, depths)
    return len(depths)
