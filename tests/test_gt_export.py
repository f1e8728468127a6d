"""Ground-truth export against a brute-force per-point loop, the npz format, the CLI, and the
split files shipped in splits/."""
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

import kitti_fixtures as kf
from jaxdepth.data import gt_export
from jaxdepth.data.kitti import KITTIRawDataset
from jaxdepth.data.splits import parse_split_lines, read_split_file, shipped_split_file

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _brute_force(points, P_rect, R_rect, velo_to_cam, shape, vel_depth=True):
    """Per-point loop written from Monodepth2's export_gt_depth.py / kitti_utils.py."""
    H, W = shape
    out = np.zeros((H, W))
    R4 = np.eye(4)
    R4[:3, :3] = R_rect
    M = P_rect @ R4 @ velo_to_cam
    for x, y, z, _ in points.astype(np.float64):
        if x < 0:
            continue
        p = M @ np.array([x, y, z, 1.0])
        if p[2] <= 0:
            continue
        u, v = int(np.round(p[0] / p[2]) - 1), int(np.round(p[1] / p[2]) - 1)
        d = x if vel_depth else p[2]
        if 0 <= u < W and 0 <= v < H and (out[v, u] == 0 or d < out[v, u]):
            out[v, u] = d
    return out


def _scan(seed, n=3000):
    rng = np.random.default_rng(seed)
    pts = np.concatenate([rng.uniform([-10, -15, -3], [60, 15, 3], (n, 3)),
                          rng.random((n, 1))], 1)
    # many points on one ray: same pixel, different depth -> the nearest must win
    ray = np.array([20.0, 1.0, -0.5])
    pts[:50, :3] = ray * rng.uniform(0.3, 2.0, (50, 1))
    return pts.astype(np.float32)


@pytest.mark.parametrize("vel_depth", [True, False])
def test_projection_matches_brute_force(vel_depth):
    P = kf.KITTI_P_RECT_02
    R = kf.KITTI_R_RECT_00
    V = np.eye(4)
    V[:3, :3], V[:3, 3] = kf.KITTI_VELO_R, kf.KITTI_VELO_T
    shape = (375, 1242)
    for seed in range(3):
        pts = _scan(seed)
        fast = gt_export.project_velodyne(pts, gt_export.velo_to_image_matrix(P, R, V), shape,
                                          vel_depth=vel_depth)
        ref = _brute_force(pts, P, R, V, shape, vel_depth)
        np.testing.assert_allclose(fast, ref, rtol=1e-6)
        assert (fast > 0).sum() > 500
    if vel_depth:   # duplicates: the ray's pixel holds its nearest point
        d = pts[:50, 0]
        assert np.isclose(fast, d.min()).sum() >= 1 and not np.isclose(fast, d.max()).any()


def _drive_with_scans(tmp_path):
    root = str(tmp_path / "kitti")
    kf.write_raw_drive(root, n_frames=4, width=96, height=40, velodyne=True, depth=True,
                       exact_axes=False, R_rect=kf.KITTI_R_RECT_00)
    split = tmp_path / "test_files.txt"
    split.write_text(f"{kf.DRIVE} 0000000002 l\n{kf.DRIVE} 0000000000 r\n")
    return root, split


def test_export_split_and_format(tmp_path):
    root, split = _drive_with_scans(tmp_path)
    out = tmp_path / "gt_depths.npz"
    n = gt_export.export_split(root, out, split_file=str(split), gt="velodyne")
    assert n == 2
    raw = np.load(out, allow_pickle=True)["data"]
    assert raw.dtype == object and raw.shape == (2,)
    depths = gt_export.load_gt_depths(out)
    P2 = kf.small_P(96, 40)
    V = np.eye(4)
    V[:3, :3], V[:3, 3] = kf.KITTI_VELO_R, kf.KITTI_VELO_T
    for depth, frame in zip(depths, (2, 0)):          # camera 2 even for the 'r' line
        pts = np.fromfile(os.path.join(root, kf.DRIVE, "velodyne_points", "data",
                                       f"{frame:010d}.bin"), np.float32).reshape(-1, 4)
        ref = _brute_force(pts, P2, kf.KITTI_R_RECT_00, V, (40, 96))
        assert depth.shape == (40, 96) and depth.dtype == np.float32
        assert (depth > 0).sum() > 20
        np.testing.assert_allclose(depth, ref, rtol=1e-6)


def test_export_improved(tmp_path):
    root, split = _drive_with_scans(tmp_path)
    out = tmp_path / "gt.npz"
    gt_export.export_split(root, out, split_file=str(split), gt="improved")
    d = gt_export.load_gt_depths(out)
    png = cv2.imread(os.path.join(root, kf.DRIVE, "proj_depth", "groundtruth", "image_02",
                                  "0000000002.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(d[0], png.astype(np.float32) / 256)


def test_export_missing_scan_names_line(tmp_path):
    root, split = _drive_with_scans(tmp_path)
    split.write_text(f"{kf.DRIVE} 2 l\n{kf.DRIVE} 9 l\n")
    with pytest.raises(Exception, match=r"test_files.txt:2: .*0000000009\.bin"):
        gt_export.export_split(root, tmp_path / "x.npz", split_file=str(split))


def test_dataset_velodyne_depth_option(tmp_path):
    root, _ = _drive_with_scans(tmp_path)
    ds = KITTIRawDataset(root, split_lines=[f"{kf.DRIVE} 2 l"], height=40, width=96,
                         frame_ids=(0,), load_depth_gt="velodyne")
    ref = gt_export.export_gt_depths(root, parse_split_lines([f"{kf.DRIVE} 2 l"])[0])[0]
    np.testing.assert_array_equal(ds[0].depth_gt, ref)


def test_cli(tmp_path):
    root, split = _drive_with_scans(tmp_path)
    out = tmp_path / "cli.npz"
    res = subprocess.run([sys.executable, os.path.join(REPO, "bin", "export_gt_depth.py"),
                          f"--data_path={root}", f"--split_file={split}", f"--output={out}"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "wrote 2" in res.stdout
    assert len(gt_export.load_gt_depths(out)) == 2
    res = subprocess.run([sys.executable, os.path.join(REPO, "bin", "export_gt_depth.py"),
                          f"--data_path={root}", f"--output={out}"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode != 0 and "exactly one of --split or --split_file" in res.stderr


def test_shipped_splits():
    eigen, _ = read_split_file(shipped_split_file("eigen"))
    bench, _ = read_split_file(shipped_split_file("eigen_benchmark"))
    assert len(eigen) == 697 and len(bench) == 652
    assert len({(s.folder, s.frame_index) for s in eigen}) == 697
    assert all(s.side == "l" for s in eigen)
    assert len({s.folder for s in eigen}) == 28
    # eigen_benchmark is the eigen test set minus frames without improved GT, same order
    pos = {(s.folder, s.frame_index): i for i, s in enumerate(eigen)}
    idx = [pos[(s.folder, s.frame_index)] for s in bench]
    assert idx == sorted(idx)
    assert (eigen[0].folder, eigen[0].frame_index) == ("2011_09_26/2011_09_26_drive_0002_sync", 69)
    assert (eigen[-1].folder, eigen[-1].frame_index) == (
        "2011_10_03/2011_10_03_drive_0047_sync", 768)
    o9, _ = read_split_file(shipped_split_file("odom_09"))
    o10, _ = read_split_file(shipped_split_file("odom_10"))
    assert len(o9) == 1590 and len(o10) == 1200 and o10[-1].frame_index == 1199
    with pytest.raises(ValueError, match="unknown split"):
        shipped_split_file("nope")


def test_load_monodepth2_dense_npz(tmp_path):
    p = tmp_path / "dense.npz"
    np.savez_compressed(p, data=np.ones((3, 4, 5), np.float32))
    d = gt_export.load_gt_depths(p)
    assert len(d) == 3 and d[0].shape == (4, 5)
