"""Superpixels for the plane-fitting method: segmentation, relabelling, the network-input
encodings, and an offline cache beside the data (numpy / scikit-image only, never jax).

Segmentations (seed 003 §4, computed on the target frame at its native resolution):

* Felzenszwalb: scale 120, sigma 0.8, min_size 80 (``skimage.segmentation.felzenszwalb``).
* SLIC: 100 segments, compactness 0.9, sigma 0.8. The paper prints sigma = 80: a Gaussian of
  80 pixels blurs a KITTI frame into a few colour blobs, which is most likely a typo for 0.8
  (Felzenszwalb's value) and may be why every SLIC run of its Table 4 collapsed. `slic_sigma`
  is a setting, so the printed value can still be run.

Label maps are relabelled to consecutive ids 0..K-1 (`relabel_consecutive`); after any resize
(nearest neighbour only: ids are names, never interpolated), flip or crop they are relabelled
again, so a segment index is always < H * W.

Network inputs (the paper's 4- and 6-channel variants):

* 4 channels: RGB + `boundary_map` (1 on pixels whose 4-neighbourhood crosses a superpixel
  edge, else 0). The raw ids the reference feeds are arbitrary names: renumbering the
  segments changes them but not the partition, neighbouring segments get unrelated values,
  and large integers dominate the normalised input. A boundary map is a function of the
  partition only (invariant to renumbering), lies in [0, 1] like the colour channels, and is
  what a convolution can use: where the surfaces may break.
* 6 channels: RGB + `mean_colour` (each pixel's superpixel-average colour of the jittered
  image, i.e. label2rgb(kind="avg")).

Cache layout, beside the frames: ``<drive>/image_02/data/<frame>.jpg`` ->
``<drive>/superpixels_02/<method>/<frame>.npz`` (odometry ``image_2/<frame>.png`` ->
``superpixels_2/<method>/<frame>.npz``) holding ``labels`` and ``meta`` (JSON: format version,
method, parameters, image shape). A cache entry whose method, parameters or shape differ from
the request is ignored (and recomputed); writes are atomic, so an interrupted or parallel
precompute never leaves a half-written entry, and a rerun skips what is done.
"""
from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from typing import Dict, Optional, Tuple

import numpy as np
import skimage  # a lazy package: skimage.segmentation loads on first use

METHODS = ("felzenszwalb", "slic")
CACHE_VERSION = 1


@dataclasses.dataclass(frozen=True)
class SuperpixelSettings:
    """Which segmentation, with which parameters (defaults: seed 003 §4, SLIC sigma see above)."""

    method: str = "felzenszwalb"
    scale: float = 120.0          # Felzenszwalb: larger -> larger segments
    sigma: float = 0.8            # Felzenszwalb: Gaussian pre-smoothing (pixels)
    min_size: int = 80            # Felzenszwalb: smallest segment (pixels)
    n_segments: int = 100         # SLIC: target number of segments
    compactness: float = 0.9      # SLIC: colour vs space trade-off (Lab units)
    slic_sigma: float = 0.8       # SLIC: pre-smoothing; the paper prints 80 (likely 0.8)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"superpixel method {self.method!r}: must be one of {METHODS}")
        for name in ("scale", "sigma", "compactness", "slic_sigma"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v < 0 or (name in ("scale", "compactness") and v == 0):
                raise ValueError(f"superpixel {name}={v}: must be finite and positive")
            object.__setattr__(self, name, v)
        for name in ("min_size", "n_segments"):
            v = int(getattr(self, name))
            if v < 1:
                raise ValueError(f"superpixel {name}={v}: must be >= 1")
            object.__setattr__(self, name, v)

    def params(self) -> Dict[str, float]:
        """The parameters of the chosen method only (SLIC settings do not key a
        Felzenszwalb cache, and vice versa)."""
        if self.method == "felzenszwalb":
            return {"scale": self.scale, "sigma": self.sigma, "min_size": self.min_size}
        return {"n_segments": self.n_segments, "compactness": self.compactness,
                "sigma": self.slic_sigma}


# ----------------------------------------------------------------------------- segmentation

def relabel_consecutive(labels: np.ndarray) -> np.ndarray:
    """(H, W) integer ids -> (H, W) int32 ids 0..K-1 (K distinct values, order kept)."""
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise ValueError(f"labels must be (H, W), got shape {labels.shape}")
    _, inverse = np.unique(labels, return_inverse=True)
    return inverse.reshape(labels.shape).astype(np.int32)


def compute_superpixels(image: np.ndarray, settings: SuperpixelSettings) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (H, W) int32 consecutive superpixel ids."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[-1] != 3:
        raise ValueError(f"image must be (H, W, 3) RGB, got shape {image.shape}")
    if settings.method == "felzenszwalb":
        raw = skimage.segmentation.felzenszwalb(image, scale=settings.scale,
                                                sigma=settings.sigma,
                                                min_size=settings.min_size, channel_axis=-1)
    else:
        raw = skimage.segmentation.slic(image, n_segments=settings.n_segments,
                                        compactness=settings.compactness,
                                        sigma=settings.slic_sigma, start_label=0,
                                        channel_axis=-1)
    return relabel_consecutive(raw)


# ----------------------------------------------------------------------------- encodings

def boundary_map(labels: np.ndarray) -> np.ndarray:
    """(..., H, W) ids -> (..., H, W) float32: 1 where a 4-neighbour has another id, else 0.

    Both pixels of a differing pair are marked, so the map is symmetric under flips.
    """
    labels = np.asarray(labels)
    out = np.zeros(labels.shape, bool)
    dx = labels[..., :, 1:] != labels[..., :, :-1]
    dy = labels[..., 1:, :] != labels[..., :-1, :]
    out[..., :, 1:] |= dx
    out[..., :, :-1] |= dx
    out[..., 1:, :] |= dy
    out[..., :-1, :] |= dy
    return out.astype(np.float32)


def mean_colour(image: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(H, W, C) float image, (H, W) ids >= 0 -> (H, W, C) float32 per-superpixel mean."""
    image = np.asarray(image, np.float64)
    labels = np.asarray(labels)
    if image.shape[:2] != labels.shape:
        raise ValueError(f"image {image.shape} and labels {labels.shape} differ in (H, W)")
    flat = labels.reshape(-1)
    n = int(flat.max()) + 1
    counts = np.bincount(flat, minlength=n)
    sums = np.stack([np.bincount(flat, image[..., c].reshape(-1), minlength=n)
                     for c in range(image.shape[-1])], -1)
    means = sums / np.maximum(counts, 1)[:, None]
    return means[flat].reshape(image.shape).astype(np.float32)


# ----------------------------------------------------------------------------- cache

def cache_path(image_path: str, method: str) -> str:
    """Where the superpixels of an image live: ``.../image_0X/data/F.ext`` ->
    ``.../superpixels_0X/<method>/F.npz`` (``.../image_X/F.ext`` -> ``.../superpixels_X/...``;
    any other folder -> ``<folder>/superpixels/<method>/F.npz``)."""
    folder, name = os.path.split(os.path.abspath(image_path))
    stem = os.path.splitext(name)[0]
    parent = os.path.basename(folder)
    up = os.path.dirname(folder)
    if parent == "data" and os.path.basename(up).startswith("image_"):
        root, cam = os.path.dirname(up), os.path.basename(up)[len("image_"):]
        base = os.path.join(root, f"superpixels_{cam}")
    elif parent.startswith("image_"):
        base = os.path.join(up, f"superpixels_{parent[len('image_'):]}")
    else:
        base = os.path.join(folder, "superpixels")
    return os.path.join(base, method, stem + ".npz")


def _meta(settings: SuperpixelSettings, shape: Optional[Tuple[int, int]]) -> dict:
    meta = {"version": CACHE_VERSION, "method": settings.method, "params": settings.params()}
    if shape is not None:
        meta["shape"] = [int(shape[0]), int(shape[1])]
    return meta


def read_cache_meta(path: str) -> Optional[dict]:
    """The metadata of a cache entry, or None if it is missing or unreadable."""
    try:
        with np.load(path, allow_pickle=False) as f:
            return json.loads(str(f["meta"]))
    except (OSError, KeyError, ValueError, EOFError):
        return None


def cache_matches(meta: Optional[dict], settings: SuperpixelSettings,
                  shape: Optional[Tuple[int, int]] = None) -> bool:
    """Whether cached metadata is for this method, these parameters (and this image shape)."""
    if meta is None:
        return False
    want = _meta(settings, None)
    if any(meta.get(k) != v for k, v in want.items()):
        return False
    return shape is None or tuple(meta.get("shape", ())) == tuple(shape)


def load_cached(path: str, settings: SuperpixelSettings,
                shape: Optional[Tuple[int, int]] = None) -> Optional[np.ndarray]:
    """(H, W) int32 labels of a matching cache entry, else None (missing, unreadable, or made
    with another method / other parameters / another image size)."""
    try:
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            if not cache_matches(meta, settings, shape):
                return None
            labels = np.asarray(f["labels"]).astype(np.int32)
    except (OSError, KeyError, ValueError, EOFError):
        return None
    if labels.ndim != 2 or tuple(meta.get("shape", labels.shape)) != labels.shape:
        return None
    return labels


def save_cached(path: str, labels: np.ndarray, settings: SuperpixelSettings) -> str:
    """Writes a cache entry atomically (temporary file + rename): readers never see a partial
    file, and concurrent writers of the same entry leave one complete copy."""
    labels = np.asarray(labels)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    dtype = np.uint16 if labels.size and labels.max() < 2 ** 16 else np.int32
    meta = json.dumps(_meta(settings, labels.shape), sort_keys=True)
    fd, tmp = tempfile.mkstemp(suffix=".npz.tmp", dir=os.path.dirname(path))
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, labels=labels.astype(dtype), meta=np.array(meta))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def superpixels_for_image(image_path: str, image: np.ndarray, settings: SuperpixelSettings,
                          use_cache: bool = True, write_cache: bool = False) -> np.ndarray:
    """(H, W) int32 labels of a decoded frame: from a matching cache entry beside it, else
    computed now (and written when `write_cache`)."""
    path = cache_path(image_path, settings.method)
    if use_cache:
        labels = load_cached(path, settings, image.shape[:2])
        if labels is not None:
            return labels
    labels = compute_superpixels(image, settings)
    if write_cache:
        save_cached(path, labels, settings)
    return labels
