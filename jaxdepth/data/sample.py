"""One training sample (what a dataset's `get_sample` returns) and its collation into a Batch.

`prepare_sample` is the shared path from decoded native-resolution frames to the training
sample: resize to the training size (K scaled), then, when training, flip, zoom and colour
jitter drawn from the sample's own generator. Networks read `images_aug`, losses `images`.
"""
from __future__ import annotations

import dataclasses
from typing import Optional, Sequence, Tuple

import numpy as np

from jaxdepth.data import augment
from jaxdepth.data.batch import Batch
from jaxdepth.data.calib import scale_intrinsics
from jaxdepth.data.errors import DataError
from jaxdepth.data.superpixels import relabel_consecutive


@dataclasses.dataclass
class Sample:
    """One sample; shapes as `Batch` without the leading batch axis.

    images / images_aug: (F, H, W, 3) float32 in [0, 1]; K: (3, 3) float32; pyramid: clean
    target at scales 1..3; depth_gt (H, W); poses_gt (F, 4, 4) target -> frame f; speed ();
    timestamps (F,); gps (F, 3) local (east, north, up) metres relative to the target frame;
    material (H, W) int32; superpixels (H, W) int32 consecutive ids. `index` is the dataset
    index the sample was read from (a skipped bad sample is replaced by a later one), `name`
    its split line, `flipped` / `zoom` the augmentation applied.
    """

    images: np.ndarray
    images_aug: np.ndarray
    K: np.ndarray
    pyramid: tuple = ()
    depth_gt: Optional[np.ndarray] = None
    poses_gt: Optional[np.ndarray] = None
    speed: Optional[np.ndarray] = None
    timestamps: Optional[np.ndarray] = None
    gps: Optional[np.ndarray] = None
    superpixels: Optional[np.ndarray] = None
    material: Optional[np.ndarray] = None
    index: int = -1
    name: str = ""
    flipped: bool = False
    zoom: Optional[Tuple[float, float]] = None
    color_params: Optional[augment.ColorJitterParams] = None


def prepare_sample(frames: Sequence[np.ndarray], K_native: np.ndarray, width: int, height: int,
                   rng: Optional[np.random.Generator] = None,
                   settings: Optional[augment.AugmentSettings] = None,
                   depth: Optional[np.ndarray] = None, material: Optional[np.ndarray] = None,
                   poses: Optional[np.ndarray] = None,
                   superpixels: Optional[np.ndarray] = None, **extra) -> Sample:
    """Decoded frames -> Sample.

    frames: F arrays (H0, W0, 3) uint8 RGB at native size (the target first); K_native: (3, 3)
    for that size; depth / material / superpixels: (H0', W0') maps of the target (any size,
    resized with nearest neighbour, flipped and zoomed with the images; superpixel ids are
    relabelled to 0..K-1 afterwards); poses: (F, 4, 4) target -> frame f. `settings=None`
    (or `rng=None`) disables augmentation. `extra` fields (speed, timestamps, gps) pass
    through unchanged.
    """
    h0, w0 = frames[0].shape[:2]
    for f in frames:
        if f.shape[:2] != (h0, w0):
            # A DataError (a ValueError), so that --skip_bad_samples skips such a sample; the
            # datasets check sizes themselves first to name the file and split line.
            raise DataError(f"frames of one sample differ in size: {f.shape[:2]} vs the "
                            f"target's {(h0, w0)}")
    imgs = np.stack([augment.resize_image(f, width, height) for f in frames])
    K = scale_intrinsics(K_native, (w0, h0), (width, height))
    labels = [augment.resize_nearest(m, width, height) for m in (depth, material, superpixels)
              if m is not None]

    flipped, zoomed, params = False, None, None
    do_color = False
    if settings is not None and rng is not None:
        # Fixed draw order: colour gate, flip gate, jitter params, zoom (inside augment.zoom).
        do_color = settings.color_jitter and rng.random() < settings.color_jitter_prob
        flipped = settings.flip and rng.random() < settings.flip_prob
        params = augment.sample_color_jitter(rng, settings)
        if flipped:
            imgs = augment.flip_horizontal(imgs)
            K = augment.flip_intrinsics(K, width)
            labels = [np.ascontiguousarray(m[:, ::-1]) for m in labels]
            if poses is not None:
                poses = augment.mirror_poses(poses)
        if settings.zoom_prob > 0:
            imgs, K, labels, zoomed = augment.zoom(imgs, K, rng, settings.zoom_prob,
                                                   settings.zoom_range, labels)
    images = imgs.astype(np.float32) / np.float32(255.0)
    images_aug = augment.apply_color_jitter(images, params) if do_color else images
    it = iter(labels)
    depth_out = next(it).astype(np.float32) if depth is not None else None
    material_out = next(it).astype(np.int32) if material is not None else None
    sp_out = relabel_consecutive(next(it)) if superpixels is not None else None
    return Sample(
        images=images, images_aug=images_aug, K=K.astype(np.float32),
        pyramid=augment.build_pyramid(images[0]), depth_gt=depth_out,
        poses_gt=None if poses is None else poses.astype(np.float32), material=material_out,
        superpixels=sp_out,
        flipped=bool(flipped), zoom=zoomed, color_params=params if do_color else None, **extra)


def _stack(values, dtype):
    if any(v is None for v in values):
        if all(v is None for v in values):
            return None
        raise ValueError("some samples of a batch lack a field the others have")
    return np.stack(values).astype(dtype, copy=False)


def collate(samples: Sequence[Sample]) -> Batch:
    """Stacks samples into a `Batch` of numpy arrays (fields absent from all samples -> None)."""
    if not samples:
        raise ValueError("collate: no samples")
    field = lambda name: [getattr(s, name) for s in samples]  # noqa: E731
    pyramid = tuple(np.stack(level) for level in zip(*field("pyramid")))
    return Batch(
        images=_stack(field("images"), np.float32),
        images_aug=_stack(field("images_aug"), np.float32),
        K=_stack(field("K"), np.float32), pyramid=pyramid,
        depth_gt=_stack(field("depth_gt"), np.float32),
        poses_gt=_stack(field("poses_gt"), np.float32),
        speed=_stack(field("speed"), np.float32),
        timestamps=_stack(field("timestamps"), np.float64),
        gps=_stack(field("gps"), np.float32),
        superpixels=_stack(field("superpixels"), np.int32),
        material=_stack(field("material"), np.int32))
