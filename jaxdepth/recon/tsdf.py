"""TSDF fusion of depth maps into a dense voxel grid, and meshing with marching cubes.

The volume is a dense grid whose bounds come from the camera frusta (the back-projected
valid depths plus a truncation margin). Each frame updates every voxel with one jitted JAX
function (the state is donated, so the grid is updated in place):

    sdf   = d_obs(u, v) - z_voxel            (projective: along the optical axis)
    tsdf  = clip(sdf / truncation, -1, 1)
    F, W  <- (F W + tsdf) / (W + 1), W + 1   for voxels with valid depth and sdf > -truncation

where (u, v) is the nearest pixel to the voxel centre's projection (pixel centres at
integers). Meshing runs `skimage.measure.marching_cubes` at level 0 and keeps only triangles
of cubes whose eight corners were all observed, so the boundary between observed and
never-seen space produces no surface.
"""
from __future__ import annotations

import functools
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import skimage.measure
import trimesh

# 2**25 voxels: 256 MiB of float32 state (tsdf + weight), a 16 m cube at 5 cm.
DEFAULT_MAX_VOXELS = 2 ** 25
# Grid dimensions are padded to this multiple so that fusing one scene repeatedly (e.g. over
# a sweep of uncertainty masks, where the bounds move by a voxel or two) reuses one compiled
# update instead of recompiling per grid shape.
_SHAPE_MULTIPLE = 8
# Voxels closer than this to the camera plane are skipped: projection divides by z.
_MIN_Z = 1e-6


class TSDFVolume(NamedTuple):
    """A fused volume. tsdf, weight: (X, Y, Z) float32; voxel (i, j, k) has its centre at
    origin + voxel_size * (i, j, k) in world coordinates; weight counts observations."""

    tsdf: np.ndarray
    weight: np.ndarray
    origin: np.ndarray
    voxel_size: float
    truncation: float


def _check_inputs(depths, poses, K, masks, keep):
    depths = np.asarray(depths, np.float32)
    if depths.ndim != 3:
        raise ValueError(f"depths must be (N, H, W) metres, got shape {depths.shape}")
    n, h, w = depths.shape
    poses = np.asarray(poses, np.float64)
    if poses.shape != (n, 4, 4):
        raise ValueError(f"poses must be (N, 4, 4) = ({n}, 4, 4) camera-to-world, "
                         f"got shape {poses.shape}")
    bad = np.flatnonzero(~np.isfinite(poses).all(axis=(1, 2)))
    if bad.size:
        raise ValueError(f"poses[{bad[0]}] is not finite (drop invalid poses before fusion)")
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be (3, 3), got shape {K.shape}")
    valid = np.isfinite(depths) & (depths > 0)
    if masks is not None:
        masks = np.asarray(masks)
        if masks.shape != depths.shape or masks.dtype != np.bool_:
            raise ValueError(f"masks must be a bool array of shape {depths.shape}, got "
                             f"{masks.dtype} {masks.shape}")
        # keep=True: True marks pixels to integrate; keep=False: True marks pixels to drop.
        valid &= masks if keep else ~masks
    depths = np.where(valid, depths, 0.0).astype(np.float32)
    return depths, poses, K, valid


def _backproject_bounds(depths, valid, poses, K):
    """World-space (min, max) of all valid back-projected pixels; (3,), (3,) float64."""
    n, h, w = depths.shape
    kinv = np.linalg.inv(K)
    ys, xs = np.mgrid[0:h, 0:w].reshape(2, -1).astype(np.float64)
    rays = [kinv[j, 0] * xs + kinv[j, 1] * ys + kinv[j, 2] for j in range(3)]
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for i in range(n):
        m = valid[i].reshape(-1)
        if not m.any():
            continue
        z = depths[i].reshape(-1)[m]
        cam = [r[m] * z for r in rays]
        R, t = poses[i, :3, :3], poses[i, :3, 3]
        # Written out per component: BLAS on (N, 3) @ (3, 3) is ~20x slower than this on
        # a busy machine (thread start-up for a 3-wide inner dimension).
        for j in range(3):
            world = R[j, 0] * cam[0] + R[j, 1] * cam[1] + R[j, 2] * cam[2] + t[j]
            lo[j], hi[j] = min(lo[j], world.min()), max(hi[j], world.max())
    return lo, hi


def grid_spec(depths, poses, K, voxel_size=0.05, truncation=0.20, masks=None, keep=True,
              bounds=None, max_voxels=DEFAULT_MAX_VOXELS):
    """Origin (3,) float64 and shape (X, Y, Z) of the voxel grid covering the observed surface.

    Arguments as `tsdf_integrate`. bounds: optional (2, 3) world [min, max] overriding the
    frusta-derived bounds. Raises ValueError when the grid would exceed `max_voxels` (a far
    depth outlier, or a voxel size too small for the scene), naming extent and voxel count.
    """
    depths, poses, K, valid = _check_inputs(depths, poses, K, masks, keep)
    return _grid_spec(depths, valid, poses, K, voxel_size, truncation, bounds, max_voxels)


def _grid_spec(depths, valid, poses, K, voxel_size, truncation, bounds, max_voxels):
    if bounds is None:
        if not valid.any():
            raise ValueError("no valid depth to fuse (all pixels are 0, non-finite or masked)")
        lo, hi = _backproject_bounds(depths, valid, poses, K)
        # A voxel in front of the surface by up to `truncation` along the ray still carries
        # tsdf < 1; one extra voxel keeps the marching-cubes neighbourhood of it.
        lo, hi = lo - truncation - voxel_size, hi + truncation + voxel_size
    else:
        bounds = np.asarray(bounds, np.float64)
        if bounds.shape != (2, 3) or not np.all(bounds[1] > bounds[0]):
            raise ValueError(f"bounds must be (2, 3) [min, max] with max > min, got {bounds}")
        lo, hi = bounds
    dims = np.ceil((hi - lo) / voxel_size).astype(np.int64) + 1
    dims = -(-dims // _SHAPE_MULTIPLE) * _SHAPE_MULTIPLE
    count = int(np.prod(dims))
    if count > max_voxels:
        raise ValueError(
            f"TSDF grid of {tuple(int(d) for d in dims)} = {count:,} voxels exceeds max_voxels="
            f"{max_voxels:,} (extent {np.round(hi - lo, 2).tolist()} m at voxel_size="
            f"{voxel_size}); drop far-away depth outliers, pass bounds=, or raise voxel_size")
    return lo, tuple(int(d) for d in dims)


@functools.partial(jax.jit, donate_argnums=(0, 1))
def _integrate_frame(tsdf, weight, depth, world_to_cam, K, origin, voxel_size, truncation):
    """One frame's update of the whole grid.

    tsdf, weight: (X, Y, Z) float32; depth: (H, W) float32, 0 where invalid;
    world_to_cam: (3, 4); K: (3, 3); origin: (3,).
    """
    X, Y, Z = tsdf.shape
    h, w = depth.shape
    px = origin[0] + voxel_size * jnp.arange(X, dtype=jnp.float32)[:, None, None]
    py = origin[1] + voxel_size * jnp.arange(Y, dtype=jnp.float32)[None, :, None]
    pz = origin[2] + voxel_size * jnp.arange(Z, dtype=jnp.float32)[None, None, :]
    r, t = world_to_cam[:, :3], world_to_cam[:, 3]
    cx = r[0, 0] * px + r[0, 1] * py + r[0, 2] * pz + t[0]
    cy = r[1, 0] * px + r[1, 1] * py + r[1, 2] * pz + t[1]
    cz = r[2, 0] * px + r[2, 1] * py + r[2, 2] * pz + t[2]
    in_front = cz > _MIN_Z
    z_safe = jnp.where(in_front, cz, 1.0)  # division by projected z
    u = jnp.floor((K[0, 0] * cx + K[0, 1] * cy) / z_safe + K[0, 2] + 0.5).astype(jnp.int32)
    v = jnp.floor(K[1, 1] * cy / z_safe + K[1, 2] + 0.5).astype(jnp.int32)
    inside = in_front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    d = depth[jnp.clip(v, 0, h - 1), jnp.clip(u, 0, w - 1)]
    sdf = d - cz
    update = inside & (d > 0) & (sdf > -truncation)
    obs = jnp.clip(sdf / truncation, -1.0, 1.0)
    new_weight = weight + 1.0
    tsdf = jnp.where(update, (tsdf * weight + obs) / new_weight, tsdf)
    weight = jnp.where(update, new_weight, weight)
    return tsdf, weight


def tsdf_integrate(depths, poses, K, voxel_size=0.05, truncation=0.20, masks=None, keep=True,
                   bounds=None, max_voxels=DEFAULT_MAX_VOXELS) -> TSDFVolume:
    """Fuse depth maps into a TSDF volume.

    depths: (N, H, W) float metres, 0 / non-finite where invalid; poses: (N, 4, 4)
    camera-to-world; K: (3, 3) intrinsics of the depth maps; masks: optional (N, H, W) bool,
    with keep=True True marks pixels to integrate (keep=False: True marks pixels to drop);
    dropped pixels count as invalid depth. bounds: optional (2, 3) world [min, max].
    """
    depths, poses, K, valid = _check_inputs(depths, poses, K, masks, keep)
    origin, dims = _grid_spec(depths, valid, poses, K, voxel_size, truncation, bounds,
                              max_voxels)
    tsdf = jnp.ones(dims, jnp.float32)
    weight = jnp.zeros(dims, jnp.float32)
    K32 = jnp.asarray(K, jnp.float32)
    origin32 = jnp.asarray(origin, jnp.float32)
    world_to_cam = np.linalg.inv(poses)[:, :3, :].astype(np.float32)
    for i in range(depths.shape[0]):
        tsdf, weight = _integrate_frame(tsdf, weight, depths[i], world_to_cam[i], K32,
                                        origin32, np.float32(voxel_size),
                                        np.float32(truncation))
    return TSDFVolume(np.asarray(tsdf), np.asarray(weight), np.asarray(origin),
                      float(voxel_size), float(truncation))


def _all_corners(observed: np.ndarray) -> np.ndarray:
    """(X-1, Y-1, Z-1) bool: cube (i, j, k) has all eight corners observed."""
    o = observed
    return (o[:-1, :-1, :-1] & o[1:, :-1, :-1] & o[:-1, 1:, :-1] & o[:-1, :-1, 1:]
            & o[1:, 1:, :-1] & o[1:, :-1, 1:] & o[:-1, 1:, 1:] & o[1:, 1:, 1:])


def extract_mesh(volume: TSDFVolume, min_weight: float = 1.0) -> trimesh.Trimesh:
    """Marching cubes at level 0 over cubes whose corners all have weight >= min_weight.

    Returns a trimesh.Trimesh in world coordinates (metres), faces oriented towards free
    space (positive TSDF); empty when no observed cube contains a zero crossing.
    """
    observed = volume.weight >= min_weight
    # Unobserved voxels read +1 so their cubes are cheap; their triangles are dropped below.
    values = np.where(observed, volume.tsdf, 1.0).astype(np.float32)
    if min(values.shape) < 2 or values.min() >= 0.0:
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), process=False)
    with warnings.catch_warnings():
        # skimage 0.26 sets array .shape in place, which numpy >= 2.5 deprecates.
        warnings.simplefilter("ignore", DeprecationWarning)
        verts, faces, _, _ = skimage.measure.marching_cubes(
            values, level=0.0, gradient_direction="descent", allow_degenerate=False)
    # Every marching-cubes triangle lies in one cube; its bounding-box midpoint, floored,
    # names that cube (the upper cube only when the triangle lies in a shared face, which is
    # the conservative choice). skimage's own `mask=` is tested on one corner only.
    tri = verts[faces]
    cube = np.floor(0.5 * (tri.min(1) + tri.max(1))).astype(np.int64)
    cube = np.minimum(cube, np.array(values.shape) - 2)
    ok = _all_corners(observed)[cube[:, 0], cube[:, 1], cube[:, 2]]
    faces = faces[ok]
    used = np.unique(faces)
    remap = np.zeros(len(verts), np.int64)
    remap[used] = np.arange(len(used))
    world = volume.origin + volume.voxel_size * verts[used].astype(np.float64)
    return trimesh.Trimesh(world, remap[faces], process=False)


def fuse(depths, poses, K, voxel_size=0.05, truncation=0.20, masks=None, keep=True,
         **kwargs) -> trimesh.Trimesh:
    """TSDF-fuse depth maps and mesh the result (VDN §4.1: 5 cm voxels, 20 cm truncation).

    depths: (N, H, W) metres; poses: (N, 4, 4) camera-to-world; K: (3, 3); masks: optional
    (N, H, W) bool (see `tsdf_integrate` for `keep`). Extra keyword arguments (bounds,
    max_voxels) go to `tsdf_integrate`. Save with `mesh.export('scene.ply')`.
    """
    volume = tsdf_integrate(depths, poses, K, voxel_size, truncation, masks, keep, **kwargs)
    return extract_mesh(volume)
