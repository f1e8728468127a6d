"""Plane fitting (seed 003): Normal-to-Depth, superpixel pooling, superpixel smoothness and the
normal loss. Pure jnp (jit / vmap / grad), NHWC, pixel centres at integers.

Every pixel carries plane coefficients n = (a, b, c) in its camera's frame with n^T P = 1 for
the points P of its plane (Eq. 1). With P = z K^-1 p (Eq. 2-3) the inverse depth at pixel p is

    1 / z = n^T K^-1 p                                              (Eq. 4, inverted)

which is the scaled disparity of `geometry.disp_to_depth` (depth = 1 / disp). The stereo
relation disp = f b / d (Eq. 5) does not enter: monocular training has no baseline, and
Monodepth2's pipeline consumes inverse depth. A plane at distance h with unit normal u (from
the camera towards the plane) has n = u / h: the KITTI road 1.65 m below the camera is
n = (0, 1 / 1.65, 0) (y points down), a wall 10 m ahead n = (0, 0, 0.1).

Staying inside [1/max_depth, 1/min_depth]: n^T r (r = K^-1 p, the pixel's ray) is a linear
function of unbounded network outputs and can be negative (a plane behind the camera). The
reference clamps it, which zeroes the gradient of every pixel outside the range and lets runs
collapse. `bounded_planes` instead parametrises the head output m: the component of m along
the ray sets the disparity through a sigmoid (exactly Monodepth2's head), the components
across the ray are kept, so

    n = m - (m . r^) r^ + d r / |r|^2,
    d = 1/max_depth + (1/min_depth - 1/max_depth) sigmoid(m . r^)

gives n^T r = d in (1/max_depth, 1/min_depth) at every pixel, for every m, with a gradient
everywhere, and reaches every plane whose disparity at that pixel is in range. The across-ray
components (the plane's tilt) do not change the pixel's own disparity; they are what the
normal loss (Eq. 10) ties together inside a superpixel.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdepth.geometry import pixel_grid

# Floors a disparity before inversion (`plane_to_depth`); bounded planes never reach it.
MIN_DISPARITY = 1e-6


def pixel_rays(inv_K, height, width):
    """Rays r = K^-1 [x, y, 1]^T of every pixel. inv_K: (B, 3, 3) -> (B, H, W, 3)."""
    grid = pixel_grid(height, width, inv_K.dtype)
    homog = jnp.concatenate([grid, jnp.ones((height, width, 1), inv_K.dtype)], axis=-1)
    return jnp.einsum("bij,hwj->bhwi", inv_K, homog)


def plane_to_disparity(coeffs, inv_K):
    """Inverse depth of per-pixel planes, n^T K^-1 p (seed 003 Eq. 1-4).

    coeffs: (B, H, W, 3) plane coefficients n with n^T P = 1 in the camera of that image;
    inv_K: (B, 3, 3) inverse intrinsics *of that resolution* (per sample, per scale).
    Returns (B, H, W, 1). Unbounded: use `bounded_planes` for network outputs.
    """
    if coeffs.ndim != 4 or coeffs.shape[-1] != 3:
        raise ValueError(f"plane_to_disparity: coeffs must be (B, H, W, 3), got {coeffs.shape}")
    _, height, width, _ = coeffs.shape
    rays = pixel_rays(inv_K, height, width)
    return jnp.sum(coeffs * rays, axis=-1, keepdims=True)


def plane_to_depth(coeffs, inv_K, min_disparity=MIN_DISPARITY):
    """Depth z = 1 / (n^T K^-1 p). Same shapes as `plane_to_disparity`.

    A pixel whose ray is parallel to its plane or meets it behind the camera has disparity
    <= 0 and no finite depth: the disparity is floored at `min_disparity` so the result stays
    finite (depth <= 1 / min_disparity) and so does its gradient.
    """
    return 1.0 / jnp.maximum(plane_to_disparity(coeffs, inv_K), min_disparity)


def scale_intrinsics(K, factor):
    """K (B, 3, 3) of an image -> K of the same image resized by `factor` (e.g. 1 / 2^s), with
    pixel centres at integers: x' = (x + 0.5) factor - 0.5."""
    A = jnp.array([[factor, 0.0, 0.5 * factor - 0.5], [0.0, factor, 0.5 * factor - 0.5],
                   [0.0, 0.0, 1.0]], K.dtype)
    return A @ K


def bounded_planes(raw, inv_K, min_depth=0.1, max_depth=100.0):
    """Network output -> plane coefficients whose own-pixel disparity is in range.

    raw: (B, H, W, 3) unconstrained head output m; inv_K: (B, 3, 3) at that resolution.
    Returns (coeffs (B, H, W, 3), sigmoid (B, H, W, 1)) with
    plane_to_disparity(coeffs, inv_K) == geometry.disp_to_depth(sigmoid)[0] (see the module
    docstring). |r| >= 1 for every pixel (its z component is 1), so r^ = r / |r| is safe.
    Re-evaluating n^T r in float32 rounds at ~1e-7 |n| |r| (large tilts cancel against the
    ray), which is why the exact sigmoid is returned for the loss.
    """
    _, height, width, _ = raw.shape
    rays = pixel_rays(inv_K, height, width)
    norm_sq = jnp.sum(rays * rays, axis=-1, keepdims=True)
    unit = rays * jax.lax.rsqrt(norm_sq)
    logit = jnp.sum(raw * unit, axis=-1, keepdims=True)
    sig = jax.nn.sigmoid(logit)
    disp = 1.0 / max_depth + (1.0 / min_depth - 1.0 / max_depth) * sig
    coeffs = raw - logit * unit + disp * rays / norm_sq
    return coeffs, sig


def scale_labels(labels, s):
    """(B, H, W) ids -> (B, H / 2^s, W / 2^s): the pixel-centred nearest neighbour of
    `augment.resize_nearest` (row / column 2^s i + 2^(s-1)); ids are never interpolated."""
    if s == 0:
        return labels
    f = 2 ** s
    return labels[:, f // 2::f, f // 2::f]


# ----------------------------------------------------------------------------- pooling

def _flat_ids(labels, num_segments):
    b = labels.shape[0]
    offsets = jnp.arange(b, dtype=jnp.int32)[:, None, None] * num_segments
    return (labels.astype(jnp.int32) + offsets).reshape(-1)


def segment_mean(values, labels, num_segments):
    """Each pixel's superpixel mean: superpixel pooling, differentiable.

    values: (B, H, W, C); labels: (B, H, W) int ids in [0, num_segments) per image (a static
    bound such as H * W; ids are per image, so image b's segment k is its own). Returns
    (B, H, W, C). Sums and counts come from `jax.ops.segment_sum`, so the gradient of the
    mean reaches every pixel of the segment; the count is >= 1 for every id that occurs, and
    empty segments (never gathered) are divided by 1 instead of 0.
    """
    if values.shape[:3] != labels.shape:
        raise ValueError(f"segment_mean: values {values.shape} and labels {labels.shape} must "
                         "share (B, H, W)")
    b, h, w, c = values.shape
    ids = _flat_ids(labels, num_segments)
    total = b * num_segments
    sums = jax.ops.segment_sum(values.reshape(-1, c), ids, num_segments=total)
    counts = jax.ops.segment_sum(jnp.ones(ids.shape, values.dtype), ids, num_segments=total)
    means = sums / jnp.maximum(counts, 1.0)[:, None]
    return means[ids].reshape(b, h, w, c)


def superpixel_boundaries(labels):
    """(B, H, W) ids -> (B, H, W, 1) float: 1 where a 4-neighbour has another id (the
    4-channel input encoding, = `jaxdepth.data.superpixels.boundary_map`)."""
    dx = labels[:, :, 1:] != labels[:, :, :-1]
    dy = labels[:, 1:] != labels[:, :-1]
    # both pixels of a differing pair: pad the pair mask on either side and OR
    out = (jnp.pad(dx, ((0, 0), (0, 0), (1, 0))) | jnp.pad(dx, ((0, 0), (0, 0), (0, 1)))
           | jnp.pad(dy, ((0, 0), (1, 0), (0, 0))) | jnp.pad(dy, ((0, 0), (0, 1), (0, 0))))
    return out[..., None].astype(jnp.float32)


# ----------------------------------------------------------------------------- losses

def normal_loss(coeffs, labels, num_segments=None, weight=0.01, kind="l1"):
    """Normal loss (seed 003 Eq. 10, the typo a_i - b_s corrected to a_i - a_s).

    coeffs: (B, H, W, 3) plane coefficients; labels: (B, H, W) superpixel ids (< num_segments,
    default H * W). kind 'l1': weight * mean over pixels of sum_c |n_ic - mean_s(i) n_c|, the
    paper's double sum normalised by the pixel count so the weight does not depend on the
    resolution; 'std': weight * mean over pixels of sum_c std_s(i)(n_c) (each segment counted
    by its area), the variant the reference computes (detached there; here differentiable).
    Zero iff the coefficients are constant on every superpixel. The gradient flows through
    the segment means as well as the pixels.
    """
    num_segments = labels.shape[1] * labels.shape[2] if num_segments is None else num_segments
    mean = segment_mean(coeffs, labels, num_segments)
    dev = coeffs - mean
    if kind == "l1":
        per_pixel = jnp.abs(dev)
    elif kind == "std":
        var = segment_mean(dev * dev, labels, num_segments)
        # sqrt has an infinite slope at 0 (a constant segment): floor the variance first.
        per_pixel = jnp.sqrt(var + 1e-12)
    else:
        raise ValueError(f"normal_loss: kind must be 'l1' or 'std', got {kind!r}")
    return weight * jnp.mean(jnp.sum(per_pixel, axis=-1))


def _image_gradients(image):
    """(B, H, W, C) -> (|dx I| (B, H, W-1, 1), |dy I| (B, H-1, W, 1)), channel means."""
    gx = jnp.mean(jnp.abs(image[:, :, 1:] - image[:, :, :-1]), axis=-1, keepdims=True)
    gy = jnp.mean(jnp.abs(image[:, 1:] - image[:, :-1]), axis=-1, keepdims=True)
    return gx, gy


def superpixel_edges(labels):
    """(B, H, W) ids -> (edge_x (B, H, W-1, 1), edge_y (B, H-1, W, 1)) bool: the forward
    neighbour lies in another superpixel."""
    ex = (labels[:, :, 1:] != labels[:, :, :-1])[..., None]
    ey = (labels[:, 1:] != labels[:, :-1])[..., None]
    return ex, ey


def superpixel_mask_binary(labels, image=None, join_threshold=0.0):
    """Eq. 7: mu = 1 inside a superpixel, 0 on a superpixel edge.

    With `join_threshold` > 0 (and the image (B, H, W, C)), edges where the channel-mean image
    gradient is below it count as inside (one plane cut into two segments, the reference's
    0.045 rule); 0 is the paper's Eq. 7. Returns (mu_x (B, H, W-1, 1), mu_y (B, H-1, W, 1)).
    """
    ex, ey = superpixel_edges(labels)
    if join_threshold > 0:
        if image is None:
            raise ValueError("superpixel_mask_binary: join_threshold needs the image")
        gx, gy = _image_gradients(image)
        ex, ey = ex & (gx >= join_threshold), ey & (gy >= join_threshold)
    return (~ex).astype(jnp.float32), (~ey).astype(jnp.float32)


def superpixel_mask_continuous(labels, image):
    """Eq. 8: mu = 1 inside a superpixel, exp(-mean_c |dI|) on a superpixel edge.

    labels (B, H, W), image (B, H, W, C). Returns (mu_x (B, H, W-1, 1), mu_y (B, H-1, W, 1)).
    """
    ex, ey = superpixel_edges(labels)
    gx, gy = _image_gradients(image)
    return jnp.where(ex, jnp.exp(-gx), 1.0), jnp.where(ey, jnp.exp(-gy), 1.0)


def superpixel_smoothness(disp, mask_x, mask_y):
    """Eq. 9: mean(|dx d| mu_x) + mean(|dy d| mu_y) with forward differences.

    disp: (B, H, W, 1) (callers pass Monodepth2's mean-normalised disparity, see
    `objectives.planes`); masks from `superpixel_mask_binary` / `_continuous`. Scalar.
    """
    dx = jnp.abs(disp[:, :, 1:] - disp[:, :, :-1])
    dy = jnp.abs(disp[:, 1:] - disp[:, :-1])
    if dx.shape != mask_x.shape or dy.shape != mask_y.shape:
        raise ValueError(f"superpixel_smoothness: masks {mask_x.shape}, {mask_y.shape} do not "
                         f"match disp {disp.shape}")
    return jnp.mean(dx * mask_x) + jnp.mean(dy * mask_y)


__all__ = ["pixel_rays", "plane_to_disparity", "plane_to_depth", "scale_intrinsics",
           "bounded_planes", "scale_labels", "segment_mean", "superpixel_boundaries",
           "normal_loss", "superpixel_edges", "superpixel_mask_binary",
           "superpixel_mask_continuous", "superpixel_smoothness"]
