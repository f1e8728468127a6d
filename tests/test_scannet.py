"""ScanNet reader on a hand-written SensReader-style scene: source selection by the VDN rule
(5-10 cm, <= 5 degrees, outward search), invalid poses skipped and counted, K scaled to
384 x 256, depth moved onto the colour grid, scene-list errors naming file:line."""
import os

import cv2
import numpy as np
import pytest

from jaxdepth.data import scannet
from jaxdepth.data.errors import CalibrationError, DataError, SplitFileError
from jaxdepth.data.sample import collate

N_FRAMES = 31
STEP = 0.02                       # metres of x translation per frame
COLOR_HW, DEPTH_HW = (72, 96), (30, 40)
K_COLOR = np.array([[80.0, 0, 47.5], [0, 80.0, 35.5], [0, 0, 1]])
K_DEPTH = np.array([[36.0, 0, 19.5], [0, 36.0, 14.5], [0, 0, 1]])   # narrower field of view
PLANE = np.array([0.1, 0.05, 0.5])                                   # n . X = 1, camera frame


def rot(axis, degrees):
    axis = np.asarray(axis, float)
    return cv2.Rodrigues(np.radians(degrees) * axis / np.linalg.norm(axis))[0]


def fixture_poses():
    poses = np.repeat(np.eye(4)[None], N_FRAMES, 0)
    poses[:, 0, 3] = STEP * np.arange(N_FRAMES)
    poses[13, :3, :3] = rot([0, 1, 0], 10.0)      # 6 cm from target 10 but rotated 10 deg
    poses[17, :3, :3] = rot([0, 0, 1], 4.0)       # 6 cm from target 20, rotated 4 deg: allowed
    poses[7] = -np.inf                            # lost tracking
    poses[30] = -np.inf                           # a target with an invalid pose
    return poses


def plane_depth(K, hw):
    ys, xs = np.mgrid[0:hw[0], 0:hw[1]]
    rays = np.stack([xs, ys, np.ones_like(xs)], -1) @ np.linalg.inv(K).T
    return 1.0 / (rays @ PLANE)


def write_matrix(path, M):
    with open(path, "w") as fh:
        fh.write("\n".join(" ".join(f"{v:.9g}" for v in row) for row in M) + "\n")


def write_scene(root, name="scene0000_00"):
    scene = os.path.join(root, name)
    for sub in ("color", "depth", "pose", "intrinsic"):
        os.makedirs(os.path.join(scene, sub))
    for which, K in (("color", K_COLOR), ("depth", K_DEPTH)):
        M = np.eye(4)
        M[:3, :3] = K
        write_matrix(os.path.join(scene, "intrinsic", f"intrinsic_{which}.txt"), M)
    depth_mm = np.round(plane_depth(K_DEPTH, DEPTH_HW) * 1000).astype(np.uint16)
    for i, pose in enumerate(fixture_poses()):
        img = np.full(COLOR_HW + (3,), 5 * i, np.uint8)      # frame number in the colour
        cv2.imwrite(os.path.join(scene, "color", f"{i}.jpg"), img)
        cv2.imwrite(os.path.join(scene, "depth", f"{i}.png"), depth_mm)
        write_matrix(os.path.join(scene, "pose", f"{i}.txt"), pose)
    open(os.path.join(scene, f"{name}_vh_clean_2.ply"), "w").close()
    return scene


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("scannet"))
    write_scene(root)
    return root


def test_source_selection_follows_the_translation_rotation_rule(root):
    ds = scannet.ScanNetDataset(root, scenes=["scene0000_00"])
    # Target 0 has no backward frame; 10: 9, 8 too close, 7 invalid -> 6; 11, 12 too close,
    # 13 rotated 10 deg -> 14; 20: 19, 18 too close -> 17 (4 deg), 21, 22 -> 23; 30 invalid.
    assert [ds.sample_frames(i) for i in range(len(ds))] == [
        ("scene0000_00", (10, 6, 14)), ("scene0000_00", (20, 17, 23))]
    assert ds.stats == {"scenes": 1, "frames": N_FRAMES, "invalid_poses": 2, "targets": 4,
                        "skipped_invalid_pose": 1, "skipped_no_source": 1}
    assert ds.scenes[0].num_invalid_poses == 2
    tight = scannet.ScanNetDataset(root, scenes=["scene0000_00"],
                                   protocol=scannet.ScanNetProtocol(max_rotation_deg=3.0))
    assert [tight.sample_frames(i)[1] for i in range(len(tight))] == [(10, 6, 14), (20, 16, 23)]


def test_sample_fields(root):
    ds = scannet.ScanNetDataset(root, scenes=["scene0000_00"], frame_ids=(0, -1, 1))
    s = ds[0]
    assert set(s) == {"images", "K", "poses_gt", "depth_gt"}
    assert s["images"].shape == (3, 256, 384, 3) and s["images"].dtype == np.float32
    np.testing.assert_allclose(s["images"].mean(axis=(1, 2, 3)) * 255, [50, 30, 70], atol=2)
    # Pure x translations: a target point X sits at X + (x_t - x_s) in the source camera.
    np.testing.assert_array_equal(s["poses_gt"][0], np.eye(4))
    for f, src in ((1, 6), (2, 14)):
        np.testing.assert_allclose(s["poses_gt"][f][:3, :3], np.eye(3), atol=1e-7)
        np.testing.assert_allclose(s["poses_gt"][f][:3, 3], [STEP * (10 - src), 0, 0],
                                   atol=1e-7)
    # Resize 96 x 72 -> 384 x 256 with pixel centres at integers: x' = (x + 0.5) s - 0.5.
    sx, sy = 384 / 96, 256 / 72
    want = np.array([[80 * sx, 0, 48 * sx - 0.5], [0, 80 * sy, 36 * sy - 0.5], [0, 0, 1]])
    np.testing.assert_allclose(s["K"], want, rtol=1e-6)


def test_depth_is_resampled_onto_the_colour_grid(root):
    s = scannet.ScanNetDataset(root, scenes=["scene0000_00"])[0]
    depth = s["depth_gt"]
    assert depth.shape == (256, 384)
    want = plane_depth(s["K"].astype(np.float64), (256, 384))
    seen = depth > 0
    # The depth camera's narrower view leaves a border of the colour image unknown.
    assert 0.5 < seen.mean() < 0.95 and not seen[0].any() and seen[128, 192]
    # Nearest-neighbour sampling of a 40 x 30 map: within half a depth pixel of the plane.
    np.testing.assert_allclose(depth[seen], want[seen], atol=0.02)


def test_transform_hook_and_collation(root):
    calls = []

    def transform(sample):
        calls.append(sample["images"].shape)
        return dict(sample, images=1.0 - sample["images"])

    ds = scannet.ScanNetDataset(root, scenes=["scene0000_00"], frame_ids=(0, 1),
                                transform=transform)
    s = ds[1]
    assert calls == [(2, 256, 384, 3)]
    np.testing.assert_allclose(s["images"].mean(axis=(1, 2, 3)) * 255, [155, 140], atol=2)
    batch = collate([ds.load(0), ds.load(1)])
    assert batch.images.shape == (2, 2, 256, 384, 3) and batch.poses_gt.shape == (2, 2, 4, 4)
    assert batch.depth_gt.shape == (2, 256, 384) and batch.K.shape == (2, 3, 3)


def test_scene_list_file(root, tmp_path):
    good = tmp_path / "val.txt"
    good.write_text("# val split\n\nscene0000_00   # the only scene\n")
    ds = scannet.ScanNetDataset(root, scene_list=good)
    assert len(ds) == 2
    bad = tmp_path / "bad.txt"
    bad.write_text("# header\nscene0000_00\nscene0001_00 scene0002_00\n")
    with pytest.raises(SplitFileError, match=r"bad\.txt:3"):
        scannet.read_scene_list(bad)
    dup = tmp_path / "dup.txt"
    dup.write_text("scene0000_00\nscene0000_00\n")
    with pytest.raises(SplitFileError, match=r"dup\.txt:2: .*line 1"):
        scannet.read_scene_list(dup)
    missing = tmp_path / "missing.txt"
    missing.write_text("scene0000_00\n\nscene0404_00\n")
    with pytest.raises(DataError, match=r"missing\.txt:3: scene 'scene0404_00' not found"):
        scannet.ScanNetDataset(root, scene_list=missing)


def test_malformed_files_are_named(tmp_path):
    scene = write_scene(str(tmp_path), "scene0001_00")
    pose = os.path.join(scene, "pose", "4.txt")
    with open(pose, "w") as fh:
        fh.write("1 0 0\n")
    with pytest.raises(CalibrationError, match=r"4\.txt: pose must have 16 numbers"):
        scannet.ScanNetScene(scene)
    with open(pose, "w") as fh:
        fh.write("1 0 0 x\n" * 4)
    with pytest.raises(CalibrationError, match=r"4\.txt: pose has a non-numeric"):
        scannet.ScanNetScene(scene)


def test_relative_motion_angle_and_distance():
    A = np.eye(4)
    B = np.eye(4)
    B[:3, :3] = rot([1, 1, 0], 3.0)
    B[:3, 3] = [0.03, 0.04, 0.0]
    T, dist, angle = scannet.relative_motion(A, B)
    assert dist == pytest.approx(0.05) and angle == pytest.approx(3.0)
    np.testing.assert_allclose(B @ T, A, atol=1e-12)  # T maps target camera into source
    _, _, zero = scannet.relative_motion(A, A)
    assert zero == 0.0


def test_reader_does_not_import_jax():
    import subprocess
    import sys
    code = ("import sys, jaxdepth.data.scannet, jaxdepth.recon.metrics; "
            "assert 'jax' not in sys.modules, 'jax imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
