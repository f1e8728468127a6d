"""The typed batch every loader yields and every objective reads (numpy only, no jax).

A NamedTuple is a pytree, so a `Batch` goes straight through `jax.device_put` and `jax.jit`;
optional fields are `None` when a dataset does not provide them (None is an empty subtree).
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np


class Batch(NamedTuple):
    """One training or evaluation batch.

    images:      (B, F, H, W, 3) float32 in [0, 1], un-augmented; frame axis ordered as the
                 loader's `frame_ids` (default (0, -1, 1): index 0 is the target frame).
    images_aug:  (B, F, H, W, 3) float32, the colour-jittered copies the networks see
                 (one jitter draw per sample, shared by all its frames).
    K:           (B, 3, 3) float32 intrinsics of the scale-0 (training-resolution) images.
    pyramid:     tuple of (B, H / 2^s, W / 2^s, 3) float32, the clean target frame at scales
                 s = 1, 2, 3 (cascaded cv2.INTER_AREA resize, the OpenCV filter closest to
                 Monodepth2's cascaded PIL Lanczos), for the smoothness term.
    depth_gt:    optional (B, H, W) float32 metres, 0 where unknown.
    poses_gt:    optional (B, F, 4, 4) float32, target-camera -> frame-f camera.
    speed:       optional (B,) float32 forward speed of the target frame, m/s.
    timestamps:  optional (B, F) float64 seconds, per frame.
    gps:         optional (B, F, 3) float32 positions in a local metric (east, north, up) frame.
    superpixels: optional (B, H, W) int32 consecutive superpixel ids of the target frame.
    material:    optional (B, H, W) int32 material ids (synthetic data only).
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
