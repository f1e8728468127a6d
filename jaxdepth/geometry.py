"""Camera geometry of the photometric loss: disparity, SE(3) poses, projection, sampling, warp.

Conventions (all of jaxdepth): NHWC; pixel coordinates in pixel units, (x, y) order, pixel centres
at integers; `K: (B, 3, 3)` per sample; `T: (B, 4, 4)` maps target-camera points into the
source camera. Every function is pure jnp and works under `jit`, `vmap` and `grad`.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

# Monodepth2 divides by (z + 1e-7); this is the same floor, applied with z's sign.
PROJECTION_EPS = 1e-7
# Below this squared angle the Rodrigues coefficients use their Taylor series (see _rodrigues).
_SMALL_ANGLE_SQ = 1e-4


def disp_to_depth(sigmoid_disp, min_depth=0.1, max_depth=100.0):
    """Maps the decoder's sigmoid output to scaled disparity and depth (Monodepth2 §3).

    sigmoid_disp: (..., ) values in (0, 1), e.g. (B, H, W, 1) float32.
    Returns (disp, depth) of the same shape: disp in [1/max_depth, 1/min_depth], depth = 1/disp.
    """
    min_disp = 1.0 / max_depth
    max_disp = 1.0 / min_depth
    disp = min_disp + (max_disp - min_disp) * sigmoid_disp
    return disp, 1.0 / disp


def depth_to_logit(depth, min_depth=0.1, max_depth=100.0):
    """The inverse of `disp_to_depth` before its sigmoid: the logit whose sigmoid maps to
    `depth` (min_depth < depth < max_depth), e.g. a disparity head's initial bias."""
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    sig = (1.0 / depth - min_disp) / (max_disp - min_disp)
    return math.log(sig) - math.log1p(-sig)


def _skew(v):
    """(B, 3) -> (B, 3, 3) cross-product matrices [v]_x."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    zero = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([zero, -z, y], -1),
                      jnp.stack([z, zero, -x], -1),
                      jnp.stack([-y, x, zero], -1)], -2)


def _rodrigues(axisangle):
    """(B, 3) axis-angle vectors -> (B, 3, 3) rotations, R = I + a [v]_x + b [v]_x^2.

    a = sin(t)/t and b = (1 - cos t)/t^2 are 0/0 at t = 0, and t = |v| has an infinite
    gradient there; near zero both coefficients come from their Taylor series, and the
    closed form only ever sees a safe squared angle (the double-`where` trick), so values and
    gradients stay finite at axisangle = 0. b is written as sin^2(t/2)/(t^2/2), which has no
    1 - cos cancellation. This is the exact Rodrigues formula; Monodepth2 normalises the axis
    by (t + 1e-7) instead, which differs by a relative O(1e-7 / t) in the angle.
    """
    theta_sq = jnp.sum(axisangle**2, axis=-1)
    small = theta_sq < _SMALL_ANGLE_SQ
    theta = jnp.sqrt(jnp.where(small, 1.0, theta_sq))
    half = 0.5 * theta
    a_exact = jnp.sin(theta) / theta
    b_exact = 0.5 * (jnp.sin(half) / half) ** 2
    a_series = 1.0 - theta_sq / 6.0 + theta_sq**2 / 120.0
    b_series = 0.5 - theta_sq / 24.0 + theta_sq**2 / 720.0
    a = jnp.where(small, a_series, a_exact)[:, None, None]
    b = jnp.where(small, b_series, b_exact)[:, None, None]
    k = _skew(axisangle)
    eye = jnp.eye(3, dtype=axisangle.dtype)
    return eye + a * k + b * (k @ k)


def pose_to_matrix(axisangle, translation, invert=False):
    """Axis-angle rotation and translation -> SE(3) matrices mapping target into source camera.

    axisangle:   (B, 3) rotation vector (angle = norm, radians).
    translation: (B, 3).
    invert:      False gives [R | t]; True gives the exact inverse [R^T | -R^T t], which
                 Monodepth2 uses for the frame before the target (its pose net always sees
                 the pair in temporal order).
    Returns (B, 4, 4).
    """
    axisangle = jnp.asarray(axisangle)
    translation = jnp.asarray(translation, dtype=axisangle.dtype)
    if axisangle.ndim != 2 or axisangle.shape[-1] != 3:
        raise ValueError(f"pose_to_matrix: axisangle must be (B, 3), got {axisangle.shape}")
    if translation.shape != axisangle.shape:
        raise ValueError(f"pose_to_matrix: translation must be {axisangle.shape}, "
                         f"got {translation.shape}")
    rot = _rodrigues(axisangle)
    t = translation[:, :, None]
    if invert:
        rot = jnp.swapaxes(rot, -1, -2)
        t = -(rot @ t)
    top = jnp.concatenate([rot, t], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], rot.dtype), (rot.shape[0], 1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def pixel_grid(height, width, dtype=jnp.float32):
    """(H, W, 2) pixel-centre coordinates (x, y): grid[v, u] = (u, v)."""
    xs = jnp.arange(width, dtype=dtype)
    ys = jnp.arange(height, dtype=dtype)
    return jnp.stack(jnp.meshgrid(xs, ys, indexing="xy"), axis=-1)


def invert_K(K):
    """Closed-form inverse of upper-triangular intrinsics (pinhole, optional skew).

    K: (B, 3, 3) with K[:, 1, 0] = K[:, 2, 0] = K[:, 2, 1] = 0 (these entries are not read).
    Returns (B, 3, 3). Exact and branch-free, unlike a general LU inverse; a non-pinhole K
    needs `jnp.linalg.inv` instead.
    """
    fx, s, cx = K[:, 0, 0], K[:, 0, 1], K[:, 0, 2]
    fy, cy, k22 = K[:, 1, 1], K[:, 1, 2], K[:, 2, 2]
    zero = jnp.zeros_like(fx)
    rows = [jnp.stack([1.0 / fx, -s / (fx * fy), (s * cy - cx * fy) / (fx * fy * k22)], -1),
            jnp.stack([zero, 1.0 / fy, -cy / (fy * k22)], -1),
            jnp.stack([zero, zero, 1.0 / k22], -1)]
    return jnp.stack(rows, axis=-2)


def backproject(depth, inv_K):
    """Lifts every pixel to a 3D point in its camera: X = depth * inv_K [u, v, 1]^T.

    depth: (B, H, W, 1); inv_K: (B, 3, 3). Returns points (B, H, W, 3).
    """
    _, height, width, _ = depth.shape
    grid = pixel_grid(height, width, depth.dtype)
    homog = jnp.concatenate([grid, jnp.ones((height, width, 1), depth.dtype)], axis=-1)
    rays = jnp.einsum("bij,hwj->bhwi", inv_K, homog)
    return depth * rays


def safe_divide_keep_sign(num, den, eps=PROJECTION_EPS):
    """num / den with |den| floored at eps, keeping den's sign (0 counts as positive).

    Guards the perspective division: points on the camera plane (z = 0) would give inf/nan
    coordinates and gradients; adding eps (Monodepth2) flips the sign for -eps < z < 0.
    """
    den_safe = jnp.where(jnp.abs(den) < eps, jnp.where(den < 0, -eps, eps), den)
    return num / den_safe


def project(points, K, T):
    """Moves points by T and projects them with K.

    points: (B, H, W, 3) in the target camera; K: (B, 3, 3); T: (B, 4, 4) target -> source.
    Returns (coords, z): coords (B, H, W, 2) pixel (x, y) in the source image,
    z (B, H, W, 1) depth in the source camera (z <= 0: behind it).
    """
    proj = K @ T[:, :3, :]  # (B, 3, 4)
    cam = jnp.einsum("bij,bhwj->bhwi", proj[:, :, :3], points) + proj[:, None, None, :, 3]
    z = cam[..., 2:3]
    return safe_divide_keep_sign(cam[..., :2], z), z


def sample_at_centers(coords, height, width):
    """The default sampling convention: read at the projected pixel itself.

    coords: (..., 2) pixel (x, y), centres at integers. Returns coords unchanged; this is
    grid_sample with align_corners=True (Monodepth2 on PyTorch 0.4.1, ManyDepth everywhere).
    """
    del height, width
    return coords


def monodepth2_torch13_coords(coords, height, width):
    """Where Monodepth2's warp reads on PyTorch >= 1.3, in jaxdepth's pixel-centre units.

    coords: (..., 2) pixel (x, y) as `project` returns them. Monodepth2's Project3D normalises
    by (W - 1) and (H - 1) (the align_corners=True convention), but grid_sample's default
    became align_corners=False in PyTorch 1.3, which unnormalises with W and H, so it reads at

        x' = x * W / (W - 1) - 0.5,   y' = y * H / (H - 1) - 0.5,

    a shift from -0.5 px at the left / top edge to +0.5 px at the right / bottom edge.
    padding_mode="border" then clamps x' to [0, W - 1] and y' to [0, H - 1], which is what
    `bilinear_sample` does, so `bilinear_sample(image, monodepth2_torch13_coords(c, H, W))`
    equals that grid_sample to float32 rounding. The operations follow torch's order
    (Project3D's (x / (W - 1) - 0.5) * 2, then the CPU kernel's (g + 1) * W / 2 - 0.5) so the
    coordinates round as torch's do. Needs W, H >= 2 (Monodepth2 divides by W - 1 as well).
    Returns (..., 2).
    """
    def axis(u, size):
        g = (u / (size - 1.0) - 0.5) * 2.0
        return (g + 1.0) * (size / 2.0) - 0.5

    return jnp.stack([axis(coords[..., 0], width), axis(coords[..., 1], height)], axis=-1)


# --sampling -> the coordinate transform `warp` applies before `bilinear_sample` (bound once
# where the objectives are built). "monodepth2_torch13" reproduces Monodepth2's trainer run
# on PyTorch >= 1.3, for loss-for-loss comparisons with such runs.
SAMPLING = {"centers": sample_at_centers, "monodepth2_torch13": monodepth2_torch13_coords}


def bilinear_sample(image, coords):
    """Bilinear interpolation at pixel coordinates with border padding.

    image: (B, H, W, C); coords: (B, H', W', 2) pixel (x, y), centres at integers (the
    align_corners=True semantics). Coordinates outside [0, W-1] x [0, H-1] are clamped to the
    border first (grid_sample's padding_mode="border"), which also keeps the integer gather
    indices in range for arbitrarily large or inf coordinates. The gradient w.r.t. coords is
    the slope of the interpolant (one-sided at integer points, zero where clamped).
    Returns (B, H', W', C).
    """
    _, height, width, _ = image.shape
    x = jnp.clip(coords[..., 0], 0.0, width - 1.0)
    y = jnp.clip(coords[..., 1], 0.0, height - 1.0)
    x0f = jnp.floor(x)
    y0f = jnp.floor(y)
    wx = (x - x0f)[..., None]
    wy = (y - y0f)[..., None]
    x0 = x0f.astype(jnp.int32)
    y0 = y0f.astype(jnp.int32)
    x1 = jnp.minimum(x0 + 1, width - 1)
    y1 = jnp.minimum(y0 + 1, height - 1)

    def gather(img, yy, xx):  # (H, W, C), (H', W') int -> (H', W', C)
        return img[yy, xx]

    tap = jax.vmap(gather)
    top = tap(image, y0, x0) * (1.0 - wx) + tap(image, y0, x1) * wx
    bottom = tap(image, y1, x0) * (1.0 - wx) + tap(image, y1, x1) * wx
    return top * (1.0 - wy) + bottom * wy


def warp(source, depth, K, T, sampling=sample_at_centers):
    """Inverse warp of the photometric loss: samples the source at the target's reprojection.

    source: (B, H, W, C) source image; depth: (B, H, W, 1) target-view depth;
    K: (B, 3, 3) intrinsics of both views; T: (B, 4, 4) target camera -> source camera.
    sampling(coords, H, W) -> coords: where the sampler reads for a projected point, one of
    `SAMPLING` (default: at the point; `monodepth2_torch13_coords`: where Monodepth2 on
    PyTorch >= 1.3 reads).
    Returns (warped (B, H, W, C), valid (B, H, W, 1) float): valid = 1 where the point lands
    inside the source image and in front of it (z > 0). "Inside" is the pixels' footprint,
    -0.5 <= x <= W - 0.5 and -0.5 <= y <= H - 0.5: in the half-pixel rim border padding
    returns the edge pixel, the one the point lies on, and float rounding of an exact
    reprojection of an edge pixel (identity pose) cannot flip it to invalid. valid describes
    the projected point whatever `sampling` is.
    K is inverted with `invert_K` (upper-triangular intrinsics).
    """
    _, height, width, _ = source.shape
    if depth.shape[:3] != source.shape[:3] or depth.shape[-1] != 1:
        raise ValueError(f"warp: depth must be (B, H, W, 1) matching source {source.shape}, "
                         f"got {depth.shape}")
    points = backproject(depth, invert_K(K))
    coords, z = project(points, K, T)
    warped = bilinear_sample(source, sampling(coords, height, width))
    x, y = coords[..., 0:1], coords[..., 1:2]
    inside = (x >= -0.5) & (x <= width - 0.5) & (y >= -0.5) & (y <= height - 0.5) & (z > 0)
    return warped, inside.astype(source.dtype)
