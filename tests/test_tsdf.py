"""TSDF fusion: the update rule against its closed form on a fronto-parallel plane, meshing
of partially observed volumes, and reconstruction of a ray-cast box room (exact depth) scored
with VDN Eq. 11 against the analytic room surface."""
import numpy as np
import pytest
import trimesh

from jaxdepth.recon import metrics, tsdf

ROOM = np.array([[0.0, 0.0, 0.0], [4.0, 3.0, 2.5]])
FURNITURE = np.array([[2.5, 0.5, 0.0], [3.3, 1.2, 0.8]])
H, W = 60, 80
K = np.array([[40.0, 0, (W - 1) / 2], [0, 40.0, (H - 1) / 2], [0, 0, 1]])  # 90 deg h-fov


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    """Camera-to-world (OpenCV axes: x right, y down, z forward)."""
    f = np.asarray(target, float) - eye
    f /= np.linalg.norm(f)
    right = np.cross(f, up)
    right /= np.linalg.norm(right)
    T = np.eye(4)
    T[:3, :3] = np.stack([right, np.cross(f, right), f], 1)
    T[:3, 3] = eye
    return T


def render_room(pose):
    """Exact z-depth (H, W) of the room interior with one furniture box, by ray casting."""
    ys, xs = np.mgrid[0:H, 0:W]
    rays = np.stack([xs, ys, np.ones_like(xs)], -1).reshape(-1, 3) @ np.linalg.inv(K).T
    d = rays @ pose[:3, :3].T           # world direction whose camera z component is 1
    o = pose[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        exit_t = np.where(d > 0, (ROOM[1] - o) / d, (ROOM[0] - o) / d)
        exit_t = np.where(d == 0, np.inf, exit_t).min(1)
        t1, t2 = (FURNITURE[0] - o) / d, (FURNITURE[1] - o) / d
    enter = np.nanmax(np.minimum(t1, t2), 1)
    leave = np.nanmin(np.maximum(t1, t2), 1)
    hit = (leave >= enter) & (enter > 0)
    return np.where(hit, np.minimum(enter, exit_t), exit_t).reshape(H, W)


def room_poses():
    poses = []
    for eye in ([1.4, 1.5, 1.3], [2.2, 2.2, 1.6]):
        eye = np.array(eye)
        for yaw in np.radians(np.arange(0, 360, 60)):
            for pitch in np.radians([-45.0, 0.0, 45.0]):
                direction = [np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch),
                             np.sin(pitch)]
                poses.append(look_at(eye, eye + direction))
    return np.stack(poses)


def room_mesh():
    """Ground-truth surface: the room's six walls and the furniture without its hidden base."""
    room = trimesh.creation.box(bounds=ROOM)
    box = trimesh.creation.box(bounds=FURNITURE)
    box.update_faces(box.face_normals[:, 2] > -0.5)
    mesh = trimesh.util.concatenate([room, box])
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=0.1)
    return trimesh.Trimesh(v, f, process=False)


@pytest.fixture(scope="module")
def room():
    poses = room_poses()
    depths = np.stack([render_room(p) for p in poses]).astype(np.float32)
    return depths, poses, room_mesh()


def test_room_from_exact_depth_has_high_fscore(room):
    depths, poses, gt = room
    mesh = tsdf.fuse(depths, poses, K)
    p, r, f = metrics.mesh_prf(mesh, gt, eps=0.05)
    print(f"room: precision {p:.4f} recall {r:.4f} F {f:.4f} ({len(mesh.faces)} faces)")
    assert f > 0.9 and p > 0.9 and r > 0.9


def test_corrupted_patch_lowers_precision_and_masking_restores_it(room):
    depths, poses, gt = room
    clean_p, _, _ = metrics.mesh_prf(tsdf.fuse(depths, poses, K), gt)
    bad = np.zeros(depths.shape, bool)
    bad[::3, 10:40, 20:60] = True                    # a third of the frames, a central patch
    corrupted = np.where(bad, depths + 0.5, depths)
    bad_p, _, _ = metrics.mesh_prf(tsdf.fuse(corrupted, poses, K), gt)
    masked_p, _, masked_f = metrics.mesh_prf(tsdf.fuse(corrupted, poses, K, masks=~bad), gt)
    dropped_p, _, _ = metrics.mesh_prf(
        tsdf.fuse(corrupted, poses, K, masks=bad, keep=False), gt)
    print(f"precision clean {clean_p:.4f} corrupted {bad_p:.4f} masked {masked_p:.4f}")
    assert bad_p < clean_p - 0.05
    assert masked_p > clean_p - 0.01 and masked_f > 0.9
    assert dropped_p == masked_p


def plane_volume(depth_values, masks=None, keep=True, truncation=0.2):
    """Camera at the origin looking along +z at fronto-parallel planes (one per frame)."""
    n = len(depth_values)
    depths = np.stack([np.full((H, W), d, np.float32) for d in depth_values])
    poses = np.repeat(np.eye(4)[None], n, 0)
    # z centres 0.3125 + 0.05 k never fall on d + truncation, so no voxel is a tie.
    bounds = np.array([[-0.2, -0.15, 0.3125], [0.2, 0.15, 1.6]])
    return tsdf.tsdf_integrate(depths, poses, K, voxel_size=0.05, truncation=truncation,
                               masks=masks, keep=keep, bounds=bounds)


def closed_form(z, planes, truncation=0.2):
    obs = [(np.clip((d - z) / truncation, -1, 1), d - z > -truncation) for d in planes]
    weight = sum(m.astype(float) for _, m in obs)
    total = sum(np.where(m, v, 0.0) for v, m in obs)
    return np.where(weight > 0, total / np.maximum(weight, 1), 1.0), weight


def test_update_is_the_running_average_of_truncated_sdfs():
    vol = plane_volume([1.0, 1.1])
    z = vol.origin[2] + vol.voxel_size * np.arange(vol.tsdf.shape[2])
    want_tsdf, want_w = closed_form(z, [1.0, 1.1])
    centre = vol.tsdf.shape[0] // 2, vol.tsdf.shape[1] // 2
    # Voxels within the frustum (|x|, |y| < z at 90 degrees) see both planes.
    np.testing.assert_allclose(vol.tsdf[centre], want_tsdf, atol=1e-6)
    np.testing.assert_array_equal(vol.weight[centre], want_w)
    assert {0.0, 1.0, 2.0} <= set(np.unique(want_w))


def test_masked_pixels_are_not_integrated():
    mask = np.ones((2, H, W), bool)
    mask[1, :, : W // 2] = False     # frame 2 drops the left half (x < 0)
    vol = plane_volume([1.0, 1.1], masks=mask)
    z = vol.origin[2] + vol.voxel_size * np.arange(vol.tsdf.shape[2])
    x = vol.origin[0] + vol.voxel_size * np.arange(vol.tsdf.shape[0])
    cy = vol.tsdf.shape[1] // 2
    left, right = np.flatnonzero(x < -0.06)[-1], np.flatnonzero(x > 0.06)[0]
    sel = z > 0.5  # far enough that |x| / z keeps the voxel well inside one image half
    np.testing.assert_allclose(vol.tsdf[left, cy, sel], closed_form(z, [1.0])[0][sel], atol=1e-6)
    np.testing.assert_allclose(vol.tsdf[right, cy, sel], closed_form(z, [1.0, 1.1])[0][sel],
                               atol=1e-6)
    inverse = plane_volume([1.0, 1.1], masks=~mask, keep=False)
    np.testing.assert_array_equal(inverse.tsdf, vol.tsdf)


def test_unobserved_voxels_make_no_surface():
    """Half the volume is unobserved and holds values of the other sign: no triangle there,
    while the observed half's sphere is meshed up to the boundary."""
    g = np.mgrid[0:24, 0:24, 0:24].astype(np.float32)
    sdf = np.linalg.norm(g - 11.5, axis=0) - 7.0
    weight = (g[0] < 12).astype(np.float32)
    values = np.where(weight > 0, np.clip(sdf / 3, -1, 1), -1.0).astype(np.float32)
    vol = tsdf.TSDFVolume(values, weight, np.array([1.0, 2.0, 3.0]), 0.1, 0.3)
    mesh = tsdf.extract_mesh(vol)
    local = (mesh.vertices - vol.origin) / vol.voxel_size
    assert local[:, 0].max() <= 11.0 + 1e-6           # only cubes with all corners observed
    radius = np.linalg.norm(local - 11.5, axis=1)
    np.testing.assert_allclose(radius, 7.0, atol=0.3)  # vertices on the sphere, in world units
    assert local[:, 0].min() < 5.0


def test_grid_guard_and_input_errors():
    depth = np.full((1, H, W), 2.0, np.float32)
    depth[0, 0, 0] = 1e4                              # one far outlier
    with pytest.raises(ValueError, match="max_voxels"):
        tsdf.fuse(depth, np.eye(4)[None], K)
    with pytest.raises(ValueError, match="poses"):
        tsdf.fuse(depth, np.eye(4), K)
    bad_pose = np.eye(4)[None].copy()
    bad_pose[0, 0, 0] = np.inf
    with pytest.raises(ValueError, match=r"poses\[0\]"):
        tsdf.fuse(depth, bad_pose, K)
    with pytest.raises(ValueError, match="masks"):
        tsdf.fuse(depth, np.eye(4)[None], K, masks=np.ones((1, H, W), np.uint8))
    with pytest.raises(ValueError, match="no valid depth"):
        tsdf.fuse(np.zeros((1, H, W)), np.eye(4)[None], K)


def test_mesh_exports_to_ply(tmp_path):
    mesh = tsdf.fuse(np.full((1, H, W), 1.5, np.float32), np.eye(4)[None], K)
    assert len(mesh.faces) > 100
    np.testing.assert_allclose(mesh.vertices[:, 2], 1.5, atol=1e-3)  # the plane, in metres
    path = tmp_path / "plane.ply"
    mesh.export(path)
    back = trimesh.load(path, process=False)
    np.testing.assert_allclose(back.vertices, mesh.vertices, atol=1e-5)
