"""ManyDepth's adaptive plane-sweep cost volume (Watson et al., CVPR 2021).

The target view's features are compared with a lookup view's features warped into the target
at D fronto-parallel depth hypotheses, spaced linearly in depth between adaptive bounds:

    cost[b, y, x, d] = mean_c | f_t[b, y, x, c] - f_l(warp_d(x, y))[b, c] |

A sample is valid when its target pixel lies at least `border` pixels inside the target map,
and its projection lies in front of the lookup camera with x in [border, w - border] and y in
[border, h - border] of the lookup map (ManyDepth's 2-pixel border masks, whose upper bound is
one pixel looser than the lower); invalid entries take the largest valid cost of their pixel,
and a pixel with no valid sample at all (a zeroed "missing frame" pose, a target border
pixel) has an all-zero, empty cost vector. `observed` flags the pixels whose every hypothesis
is valid ("fully observed").

Pure jnp, works under `jit`, `vmap` and `grad`; conventions as `jaxdepth.geometry` (NHWC,
pixel centres at integers, `T` maps target-camera points into the lookup camera).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxdepth import geometry

DEFAULT_NUM_BINS = 96
DEFAULT_BORDER = 2
# ResNet's layer1 output (after the stride-2 conv1 and the stride-2 max-pool) has stride 4.
FEATURE_STRIDE = 4


class CostVolume(NamedTuple):
    """cost:     (B, h, w, D) matching cost, invalid entries filled (see module docstring).
    observed: (B, h, w, 1) bool, True where all D hypotheses had a valid sample."""

    cost: jax.Array
    observed: jax.Array


def depth_hypotheses(min_depth, max_depth, num_bins: int = DEFAULT_NUM_BINS):
    """Depths linear between min_depth and max_depth, both ends included.

    min_depth, max_depth: scalars or (B,) arrays. Returns (D,) for scalars, else (B, D).
    """
    t = jnp.linspace(0.0, 1.0, num_bins, dtype=jnp.float32)
    lo = jnp.asarray(min_depth, jnp.float32)[..., None]
    hi = jnp.asarray(max_depth, jnp.float32)[..., None]
    return lo + (hi - lo) * t


def scale_intrinsics(K, stride: int = FEATURE_STRIDE):
    """Image intrinsics (B, 3, 3) -> those of a feature map of the given stride.

    The ResNet stem pads symmetrically (conv1: 7x7 / 2, pad 3; max-pool 3x3 / 2, pad 1), so
    feature pixel k is centred on image pixel stride * k and x_f = x / stride exactly: fx, fy,
    cx, cy and the skew are all divided by the stride (no half-pixel offset).
    """
    rows = jnp.array([1.0 / stride, 1.0 / stride, 1.0], K.dtype)
    return K * rows[:, None]


def sweep_coordinates(depths, K, T, height: int, width: int):
    """Where every target pixel lands in the lookup view at every depth hypothesis.

    depths: (B, D); K: (B, 3, 3) intrinsics of the (h, w) map; T: (B, 4, 4) target -> lookup.
    Returns (coords (D, B, h, w, 2) pixel (x, y), z (D, B, h, w, 1) depth in the lookup
    camera). `geometry.project` floors |z| so that points on the lookup camera plane (and a
    zeroed pose, where z = 0 everywhere) give finite coordinates.
    """
    b = depths.shape[0]
    ones = jnp.ones((b, height, width, 1), K.dtype)
    rays = geometry.backproject(ones, geometry.invert_K(K))  # (B, h, w, 3), z = 1

    def at_depth(d):  # d: (B,)
        return geometry.project(d[:, None, None, None] * rays, K, T)

    return jax.vmap(at_depth, in_axes=1)(depths)


def _matching_cost(target_feats, lookup_feats, coords):
    """One hypothesis: (B, h, w, C), (B, h, w, C), (B, h, w, 2) -> (B, h, w) channel-mean L1.

    Rematerialised in the backward pass, for callers that differentiate the volume (the
    ManyDepth network does not): storing the warped (B, h, w, C) features of all D
    hypotheses would cost D times the feature map (2 GB at 640x192, batch 12, D = 96).
    """
    warped = geometry.bilinear_sample(lookup_feats, coords)
    return jnp.mean(jnp.abs(target_feats - warped), axis=-1)


def build_cost_volume(target_feats, lookup_feats, K, T, depths, border: int = DEFAULT_BORDER,
                      hypotheses_per_step: int = 1) -> CostVolume:
    """ManyDepth's cost volume (see the module docstring).

    target_feats: (B, h, w, C) features of the target view.
    lookup_feats: (B, h, w, C) features of the lookup view (treated as constants: wrapped in
                  `stop_gradient`, as ManyDepth computes them without gradients).
    K:            (B, 3, 3) intrinsics of the (h, w) feature maps (`scale_intrinsics`).
    T:            (B, 4, 4) target camera -> lookup camera; all zeros gives an empty volume.
    depths:       (B, D) hypotheses (`depth_hypotheses`).
    border:       the border masks' width in pixels (module docstring).
    hypotheses_per_step: the hypotheses are warped in a scan over chunks of this many (a
                  vmap inside each chunk); 0 = all D in one vmap. Any choice gives the
                  same values up to float32 rounding. On CPU 1 is fastest: one
                  hypothesis's warped map stays in cache, where one vmap over all D writes
                  and re-reads D of them (48x160x64 features, D = 96: 61 ms against
                  344 ms); an accelerator may prefer 0.
    Returns a `CostVolume` with cost (B, h, w, D) and observed (B, h, w, 1).

    Bilinear sampling clamps to the border, but every valid sample lies >= border >= 0
    pixels inside the map, where clamping and ManyDepth's zero padding agree.
    """
    if target_feats.shape != lookup_feats.shape or target_feats.ndim != 4:
        raise ValueError(f"build_cost_volume: target_feats {target_feats.shape} and "
                         f"lookup_feats {lookup_feats.shape} must be equal (B, h, w, C)")
    b, h, w, _ = target_feats.shape
    if depths.ndim != 2 or depths.shape[0] != b:
        raise ValueError(f"build_cost_volume: depths must be (B={b}, D), got {depths.shape}")
    lookup_feats = jax.lax.stop_gradient(lookup_feats)
    coords, z = sweep_coordinates(depths, K, T, h, w)
    cost_fn = jax.checkpoint(_matching_cost)
    if hypotheses_per_step < 0:
        raise ValueError(f"build_cost_volume: hypotheses_per_step={hypotheses_per_step} "
                         "must be >= 0")
    chunk = hypotheses_per_step or depths.shape[1]
    cost = jax.lax.map(lambda c: cost_fn(target_feats, lookup_feats, c), coords,
                       batch_size=None if chunk == 1 else chunk)
    x, y = coords[..., 0], coords[..., 1]
    ty, tx = jnp.arange(h)[:, None], jnp.arange(w)[None, :]
    inner = (tx >= border) & (tx <= w - 1 - border) & (ty >= border) & (ty <= h - 1 - border)
    valid = ((x >= border) & (x <= w - border) & (y >= border) & (y <= h - border)
             & (z[..., 0] > 0) & inner)
    cost = jnp.moveaxis(cost, 0, -1)      # (B, h, w, D)
    valid = jnp.moveaxis(valid, 0, -1)
    # -inf would leak into the gradient of an all-invalid pixel's max; 0 is below every cost.
    fill = jnp.max(jnp.where(valid, cost, 0.0), axis=-1, keepdims=True)
    cost = jnp.where(valid, cost, fill)
    return CostVolume(cost, jnp.all(valid, axis=-1, keepdims=True))


def argmin_depth(cost, depths):
    """Depth of the cheapest hypothesis per pixel. cost (B, h, w, D), depths (B, D) ->
    (B, h, w, 1); an all-zero (empty) pixel returns the first hypothesis."""
    idx = jnp.argmin(cost, axis=-1)
    return jnp.take_along_axis(depths[:, None, None, :],
                               idx[..., None], axis=-1)
