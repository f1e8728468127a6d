"""Synthetic driving scenes: KITTI raw layout and syntax, calibration / velodyne / oxts
consistency with the rendered depth and the generator's poses, exact analytic depth, the
culled ray caster against brute force, determinism, and the CLI.

Readers here are written from the KITTI devkit conventions, independently of the library.
"""
import filecmp
import os
import re
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from jaxdepth.data.synthetic import driving as synthetic
from jaxdepth.data.synthetic import render as sr
from jaxdepth.data.synthetic import textures as tx

W, H = 128, 64
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("syn"))
    summary = synthetic.write_driving_dataset(out, num_sequences=3, frames_per_sequence=5,
                                              width=W, height=H, seed=7, progress=False)
    return out, summary


# ---- independent readers (KITTI devkit conventions) ---------------------------------------

def read_calib(path):
    """Every 'key: numbers' line -> float array; the calib_time line kept as text."""
    out = {}
    with open(path) as f:
        for line in f:
            key, val = line.split(":", 1)
            if key == "calib_time":
                out[key] = val.strip()
            else:
                out[key] = np.array(val.split(), float)
    return out


def homog(r, t):
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = np.reshape(r, (3, 3)), t
    return m


def velo_to_cam2_projection(date_dir):
    """3x4 P_rect_02 @ R_rect_00 @ [R|T]_velo_to_cam, as KITTI's depth export builds it."""
    c = read_calib(os.path.join(date_dir, "calib_cam_to_cam.txt"))
    v = read_calib(os.path.join(date_dir, "calib_velo_to_cam.txt"))
    r_rect = np.eye(4)
    r_rect[:3, :3] = c["R_rect_00"].reshape(3, 3)
    return c["P_rect_02"].reshape(3, 4) @ r_rect @ homog(v["R"], v["T"])


def cam2_from_imu(date_dir):
    c = read_calib(os.path.join(date_dir, "calib_cam_to_cam.txt"))
    v = read_calib(os.path.join(date_dir, "calib_velo_to_cam.txt"))
    i = read_calib(os.path.join(date_dir, "calib_imu_to_velo.txt"))
    P = c["P_rect_02"].reshape(3, 4)
    r_rect = homog(c["R_rect_00"], np.zeros(3))
    t2 = homog(np.eye(3), np.linalg.solve(P[:, :3], P[:, 3]))
    return t2 @ r_rect @ homog(v["R"], v["T"]) @ homog(i["R"], i["T"])


def oxts_poses(drive_dir):
    """Devkit convertOxtsToPose: Mercator with scale = cos(lat of frame 0); R = Rz Ry Rx."""
    files = sorted(os.listdir(os.path.join(drive_dir, "oxts", "data")))
    rows = [np.loadtxt(os.path.join(drive_dir, "oxts", "data", f)) for f in files]
    er, scale, poses = 6378137.0, None, []
    for r in rows:
        lat, lon, alt, roll, pitch, yaw = r[:6]
        if scale is None:
            scale = np.cos(lat * np.pi / 180.0)
        t = [scale * lon * np.pi * er / 180.0,
             scale * er * np.log(np.tan((90.0 + lat) * np.pi / 360.0)), alt]
        rx = [[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]]
        ry = [[np.cos(pitch), 0, np.sin(pitch)], [0, 1, 0], [-np.sin(pitch), 0, np.cos(pitch)]]
        rz = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
        poses.append(homog(np.array(rz) @ np.array(ry) @ np.array(rx), t))
    return np.array(poses), np.array(rows)


def level_camera(x, y, z):
    """Camera x right = world -y, y down = world -z, z forward = world +x."""
    return homog(np.array([[0, 0, 1.0], [-1, 0, 0], [0, -1, 0]]), [x, y, z])


def kitti_K(w, h):
    return np.array([[0.58 * w, 0, 0.5 * w], [0, 1.92 * h, 0.5 * h], [0, 0, 1.0]])


# ---- layout and syntax ---------------------------------------------------------------------

def test_files_exist_in_kitti_layout(dataset):
    out, summary = dataset
    date = os.path.join(out, "2011_01_01")
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"):
        assert os.path.isfile(os.path.join(date, name))
    stamp = re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\.\d{9}$")
    for k in (1, 2, 3):
        drive = os.path.join(date, f"2011_01_01_drive_{k:04d}_sync")
        for sub in ("image_02", "oxts", "velodyne_points"):
            lines = open(os.path.join(drive, sub, "timestamps.txt")).read().splitlines()
            assert len(lines) == 5 and all(stamp.match(s) for s in lines)
        for i in range(5):
            f = f"{i:010d}"
            def read(*parts):
                return cv2.imread(os.path.join(drive, *parts), cv2.IMREAD_UNCHANGED)

            img = read("image_02", "data", f + ".png")
            assert img.shape == (H, W, 3) and img.dtype == np.uint8
            gt = read("proj_depth", "groundtruth", "image_02", f + ".png")
            assert gt.shape == (H, W) and gt.dtype == np.uint16 and (gt > 0).mean() > 0.3
            mat = read("material_02", "data", f + ".png")
            assert mat.dtype == np.uint8 and mat.max() < len(synthetic.MATERIALS)
            assert np.all(gt[mat == 0] == 0)                   # sky has no depth
            nbytes = os.path.getsize(os.path.join(drive, "velodyne_points", "data", f + ".bin"))
            assert nbytes % 16 == 0 and nbytes > 16 * 10000
            vals = open(os.path.join(drive, "oxts", "data", f + ".txt")).read().split()
            assert len(vals) == 30
            assert all(v.lstrip("-").isdigit() for v in vals[25:])
    assert not os.path.exists(os.path.join(date, "2011_01_01_drive_0001_sync", "image_03"))


def test_calib_has_kitti_keys_and_normalised_intrinsics(dataset):
    out, summary = dataset
    date = os.path.join(out, "2011_01_01")
    c = read_calib(os.path.join(date, "calib_cam_to_cam.txt"))
    v = read_calib(os.path.join(date, "calib_velo_to_cam.txt"))
    i = read_calib(os.path.join(date, "calib_imu_to_velo.txt"))
    keys = {"calib_time", "corner_dist"}
    for k in range(4):
        keys |= {f"{p}_0{k}" for p in ("S", "K", "D", "R", "T", "S_rect", "R_rect", "P_rect")}
    assert set(c) == keys
    assert set(v) == {"calib_time", "R", "T", "delta_f", "delta_c"}
    assert set(i) == {"calib_time", "R", "T"}
    P2, P3 = c["P_rect_02"].reshape(3, 4), c["P_rect_03"].reshape(3, 4)
    np.testing.assert_allclose(P2[:, :3], kitti_K(W, H), rtol=1e-6)
    np.testing.assert_allclose(summary["K"], kitti_K(W, H), rtol=1e-6)
    assert (P2[0, 3] - P3[0, 3]) / P2[0, 0] == pytest.approx(0.54, abs=1e-6)
    r = v["R"].reshape(3, 3)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-5)
    # velodyne x (forward) maps to camera z, y (left) to -x, z (up) to -y.
    np.testing.assert_allclose(np.abs(r), [[0, 1, 0], [0, 0, 1], [1, 0, 0]], atol=0.03)


def test_split_files_by_sequence_with_neighbours(dataset):
    out, summary = dataset
    lines = {s: open(os.path.join(out, "splits", f"{s}_files.txt")).read().splitlines()
             for s in ("train", "val", "test")}
    seqs = {s: {ln.split()[0] for ln in v} for s, v in lines.items()}
    assert seqs["train"] and seqs["val"] and seqs["test"]
    assert not (seqs["train"] & seqs["val"]) and not (seqs["train"] | seqs["val"]) & seqs["test"]
    for split in ("train", "val"):
        for ln in lines[split]:
            folder, idx, side = ln.split()
            assert side == "l" and re.match(r"^2011_01_01/2011_01_01_drive_\d{4}_sync$", folder)
            for j in (int(idx) - 1, int(idx), int(idx) + 1):
                path = os.path.join(out, folder, "image_02", "data", f"{j:010d}.png")
                assert os.path.isfile(path)
    assert len(lines["test"]) == 5 and len(lines["train"]) == 3
    assert summary["counts"] == {s: len(v) for s, v in lines.items()}


# ---- geometric consistency -----------------------------------------------------------------

def test_velodyne_points_land_on_rendered_depth(dataset):
    out, _ = dataset
    date = os.path.join(out, "2011_01_01")
    proj = velo_to_cam2_projection(date)
    drive = os.path.join(date, "2011_01_01_drive_0002_sync")
    interp_err, rel_err = [], {0: [], -1: []}
    for i in range(5):
        pts = np.fromfile(os.path.join(drive, "velodyne_points", "data", f"{i:010d}.bin"),
                          np.float32).reshape(-1, 4)
        gt = cv2.imread(os.path.join(drive, "proj_depth", "groundtruth", "image_02",
                                     f"{i:010d}.png"), cv2.IMREAD_UNCHANGED) / 256.0
        x = np.concatenate([pts[:, :3], np.ones((len(pts), 1))], 1).astype(np.float64)
        p = x @ proj.T
        p = p[p[:, 2] > 0.5]
        z, uf, vf = p[:, 2], p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
        # Nearest pixel (0-based centres), and the MATLAB-style "- 1" for comparison.
        for shift in (0, -1):
            u, v = np.round(uf).astype(int) + shift, np.round(vf).astype(int) + shift
            ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
            d = gt[v[ok], u[ok]]
            rel_err[shift].append((np.abs(d - z[ok]) / z[ok])[d > 0])
        # Pixel rounding aside: inverse depth is affine in (u, v) on a plane, so its bilinear
        # interpolation between 4 pixels on one surface gives the depth at the exact point.
        u0, v0 = np.floor(uf).astype(int), np.floor(vf).astype(int)
        ok = (u0 >= 0) & (u0 < W - 1) & (v0 >= 0) & (v0 < H - 1)
        u0, v0, fu, fv, z = u0[ok], v0[ok], (uf - np.floor(uf))[ok], (vf - np.floor(vf))[ok], z[ok]
        q = np.stack([gt[v0, u0], gt[v0, u0 + 1], gt[v0 + 1, u0], gt[v0 + 1, u0 + 1]], 1)
        same = (q.min(1) > 0) & (q.max(1) < 1.1 * q.min(1))
        iq = 1.0 / np.where(q > 0, q, 1.0)
        inv = (iq[:, 0] * (1 - fu) + iq[:, 1] * fu) * (1 - fv) \
            + (iq[:, 2] * (1 - fu) + iq[:, 3] * fu) * fv
        interp_err.append(np.abs(1.0 / inv - z)[same])
    e = np.concatenate(interp_err)
    assert len(e) > 5000
    # Few-cm agreement except where the 4 pixels straddle an edge the velodyne sees differently.
    assert np.median(e) < 0.005 and np.mean(e < 0.05) > 0.85
    r0, r1 = np.concatenate(rel_err[0]), np.concatenate(rel_err[-1])
    assert np.mean(r0 < 0.02) > 0.7
    # P_rect gives 0-based pixel centres: the MATLAB-style "- 1" lands on the wrong pixel.
    assert np.mean(r1 < 0.02) < np.mean(r0 < 0.02) - 0.3


def test_oxts_trajectory_recovers_camera_poses(dataset):
    out, summary = dataset
    date = os.path.join(out, "2011_01_01")
    cam_imu = cam2_from_imu(date)
    for seq in summary["sequences"]:
        imu_poses, _ = oxts_poses(seq["path"])
        cams = imu_poses @ np.linalg.inv(cam_imu)
        truth = seq["cam_to_world"]
        for i in range(len(cams)):
            rel = np.linalg.inv(cams[0]) @ cams[i]
            rel_t = np.linalg.inv(truth[0]) @ truth[i]
            np.testing.assert_allclose(rel, rel_t, atol=1e-6)
        # Absolute: the devkit's Mercator frame is the road frame moved by world_to_mercator.
        np.testing.assert_allclose(cams, seq["world_to_mercator"] @ truth, atol=1e-5, rtol=0)
        # A level camera 1.65 m above the road (small pitch / roll only).
        assert np.all(np.abs(truth[:, 2, 3] - 1.65) < 0.02)
        assert np.all(np.abs(truth[:, 2, 1] + 1.0) < 0.01)


def test_oxts_motion_fields_agree_with_positions(dataset):
    out, summary = dataset
    for seq in summary["sequences"]:
        poses, rows = oxts_poses(seq["path"])
        dt = np.diff(seq["times"])
        speed = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) / dt
        vf_mid = 0.5 * (rows[1:, 8] + rows[:-1, 8])
        np.testing.assert_allclose(speed, vf_mid, rtol=5e-3)
        assert np.all((rows[:, 8] > 7.5) & (rows[:, 8] < 12.5))
        yaw_rate = np.diff(np.unwrap(rows[:, 5])) / dt
        np.testing.assert_allclose(yaw_rate, 0.5 * (rows[1:, 22] + rows[:-1, 22]), atol=3e-3)
        np.testing.assert_allclose(np.hypot(rows[:, 6], rows[:, 7]),       # |(vn, ve)|
                                   np.hypot(rows[:, 8], rows[:, 9]))       # |(vf, vl)|
        assert np.all(np.abs(rows[:, 13] - 9.81) < 0.3)        # az: gravity at ~level


def test_road_depth_is_analytic_for_level_camera():
    scene = synthetic.make_driving_world(3)
    w, h = 160, 64
    K = kitti_K(w, h)
    out = synthetic.render(scene, level_camera(2.0, synthetic.LANE_Y, 1.65), K, w, h)
    v = np.arange(h, dtype=float)[:, None] * np.ones((1, w))
    below = v > K[1, 2] + 0.5
    analytic = 1.65 * K[1, 1] / np.where(below, v - K[1, 2], 1.0)
    mat = out["material"]
    ids = synthetic.MATERIAL_IDS
    road = below & np.isin(mat, [ids["road"], ids["lane_marking"]])
    assert road.sum() > 0.25 * below.sum()
    np.testing.assert_allclose(out["depth"][road], analytic[road], rtol=1e-5)
    # Nothing below the horizon can be farther than the road, and nothing there is sky.
    assert np.all(out["depth"][below] <= analytic[below] * (1 + 1e-5))
    assert np.all(mat[below] != 0)
    assert np.all(out["depth"][~below & (mat == 0)] == 0)


def _tiny_scene():
    b = sr.SceneBuilder(tx.default_atlas())
    look = b.add_look(tx.Look(texture=0))
    b.add_box((10.0, -1.0, 0.0), (11.0, 1.0, 2.0), 1, look)          # a block ahead
    b.add_cylinder((6.0, 3.0), 0.5, 0.0, 3.0, 2, look)                 # a pole to the left
    b.add_box((-20.0, -20.0, -5.0), (40.0, 20.0, 15.0), 3, look)      # a room around it all
    car = b.add_object((30.0, -4.0, 0.0), yaw=0.3, velocity=(-2.0, 0.0, 0.0))
    b.add_box((-2.0, -1.0, 0.0), (2.0, 1.0, 1.5), 4, look, obj=car)
    b.add_plane((0, 0, 1), 0.0, 5, look, (1, 0, 0), (0, 1, 0))
    return b.build()


def test_box_room_and_cylinder_depths_are_exact():
    scene = _tiny_scene()
    w, h = 96, 48
    K = kitti_K(w, h)
    cam = level_camera(0.0, 0.0, 1.0)
    out = synthetic.render(scene, cam, K, w, h)
    cx, cy = int(K[0, 2]), int(K[1, 2])
    assert out["depth"][cy, cx] == pytest.approx(10.0, rel=1e-6)        # front face of the block
    # The room seen from inside (top-left pixel looks up-left past the block and the pole):
    # first crossing of the ray (1, -xn, -yn) with the walls y = 20, x = 40, ceiling z = 15.
    xn, yn = (0 - K[0, 2]) / K[0, 0], (0 - K[1, 2]) / K[1, 1]
    assert out["material"][0, 0] == 3
    assert out["depth"][0, 0] == pytest.approx(min(20.0 / -xn, 40.0, 14.0 / -yn), rel=1e-6)
    # Below the horizon the road plane (z = 0) inside the room: depth 1 * fy / (v - cy).
    assert out["depth"][h - 1, 0] == pytest.approx(K[1, 1] / (h - 1 - K[1, 2]), rel=1e-6)
    # The pole: the pixel column through its axis meets the surface at x = 6 - 0.5.
    pole_u = K[0, 2] + K[0, 0] * (-3.0 / 6.0)
    uu = int(round(pole_u))
    xn = (uu - K[0, 2]) / K[0, 0]
    # Ray (1, -xn) in the xy-plane against the circle centred (6, 3), radius 0.5.
    a, bq, c = 1 + xn * xn, -(6.0 - 3.0 * xn), 36.0 + 9.0 - 0.25
    t = (-bq - np.sqrt(bq * bq - a * c)) / a
    assert out["material"][cy, uu] == 2
    assert out["depth"][cy, uu] == pytest.approx(t, rel=1e-6)


@pytest.mark.parametrize("kind", ["pinhole", "spherical"])
def test_culled_cast_equals_brute_force(kind):
    seq = synthetic.make_driving_sequence(5, num_frames=12)
    scene = seq.scene
    i = 9
    if kind == "pinhole":
        rays = sr.pinhole_rays(seq.cam_to_world(2)[i], kitti_K(96, 40), 96, 40)
    else:
        rays = sr.spherical_rays(seq.velo_to_world()[i], synthetic.VELO_ELEVATIONS[::4], 2.0)
    t, prim = sr.cast(scene, rays, seq.times[i])
    full = [(0, rays.dirs.shape[0], 0, rays.dirs.shape[1])]
    rays.rects = lambda corners: [full] * len(corners)
    t_bf, prim_bf = sr.cast(scene, rays, seq.times[i])
    np.testing.assert_array_equal(prim, prim_bf)
    np.testing.assert_array_equal(t, t_bf)
    assert len(np.unique(prim)) > 10


def test_lead_car_keeps_its_distance_while_oncoming_cars_approach():
    # The "holes" case: a car ahead at about the camera's speed stays at the same depth.
    seq = next(q for q in (synthetic.make_driving_sequence(s, num_frames=11) for s in range(6))
               if np.any(np.abs(q.scene.obj_vel[:, 0] - q.trajectory.v0) < 1.0))
    assert np.any(seq.scene.obj_vel[:, 0] < -7.0)                        # oncoming traffic
    w, h = 160, 64
    moving = synthetic.MATERIAL_IDS["car_moving"]
    poses = seq.cam_to_world(2)
    depth = []
    for i in (0, 10):
        out = synthetic.render(seq.scene, poses[i], kitti_K(w, h), w, h, seq.times[i])
        lead = out["material"][:, w // 2 - 12: w // 2 + 8] == moving      # own lane, ahead
        assert lead.sum() > 10
        depth.append(np.median(out["depth"][:, w // 2 - 12: w // 2 + 8][lead]))
    travelled = np.linalg.norm(poses[10][:3, 3] - poses[0][:3, 3])
    assert travelled > 8.0 and abs(depth[1] - depth[0]) < 2.0


def test_blank_surfaces_are_nearly_textureless():
    ids = synthetic.MATERIAL_IDS
    grads = {"facade_blank": [], "wall_blank": [], "facade_textured": []}
    for seed in range(3):
        seq = synthetic.make_driving_sequence(seed, num_frames=11)
        out = synthetic.render(seq.scene, seq.cam_to_world(2)[10], kitti_K(320, 96), 320, 96,
                               seq.times[10])
        g = cv2.cvtColor(out["image"], cv2.COLOR_RGB2GRAY)
        mag = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))
        for name in grads:      # interiors only: edges of a blank wall are texture too
            inner = cv2.erode((out["material"] == ids[name]).astype(np.uint8), np.ones((5, 5)))
            grads[name].append(mag[inner > 0])
    blank = np.concatenate(grads["facade_blank"] + grads["wall_blank"])
    textured = np.concatenate(grads["facade_textured"])
    assert len(blank) > 1000 and len(textured) > 1000
    assert blank.mean() < 0.1 * textured.mean()


def test_velodyne_road_returns_lie_on_the_road_plane():
    seq = synthetic.make_driving_sequence(7, num_frames=5, width=W, height=H, index=1)
    velo = seq.velo_to_world()[2]
    pts = synthetic.velodyne_scan(seq.scene, velo, seq.times[2])
    road = pts[:, 3] == np.float32(synthetic.REFLECTANCE[synthetic.MATERIAL_IDS["road"]])
    world = pts[road, :3].astype(np.float64) @ velo[:3, :3].T + velo[:3, 3]
    assert road.sum() > 1000 and np.abs(world[:, 2]).max() < 1e-4
    rng = np.linalg.norm(pts[:, :3], axis=1)
    assert rng.max() <= synthetic.VELO_MAX_RANGE + 1e-3
    el = np.degrees(np.arcsin(pts[:, 2] / rng))
    assert el.max() < 2.01 and el.min() > -24.81
    assert len(np.unique(np.round(el, 1))) > 60                         # 64 beams


def test_texture_lookup_matches_scipy_bilinear_with_reflection():
    from scipy import ndimage
    atlas = tx.default_atlas()
    k, n = atlas.index("gravel"), tx.SOURCE_SIZE
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-3 * n, 3 * n, 2000), rng.uniform(-3 * n, 3 * n, 2000)
    for level in (0, 2):
        side = 2 * n >> level
        plane = atlas.texels[0, atlas.offset[k, level]: atlas.offset[k, level] + side * side]
        src = plane.reshape(side, side)[: side // 2, : side // 2]     # one un-mirrored tile
        got = tx.sample(atlas, k, x, y, np.full(len(x), 2.0 ** level))[:, 0]
        # Texel centres at integer + 0.5; 'reflect' is the mirrored (edge-repeating) tiling.
        want = ndimage.map_coordinates(src.astype(np.float64), [y / 2 ** level - 0.5,
                                                                x / 2 ** level - 0.5],
                                       order=1, mode="reflect")
        np.testing.assert_allclose(got, want, atol=1e-5)


# ---- determinism, formats, CLI, timing -----------------------------------------------------

def _tree_equal(a, b):
    cmp = filecmp.dircmp(a, b)
    if cmp.left_only or cmp.right_only or cmp.diff_files:
        return False
    _, mismatch, errors = filecmp.cmpfiles(a, b, cmp.common_files, shallow=False)
    return not mismatch and not errors and all(_tree_equal(os.path.join(a, d), os.path.join(b, d))
                                               for d in cmp.common_dirs)


def test_same_seed_gives_identical_bytes(tmp_path):
    kw = dict(num_sequences=2, frames_per_sequence=3, width=64, height=32, val_sequences=0,
              progress=False)
    synthetic.write_driving_dataset(str(tmp_path / "a"), seed=3, **kw)
    synthetic.write_driving_dataset(str(tmp_path / "b"), seed=3, **kw)
    synthetic.write_driving_dataset(str(tmp_path / "c"), seed=4, **kw)
    assert _tree_equal(str(tmp_path / "a"), str(tmp_path / "b"))
    assert not _tree_equal(str(tmp_path / "a"), str(tmp_path / "c"))


def _jpeg_sampling(path):
    """(h, v) sampling factors of each component from the SOF0 marker."""
    data = open(path, "rb").read()
    k = data.index(b"\xff\xc0")
    n = data[k + 9]
    return [(data[k + 11 + 3 * c] >> 4, data[k + 11 + 3 * c] & 15) for c in range(n)]


def test_cli_jpg_and_right_camera(tmp_path):
    out = str(tmp_path / "cli")
    cmd = [sys.executable, os.path.join(REPO, "bin", "make_synthetic.py"), "--out", out,
           "--kind", "driving", "--num_sequences", "3", "--frames", "3", "--width", "64",
           "--height", "32", "--seed", "1", "--jpg", "--right_camera", "--noprogress"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    drive = os.path.join(out, "2011_01_01", "2011_01_01_drive_0001_sync")
    for cam in ("image_02", "image_03"):
        f = os.path.join(drive, cam, "data", "0000000001.jpg")
        assert cv2.imread(f).shape == (32, 64, 3)
        assert _jpeg_sampling(f) == [(2, 2), (1, 1), (1, 1)]          # 4:2:0
    train = open(os.path.join(out, "splits", "train_files.txt")).read().split("\n")
    assert {ln.split()[2] for ln in train if ln} == {"l", "r"}


def test_right_camera_sits_one_baseline_to_the_right():
    seq = synthetic.make_driving_sequence(2, num_frames=3)
    rel = np.linalg.inv(seq.cam_to_world(2)) @ seq.cam_to_world(3)
    np.testing.assert_allclose(rel[:, :3, :3], np.broadcast_to(np.eye(3), (3, 3, 3)), atol=1e-9)
    np.testing.assert_allclose(rel[:, :3, 3], [[0.54, 0, 0]] * 3, atol=1e-9)


def test_render_time_640x192():
    seq = synthetic.make_driving_sequence(0, num_frames=40)
    pose, K = seq.cam_to_world(2)[20], seq.calib.K
    synthetic.render(seq.scene, pose, K, 640, 192, seq.times[20])
    t0 = time.perf_counter()
    for _ in range(3):
        synthetic.render(seq.scene, pose, K, 640, 192, seq.times[20])
    sec = (time.perf_counter() - t0) / 3
    print(f"\nrender 640x192: {sec:.3f} s per frame")
    assert sec < 5.0
