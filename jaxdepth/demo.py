"""A real-photograph check of the core: the Middlebury motorcycle pair shipped with scikit-image.

The right image is warped into the left view through `geometry.warp` with the ground-truth
disparity expressed as depth (depth = f * b / disparity, pose = x-translation by -b), and the
mean `photometric.reprojection_error` is compared with warps under wrong disparities.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from skimage import data, transform

from jaxdepth import geometry, photometric

# Calibration of the (already 4x down-sampled) pair, from skimage.data.stereo_motorcycle.
MOTORCYCLE_FOCAL = 994.978
MOTORCYCLE_CX = 311.193
MOTORCYCLE_CY = 254.877
MOTORCYCLE_BASELINE = 0.193001  # metres


def load_motorcycle(downsample=4):
    """The pair as float32 arrays, block-mean down-sampled by an integer factor.

    Returns (left (H, W, 3), right (H, W, 3) in [0, 1], disparity (H, W) left-view pixels,
    nan where unknown, K (3, 3), baseline metres). Convention (checked on the data):
    left[y, x] corresponds to right[y, x - disparity[y, x]]. The returned images are local
    arrays of the skimage data; nothing is downloaded or written.
    """
    if int(downsample) != downsample or downsample < 1:
        raise ValueError(f"load_motorcycle: downsample must be a positive integer, "
                         f"got {downsample!r}")
    f = int(downsample)
    left, right, disp = data.stereo_motorcycle()
    h, w = (disp.shape[0] // f) * f, (disp.shape[1] // f) * f
    left = transform.downscale_local_mean(left[:h, :w] / 255.0, (f, f, 1))
    right = transform.downscale_local_mean(right[:h, :w] / 255.0, (f, f, 1))
    # Unknown disparities are nan or inf; a block with any of them becomes nan.
    disp = np.where(np.isfinite(disp), disp, np.nan)[:h, :w]
    disp = transform.downscale_local_mean(disp, (f, f)) / f
    # Block f x f's centre sits at f * i + (f - 1) / 2 in the original pixel grid.
    off = (f - 1) / 2.0
    K = np.array([[MOTORCYCLE_FOCAL / f, 0.0, (MOTORCYCLE_CX - off) / f],
                  [0.0, MOTORCYCLE_FOCAL / f, (MOTORCYCLE_CY - off) / f],
                  [0.0, 0.0, 1.0]])
    return (left.astype(np.float32), right.astype(np.float32), disp.astype(np.float32),
            K.astype(np.float32), MOTORCYCLE_BASELINE)


def stereo_errors(left, right, disparities, K, baseline, mask=None):
    """Mean reprojection error of the right image warped into the left view, per disparity.

    left, right: (H, W, 3) in [0, 1]; disparities: dict name -> (H, W) positive left-view
    disparity in pixels; K: (3, 3); baseline: metres; mask: optional (H, W) bool of pixels to
    count (e.g. those with ground truth; masking the error map, not the images, keeps SSIM's
    neighbourhoods intact). Only pixels that every warp marks valid count.
    Returns dict name -> float.
    """
    names = list(disparities)
    disp = np.stack([np.asarray(disparities[k], np.float32) for k in names])[..., None]
    mask = np.ones(disp.shape[1:3], bool) if mask is None else np.asarray(mask, bool)
    means = _mean_errors(jnp.asarray(left, jnp.float32), jnp.asarray(right, jnp.float32),
                         jnp.asarray(disp), jnp.asarray(K, jnp.float32),
                         jnp.float32(baseline), jnp.asarray(mask))
    return {k: float(m) for k, m in zip(names, means)}


@jax.jit
def _mean_errors(left, right, disp, K, baseline, mask):
    """stereo_errors' body: disp (N, H, W, 1) -> (N,) masked mean errors."""
    n = disp.shape[0]
    depth = K[0, 0] * baseline / disp
    Ks = jnp.broadcast_to(K, (n, 3, 3))
    # Target = left camera, source = right camera: X_right = X_left - (baseline, 0, 0).
    trans = jnp.zeros((n, 3)).at[:, 0].set(-baseline)
    T = geometry.pose_to_matrix(jnp.zeros((n, 3)), trans)
    src = jnp.broadcast_to(right, (n,) + right.shape)
    tgt = jnp.broadcast_to(left, (n,) + left.shape)
    warped, valid = geometry.warp(src, depth, Ks, T)
    err = photometric.reprojection_error(warped, tgt)
    common = jnp.prod(valid, axis=0) * mask[None, :, :, None]
    return jnp.sum(err * common, axis=(1, 2, 3)) / jnp.sum(common)


def demo(downsample=4, shift=2.0):
    """Errors of the motorcycle warp for the true, a constant and a shifted disparity.

    downsample: integer image reduction; shift: pixels added to the true disparity (at the
    reduced size). The constant disparity is the median of the true one. Only pixels with
    ground truth count. Returns dict with the 'true', 'constant' and 'shifted' mean errors
    and the image 'shape' (H, W, 3).
    """
    left, right, disp, K, baseline = load_motorcycle(downsample)
    known = np.isfinite(disp)
    median = float(np.median(disp[known]))
    true = np.where(known, disp, median)
    candidates = {"true": true, "constant": np.full_like(true, median), "shifted": true + shift}
    errors = stereo_errors(left, right, candidates, K, baseline, mask=known)
    errors["shape"] = left.shape
    return errors
