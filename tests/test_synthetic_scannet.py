"""Synthetic indoor scenes in the ScanNet export layout, read back through the ScanNet
reader: the files follow SensReader's layout, the protocol finds sources for every target but
the first, the GT depth back-projected with the GT poses lies on the GT mesh, warping a
source with poses_gt reproduces the target, and fusing the GT depth rebuilds the mesh."""
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
import trimesh

from jaxdepth.data import scannet
from jaxdepth.data.synthetic import indoor as synthetic_scannet
from jaxdepth.recon import metrics, tsdf
from training_fixtures import REPO, subprocess_env

W, H, FRAMES = 96, 64, 41


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("indoor"))
    synthetic_scannet.write_indoor_dataset(root, num_scenes=2, frames_per_scene=FRAMES,
                                           width=W, height=H, seed=3, val_scenes=1,
                                           progress=False)
    return root


def load_scene_files(folder):
    """Independent reader: numpy / OpenCV straight from the files."""
    n = len(os.listdir(os.path.join(folder, "color")))
    poses = np.stack([np.loadtxt(os.path.join(folder, "pose", f"{i}.txt")) for i in range(n)])
    depth = np.stack([cv2.imread(os.path.join(folder, "depth", f"{i}.png"),
                                 cv2.IMREAD_UNCHANGED) for i in range(n)])
    K = np.loadtxt(os.path.join(folder, "intrinsic", "intrinsic_depth.txt"))[:3, :3]
    return poses, depth.astype(np.float64) / 1000.0, K


def backproject(depth, K, pose):
    ys, xs = np.mgrid[0:depth.shape[0], 0:depth.shape[1]]
    cam = np.stack([(xs - K[0, 2]) / K[0, 0] * depth, (ys - K[1, 2]) / K[1, 1] * depth,
                    depth], -1).reshape(-1, 3)
    cam = cam[cam[:, 2] > 0]
    return cam @ pose[:3, :3].T + pose[:3, 3]


def test_layout_and_scene_lists(root):
    train = scannet.read_scene_list(os.path.join(root, "splits", "scannetv2_train.txt"))
    val = scannet.read_scene_list(os.path.join(root, "splits", "scannetv2_val.txt"))
    assert [n for n, _ in train] == ["scene0000_00"] and [n for n, _ in val] == ["scene0001_00"]
    folder = os.path.join(root, "scene0000_00")
    for sub in ("color/0.jpg", "depth/40.png", "pose/40.txt", "intrinsic/intrinsic_color.txt",
                "intrinsic/extrinsic_depth.txt", "scene0000_00_vh_clean_2.ply"):
        assert os.path.isfile(os.path.join(folder, sub)), sub
    depth = cv2.imread(os.path.join(folder, "depth", "5.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == (H, W) and depth.min() > 300
    assert cv2.imread(os.path.join(folder, "color", "5.jpg")).shape == (H, W, 3)


def test_protocol_sources_follow_the_rule(root):
    ds = scannet.ScanNetDataset(root, scenes=["scene0000_00", "scene0001_00"], height=H,
                                width=W)
    # Targets 0, 10, 20, 30, 40 per scene: only frame 0 (nothing before it) and 40 (nothing
    # 5 cm after it) may lack a source.
    assert ds.stats["targets"] == 10 and ds.stats["skipped_no_source"] <= 4 and len(ds) >= 6
    for i in range(len(ds)):
        name, (t, back, fwd) = ds.sample_frames(i)
        poses, _, _ = load_scene_files(os.path.join(root, name))
        assert back < t < fwd
        for s in (back, fwd):
            rel = np.linalg.inv(poses[s]) @ poses[t]
            angle = np.degrees(np.arccos(np.clip((np.trace(rel[:3, :3]) - 1) / 2, -1, 1)))
            assert 0.05 <= np.linalg.norm(rel[:3, 3]) <= 0.10 and angle <= 5.0
        sample = ds[i]
        np.testing.assert_allclose(sample["poses_gt"][1], np.linalg.inv(poses[back]) @ poses[t],
                                   atol=1e-5)


def test_gt_depth_lands_on_the_gt_mesh(root):
    folder = os.path.join(root, "scene0001_00")
    poses, depth, K = load_scene_files(folder)
    mesh = trimesh.load(os.path.join(folder, "scene0001_00_vh_clean_2.ply"), process=False)
    pts = np.concatenate([backproject(depth[i], K, poses[i]) for i in (0, 13, 27, 40)])
    dist = metrics.point_to_mesh_distance(pts, mesh, max_distance=0.5)
    print(f"GT depth to GT mesh: median {1000 * np.median(dist):.2f} mm, 99th percentile "
          f"{1000 * np.percentile(dist, 99):.2f} mm")
    assert np.median(dist) < 0.01 and np.percentile(dist, 99) < 0.02


def test_warping_a_source_with_poses_gt_reproduces_the_target(root):
    ds = scannet.ScanNetDataset(root, scenes=["scene0000_00"], height=H, width=W)
    sample = ds[0]
    img, K, T, depth = sample["images"], sample["K"], sample["poses_gt"], sample["depth_gt"]
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    cam = np.stack([(xs - K[0, 2]) / K[0, 0] * depth, (ys - K[1, 2]) / K[1, 1] * depth, depth],
                   -1)
    for j in (1, 2):
        src = cam @ T[j, :3, :3].T + T[j, :3, 3]
        u = (K[0, 0] * src[..., 0] / src[..., 2] + K[0, 2]).astype(np.float32)
        v = (K[1, 1] * src[..., 1] / src[..., 2] + K[1, 2]).astype(np.float32)
        warped = cv2.remap(img[j], u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        inside = (u > 1) & (u < W - 2) & (v > 1) & (v < H - 2)
        err = np.abs(warped - img[0]).mean(-1)[inside].mean()
        ident = np.abs(img[j] - img[0]).mean(-1)[inside].mean()
        print(f"source {j}: warped error {err:.4f}, identity error {ident:.4f}")
        assert err < 0.5 * ident and err < 0.03


def test_fusing_gt_depth_rebuilds_the_gt_mesh(root):
    folder = os.path.join(root, "scene0000_00")
    poses, depth, K = load_scene_files(folder)
    mesh = tsdf.fuse(depth[::10], poses[::10], K)
    gt = trimesh.load(os.path.join(folder, "scene0000_00_vh_clean_2.ply"), process=False)
    p, r, f = metrics.mesh_prf(mesh, gt, eps=0.05)
    print(f"GT-depth fusion of every 10th frame: precision {p:.4f} recall {r:.4f} F {f:.4f}")
    assert f > 0.9


def test_make_synthetic_indoor_cli_is_deterministic(root, tmp_path):
    out = tmp_path / "cli"
    res = subprocess.run([sys.executable, "bin/make_synthetic.py", f"--out={out}",
                          "--kind=indoor", "--num_sequences=2", "--frames=41", f"--width={W}",
                          f"--height={H}", "--val_sequences=1", "--seed=3", "--progress=false"],
                         cwd=REPO, env=subprocess_env(), capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    for rel in ("scene0001_00/pose/17.txt", "scene0001_00/depth/17.png",
                "splits/scannetv2_val.txt"):
        assert (out / rel).read_bytes() == open(os.path.join(root, rel), "rb").read(), rel
