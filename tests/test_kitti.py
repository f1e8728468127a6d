"""KITTI raw / odometry loading on hand-made KITTI-format trees: calibration parsing, K,
oxts poses (analytic trajectories), GPS, timestamps, splits and every bad-input case."""
import os

import cv2
import numpy as np
import pytest

import kitti_fixtures as kf
from jaxdepth.data import calib as C
from jaxdepth.data.augment import AugmentSettings, resize_image
from jaxdepth.data.errors import (CalibrationError, DataError, ImageError, MissingFrameError,
                                  SplitFileError)
from jaxdepth.data.kitti import KITTIOdometryDataset, KITTIRawDataset
from jaxdepth.data.splits import parse_split_lines, read_split_file

CAM_TO_CAM = """calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_00: 1.392000e+03 5.120000e+02
K_00: 9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 0.000000e+00 0.000000e+00 1.000000e+00
D_00: -3.728755e-01 2.037299e-01 2.219027e-03 1.383707e-03 -7.233722e-02
R_00: 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00
T_00: 2.573699e-16 -1.059758e-16 1.614870e-16
S_rect_00: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_rect_02: 1.242000e+03 3.750000e+02
R_rect_02: 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
"""


def test_read_calib_file_real_syntax(tmp_path):
    p = tmp_path / "calib_cam_to_cam.txt"
    p.write_text(CAM_TO_CAM)
    cal = C.read_calib_file(p)
    assert "calib_time" not in cal
    assert cal["corner_dist"].tolist() == [0.0995]
    P = C.calib_matrix(cal, "P_rect_02", (3, 4), p)
    assert P[0, 0] == 721.5377 and P[0, 2] == 609.5593 and P[0, 3] == 44.85728
    assert P[1, 2] == 172.854 and P[2, 3] == 0.002745884
    assert C.calib_matrix(cal, "S_rect_02", (2,)).tolist() == [1242.0, 375.0]
    R = C.calib_matrix(cal, "R_rect_00", (3, 3))
    assert R[0, 1] == 0.00983776 and R[2, 0] == 0.007402527
    # camera-2 offset: P = K [I | t]  ->  t = K^-1 P[:, 3]
    t = C.projection_offset(P)[:3, 3]
    assert t[2] == pytest.approx(0.002745884)
    assert t[0] == pytest.approx((44.85728 - 609.5593 * 0.002745884) / 721.5377)
    with pytest.raises(CalibrationError, match="P_rect_03"):
        C.calib_matrix(cal, "P_rect_03", (3, 4), p)


def test_calib_line_without_colon(tmp_path):
    p = tmp_path / "calib.txt"
    p.write_text("P0: 1 2 3\nthis is not a key value line\n")
    with pytest.raises(CalibrationError, match=r"calib.txt:2"):
        C.read_calib_file(p)


def test_scale_intrinsics_arithmetic():
    K = np.array([[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]])
    K2 = C.scale_intrinsics(K, (1242, 375), (640, 192))
    sx, sy = 640 / 1242, 192 / 375
    # pixel centres at integers: x' + 0.5 = (x + 0.5) * s
    np.testing.assert_allclose(K2, [[721.5377 * sx, 0, 610.0593 * sx - 0.5],
                                    [0, 721.5377 * sy, 173.354 * sy - 0.5], [0, 0, 1]])
    np.testing.assert_allclose(C.normalised_intrinsics(640, 192),
                               [[371.2, 0, 319.5], [0, 368.64, 95.5], [0, 0, 1]])


def test_oxts_straight_line_east():
    lat0, lon0, R = 49.01, 8.43, C.EARTH_RADIUS
    d = np.arange(6) * 1.37
    oxts = np.zeros((6, 30))
    oxts[:, 0] = lat0
    oxts[:, 1] = lon0 + np.rad2deg(d / (R * np.cos(np.deg2rad(lat0))))
    oxts[:, 2] = 112.0 + 0.1 * np.arange(6)
    poses = C.oxts_to_poses(oxts)
    np.testing.assert_allclose(poses[:, :3, :3], np.tile(np.eye(3), (6, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(poses[:, :3, 3], np.stack([d, 0 * d, 0.1 * np.arange(6)], 1),
                               atol=1e-6)


def test_oxts_straight_line_heading_with_attitude():
    """Constant heading 30 deg north of east, pitch and roll: each step moves the IMU along
    its own x axis, so relative poses are pure translations along x."""
    lat0, lon0, R = 48.9, 8.5, C.EARTH_RADIUS
    yaw, pitch, roll, step = np.deg2rad(30.0), np.deg2rad(2.0), np.deg2rad(-1.0), 0.9
    fwd = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), -np.sin(pitch)])
    n = 5
    east, north, up = (np.arange(n)[:, None] * step * fwd).T
    oxts = np.zeros((n, 30))
    oxts[:, 0] = lat0 + np.rad2deg(north / R)          # sphere of the Mercator projection
    oxts[:, 1] = lon0 + np.rad2deg(east / (R * np.cos(np.deg2rad(lat0))))
    oxts[:, 2] = 100 + up
    oxts[:, 3:6] = roll, pitch, yaw
    poses = C.oxts_to_poses(oxts)
    rel = np.linalg.inv(poses[1:]) @ poses[0]          # imu_0 -> imu_i
    for i, T in enumerate(rel, start=1):
        np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-9)
        np.testing.assert_allclose(T[:3, 3], [-step * i, 0, 0], atol=2e-4)


def test_rotation_rpy_convention():
    # yaw rotates the IMU x axis (east) towards north; pitch > 0 points the nose down
    np.testing.assert_allclose(C.rotation_rpy(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(C.rotation_rpy(0, np.pi / 2, 0) @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(C.rotation_rpy(np.pi / 2, 0, 0) @ [0, 1, 0], [0, 0, 1], atol=1e-12)


def test_gps_to_local_enu_small_displacements():
    a, e2 = 6378137.0, 6.69437999014e-3
    lat0, lon0 = np.deg2rad(49.0), np.deg2rad(8.4)
    n_rad = a / np.sqrt(1 - e2 * np.sin(lat0) ** 2)                  # prime vertical
    m_rad = a * (1 - e2) / (1 - e2 * np.sin(lat0) ** 2) ** 1.5       # meridional
    dlat, dlon = 2e-6, 3e-6                                          # radians, ~13-20 m
    enu = C.gps_to_local_enu(np.rad2deg(lat0 + dlat), np.rad2deg(lon0 + dlon), 113.0,
                             49.0, 8.4, 110.0)
    np.testing.assert_allclose(enu, [n_rad * np.cos(lat0) * dlon, m_rad * dlat, 3.0],
                               atol=2e-3)


def test_timestamps_both_formats(tmp_path):
    raw = tmp_path / "timestamps.txt"
    raw.write_text("2011-09-26 13:02:25.964389445\n2011-09-26 13:02:26.068173838\n")
    t = C.read_timestamps(raw)
    assert t[1] - t[0] == pytest.approx(0.103784393, abs=1e-6)
    odo = tmp_path / "times.txt"
    odo.write_text("0.000000e+00\n1.036220e-01\n2.072990e-01\n")
    np.testing.assert_allclose(C.read_timestamps(odo), [0, 0.103622, 0.207299])
    bad = tmp_path / "bad.txt"
    bad.write_text("0.0\nnot a time\n")
    with pytest.raises(CalibrationError, match=r"bad.txt:2"):
        C.read_timestamps(bad)


def test_split_parsing_and_errors(tmp_path):
    lines, _ = parse_split_lines(["a/b 0000000069 l", "", "# comment", "a/b 12 r", "9 3"])
    assert [(s.folder, s.frame_index, s.side, s.line) for s in lines] == [
        ("a/b", 69, "l", 1), ("a/b", 12, "r", 4), ("9", 3, "l", 5)]
    p = tmp_path / "train_files.txt"
    p.write_text("a/b 1 l\na/b 2 l\na/b x l\n")
    with pytest.raises(SplitFileError, match=r"train_files.txt:3: .*'a/b x l'"):
        read_split_file(p)
    p.write_text("a/b 1 l\na/b 2 q\n")
    with pytest.raises(SplitFileError, match=r"train_files.txt:2: side 'q'"):
        read_split_file(p)
    p.write_text("a/b 1 l extra stuff\n")
    with pytest.raises(SplitFileError, match=r"train_files.txt:1: .*5 field"):
        read_split_file(p)
    p.write_text("a/b 1 l\na/b -1 l\na/b 3 l\n")
    good, errors = read_split_file(p, skip_bad=True)
    assert [s.frame_index for s in good] == [1, 3] and len(errors) == 1
    assert errors[0].line == 2


@pytest.fixture
def drive(tmp_path):
    root = str(tmp_path / "kitti")
    P2 = kf.write_raw_drive(root, n_frames=5, width=48, height=24)
    return root, P2


def _lines(*frames, side="l"):
    return [f"{kf.DRIVE} {f} {side}" for f in frames]


def test_raw_images_K_and_frame_order(drive):
    root, P2 = drive
    ds = KITTIRawDataset(root, split_lines=_lines(1, 3) + _lines(2, side="r"), height=12,
                         width=24, frame_ids=(0, -1, 1))
    assert ds.img_ext == ".png" and len(ds) == 3
    s = ds[0]
    for k, fid in enumerate((0, -1, 1)):
        native = kf.frame_image(1 + fid, 48, 24, cam=2)
        ref = resize_image(native, 24, 12).astype(np.float32) / 255
        np.testing.assert_array_equal(s.images[k], ref)
    np.testing.assert_array_equal(s.images_aug, s.images)        # not training
    K_ref = C.scale_intrinsics(P2[:, :3], (48, 24), (24, 12))
    np.testing.assert_allclose(s.K, K_ref, rtol=1e-6)
    right = ds[2]
    native = kf.frame_image(2, 48, 24, cam=3)
    np.testing.assert_array_equal(right.images[0], resize_image(native, 24, 12) / np.float32(255))
    assert right.name.endswith("2 r")
    nds = KITTIRawDataset(root, split_lines=_lines(1), height=12, width=24,
                          intrinsics="normalised")
    np.testing.assert_allclose(nds[0].K, C.normalised_intrinsics(24, 12), rtol=1e-6)
    assert [p.shape for p in s.pyramid] == [(6, 12, 3), (3, 6, 3), (1, 3, 3)]


def test_raw_jpg_autodetect(tmp_path):
    root = str(tmp_path)
    kf.write_raw_drive(root, n_frames=3, ext=".jpg")
    ds = KITTIRawDataset(root, split_lines=_lines(1), height=24, width=48)
    assert ds.img_ext == ".jpg"
    disk = cv2.cvtColor(cv2.imread(os.path.join(root, kf.DRIVE, "image_02", "data",
                                                "0000000001.jpg")), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(ds[0].images[0], disk / np.float32(255))


def test_raw_poses_speed_gps_timestamps(tmp_path):
    root = str(tmp_path)
    kf.write_raw_drive(root, n_frames=5, speed=12.0, dt=0.1, exact_axes=True)
    ds = KITTIRawDataset(root, split_lines=_lines(2), height=12, width=24, frame_ids=(0, -1, 1),
                         load_oxts=True, load_poses=True)
    s = ds[0]
    # driving straight forward 1.2 m per frame: target -> frame f translates by -1.2 f along z
    np.testing.assert_allclose(s.poses_gt[:, :3, :3], np.tile(np.eye(3), (3, 1, 1)), atol=1e-6)
    np.testing.assert_allclose(s.poses_gt[:, :3, 3], [[0, 0, 0], [0, 0, 1.2], [0, 0, -1.2]],
                               atol=1e-5)
    assert s.speed == pytest.approx(12.0)
    np.testing.assert_allclose(np.diff(s.timestamps[[1, 0, 2]]), [0.1, 0.1], atol=1e-6)
    # GPS: eastward, metric on the WGS84 ellipsoid (devkit's sphere differs by ~0.2 %)
    np.testing.assert_allclose(np.linalg.norm(s.gps[1:], axis=1), [1.2, 1.2], rtol=3e-3)
    assert s.gps[2, 0] > 0 > s.gps[1, 0] and np.abs(s.gps[:, 1:]).max() < 1e-3


def test_raw_poses_real_calibration_turning(tmp_path):
    """Real KITTI velo->cam rotation, turning left in place: a point straight ahead of the
    target camera appears to the right (x > 0) in the later frame, at the turned angle."""
    root = str(tmp_path)
    kf.write_raw_drive(root, n_frames=3, speed=0.0, exact_axes=False,
                       R_rect=kf.KITTI_R_RECT_00)
    for i, yaw in enumerate([0.0, 0.05, 0.10]):
        p = os.path.join(root, kf.DRIVE, "oxts", "data", f"{i:010d}.txt")
        with open(p, "w") as fh:
            fh.write(kf.oxts_line(49.0, 8.4, 110.0, 0.0, 0.0, yaw, 0.0) + "\n")
    ds = KITTIRawDataset(root, split_lines=_lines(1), height=12, width=24, load_poses=True)
    T = ds[0].poses_gt.astype(np.float64)
    for k, turn in ((1, -0.05), (2, 0.05)):
        angle = np.rad2deg(np.arccos((np.trace(T[k, :3, :3]) - 1) / 2))
        assert angle == pytest.approx(np.rad2deg(abs(turn)), abs=1e-3)
        X = T[k] @ np.array([0.0, 0.0, 20.0, 1.0])
        assert np.sign(X[0]) == np.sign(turn)
        assert np.arctan2(X[0], X[2]) == pytest.approx(turn, abs=2e-2)


def test_raw_depth_gt_nearest(tmp_path):
    root = str(tmp_path)
    kf.write_raw_drive(root, n_frames=3, depth=True)
    ds = KITTIRawDataset(root, split_lines=_lines(1), height=12, width=24, load_depth_gt=True)
    gt = cv2.imread(os.path.join(root, kf.DRIVE, "proj_depth", "groundtruth", "image_02",
                                 "0000000001.png"), cv2.IMREAD_UNCHANGED) / 256.0
    np.testing.assert_allclose(ds[0].depth_gt, gt[1::2, 1::2], rtol=1e-6)


def test_odometry_dataset(tmp_path):
    root = str(tmp_path)
    Ps = kf.write_odometry_sequence(root, seq=9, n_frames=5, step=0.8, dt=0.1)
    ds = KITTIOdometryDataset(root, split_lines=["9 2 l", "9 1 r"], height=8, width=20,
                              load_poses=True)
    s = ds[0]
    ref = resize_image(kf.frame_image(1, 40, 16, cam=2), 20, 8) / np.float32(255)
    np.testing.assert_array_equal(s.images[1], ref)             # frame -1 of target 2
    np.testing.assert_allclose(s.K, C.scale_intrinsics(Ps[2][:, :3], (40, 16), (20, 8)),
                               rtol=1e-6)
    np.testing.assert_allclose(s.poses_gt[:, :3, 3], [[0, 0, 0], [0, 0, 0.8], [0, 0, -0.8]],
                               atol=1e-6)
    assert s.speed == pytest.approx(8.0)
    np.testing.assert_allclose(s.timestamps, [0.2, 0.1, 0.3])
    np.testing.assert_allclose(ds[1].K, C.scale_intrinsics(Ps[3][:, :3], (40, 16), (20, 8)),
                               rtol=1e-6)
    with pytest.raises(SplitFileError, match="sequence number"):
        KITTIOdometryDataset(root, split_lines=["2011_09_26/x 1 l"], height=8, width=20)


# ----------------------------------------------------------------------------- bad input

def test_missing_frame_error_and_skip(drive, tmp_path):
    root, _ = drive
    split = tmp_path / "split.txt"
    split.write_text("\n".join(_lines(1, 0, 2, 4)) + "\n")     # 0 lacks -1, 4 lacks +1
    with pytest.raises(MissingFrameError, match=r"split.txt:2: frame -1 of .* 0 l.* index -1"):
        KITTIRawDataset(root, split_file=split, height=12, width=24)
    ds = KITTIRawDataset(root, split_file=split, height=12, width=24, skip_bad_samples=True)
    assert len(ds) == 2 and ds.num_bad_samples == 2
    assert "frame +1" in ds.bad_sample_report()
    assert "0000000005.png" in ds.bad_sample_report()


def test_malformed_split_line_error_and_skip(drive, tmp_path):
    root, _ = drive
    split = tmp_path / "split.txt"
    split.write_text(f"{kf.DRIVE} 1 l\n{kf.DRIVE} one l\n{kf.DRIVE} 2 l\n")
    with pytest.raises(SplitFileError, match=rf"split.txt:2: .*'{kf.DRIVE} one l'"):
        KITTIRawDataset(root, split_file=split, height=12, width=24)
    ds = KITTIRawDataset(root, split_file=split, height=12, width=24, skip_bad_samples=True)
    assert len(ds) == 2 and ds.num_bad_samples == 1


def test_calib_without_P_rect_02(tmp_path):
    root = str(tmp_path)
    kf.write_raw_drive(root, n_frames=3)
    path = os.path.join(root, kf.DATE, "calib_cam_to_cam.txt")
    kf.write_cam_to_cam(path, kf.small_P(48, 24), drop=("P_rect_02",))
    with pytest.raises(CalibrationError, match=r"calib_cam_to_cam.txt: missing key 'P_rect_02'"):
        KITTIRawDataset(root, split_lines=_lines(1), height=12, width=24)
    ds = KITTIRawDataset(root, split_lines=_lines(1), height=12, width=24,
                         skip_bad_samples=True, check_files=True)
    assert len(ds) == 0 and ds.num_bad_samples == 1


@pytest.mark.parametrize("ext,damage", [(".jpg", "truncate"), (".png", "truncate"),
                                        (".png", "garbage"), (".jpg", "empty")])
def test_unreadable_image_error_and_skip(tmp_path, ext, damage):
    root = str(tmp_path)
    kf.write_raw_drive(root, n_frames=5, ext=ext)
    bad = os.path.join(root, kf.DRIVE, "image_02", "data", f"{2:010d}{ext}")
    data = open(bad, "rb").read()
    with open(bad, "wb") as fh:
        fh.write({"truncate": data[:len(data) // 2], "garbage": b"not an image at all" * 9,
                  "empty": b""}[damage])
    lines = _lines(1, 3)            # both use frame 2 (as +1 and -1)
    ds = KITTIRawDataset(root, split_lines=lines + _lines(2), height=12, width=24,
                         frame_ids=(0, 1))
    with pytest.raises(ImageError, match=rf"0000000002\{ext}"):
        ds[0]
    # skipping: sample 0 (needs frame 2) is replaced by the next readable sample
    ds = KITTIRawDataset(root, split_lines=lines + _lines(2), height=12, width=24,
                         frame_ids=(0, 1), skip_bad_samples=True)
    s = ds.load(0)
    assert s.index == 1 and ds.num_bad_samples == 1
    ds.load(2)                      # target frame 2 itself is bad, wraps around to 0 -> 1
    assert ds.num_bad_samples == 2
    ds.load(0)                      # counted once per sample
    assert ds.num_bad_samples == 2


def test_all_bad_raises(tmp_path):
    root = str(tmp_path)
    kf.write_raw_drive(root, n_frames=3)
    open(os.path.join(root, kf.DRIVE, "image_02", "data", f"{1:010d}.png"), "wb").close()
    ds = KITTIRawDataset(root, split_lines=_lines(1), height=12, width=24,
                         skip_bad_samples=True)
    with pytest.raises(DataError, match="no readable sample"):
        ds[0]


def test_training_augmentation_deterministic(drive):
    root, _ = drive
    settings = AugmentSettings(zoom_prob=0.5)
    mk = lambda: KITTIRawDataset(root, split_lines=_lines(1, 2, 3), height=12, width=24,  # noqa
                                 is_train=True, augment=settings, seed=3)
    a, b = mk(), mk()
    for i in range(3):
        for e in range(2):
            sa, sb = a.load(i, e), b.load(i, e)
            np.testing.assert_array_equal(sa.images_aug, sb.images_aug)
            np.testing.assert_array_equal(sa.K, sb.K)
    diffs = [not np.array_equal(a.load(i, 0).images_aug, a.load(i, 1).images_aug)
             for i in range(3)]
    assert any(diffs)


def _plane_frame(i, K, width, height, z_plane, step):
    """Camera i (at z = step * i, looking +z) viewing a textured fronto-parallel plane."""
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    dist = z_plane - step * i
    X, Y = (u - K[0, 2]) / K[0, 0] * dist, (v - K[1, 2]) / K[1, 1] * dist
    chans = [0.5 + 0.25 * np.sin(2 * np.pi * X / 2.3 + ph) * np.cos(2 * np.pi * Y / 1.9)
             + 0.15 * np.sin(2 * np.pi * (X + 2 * Y) / 3.7 + 2 * ph) for ph in (0.0, 1.0, 2.0)]
    return np.clip(np.stack(chans, -1) * 255 + 0.5, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("aug", ["none", "flip", "zoom"])
def test_warp_with_gt_depth_and_oxts_pose(tmp_path, aug):
    """Images, K, oxts poses and the core warp agree: warping frame +1 into the target with
    the true plane depth and the oxts pose reproduces the target; a wrong depth does not.
    Also after a flip (flipped K, mirrored poses) and a zoom (K updated)."""
    geometry = pytest.importorskip("jaxdepth.geometry")
    W, H, z_plane, speed, dt = 64, 32, 9.0, 10.0, 0.1
    P2 = kf.small_P(W, H, f=40.0)
    K = P2[:, :3]
    root = str(tmp_path)
    kf.write_raw_drive(root, n_frames=4, width=W, height=H, speed=speed, dt=dt, P2=P2,
                       image_fn=lambda i, cam: _plane_frame(i, K, W, H, z_plane, speed * dt))
    settings = {"none": None,
                "flip": AugmentSettings(color_jitter=False, flip_prob=1.0),
                "zoom": AugmentSettings(color_jitter=False, flip=False, zoom_prob=1.0,
                                        zoom_range=(0.7, 0.8))}[aug]
    ds = KITTIRawDataset(root, split_lines=_lines(1), height=H, width=W, frame_ids=(0, 1),
                         load_poses=True, is_train=settings is not None, augment=settings)
    s = ds[0]
    assert s.flipped == (aug == "flip") and (s.zoom is not None) == (aug == "zoom")
    target_depth = z_plane - speed * dt * 1

    def error(depth):
        warped, valid = geometry.warp(s.images[None, 1], np.full((1, H, W, 1), depth,
                                                                  np.float32),
                                      s.K[None], s.poses_gt[None, 1])
        diff = np.abs(np.asarray(warped) - s.images[None, 0]).mean(-1, keepdims=True)
        valid = np.asarray(valid)
        assert valid.mean() > 0.5
        return float((diff * valid).sum() / valid.sum())

    good = error(target_depth)
    assert good < 0.01
    for wrong in (0.6 * target_depth, 1.6 * target_depth):
        assert error(wrong) > 5 * good
