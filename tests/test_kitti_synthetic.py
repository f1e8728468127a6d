"""Round trip: the synthetic driving generator's KITTI raw output read back by the loaders.

The generator knows the truth (K, camera poses, dense depth); the loaders only see files.
"""
import os

import cv2
import numpy as np
import pytest

from jaxdepth.data import gt_export, io
from jaxdepth.data.kitti import KITTIRawDataset
from jaxdepth.data.splits import read_split_file

synthetic = pytest.importorskip("jaxdepth.data.synthetic.driving")

W, H = 128, 64


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("synthetic_kitti"))
    info = synthetic.write_driving_dataset(root, num_sequences=1, frames_per_sequence=4,
                                           width=W, height=H, seed=0, jpg=False,
                                           val_sequences=0, test_sequences=0, progress=False)
    ds = KITTIRawDataset(root, split_file=info["splits"]["train"], height=H, width=W,
                         frame_ids=(0, -1, 1), load_poses=True, load_oxts=True,
                         load_depth_gt=True, load_material=True)
    return root, info, ds


def test_images_K_and_frame_order(generated):
    root, info, ds = generated
    assert len(ds) == 2 and ds.img_ext == ".png"
    for i in range(len(ds)):
        s, line = ds[i], ds.lines[i]
        for k, fid in enumerate(ds.frame_ids):
            path = os.path.join(root, line.folder, "image_02", "data",
                                f"{line.frame_index + fid:010d}.png")
            disk = cv2.cvtColor(cv2.imread(path), cv2.COLOR_BGR2RGB)
            np.testing.assert_array_equal(s.images[k], disk / np.float32(255))
        np.testing.assert_allclose(s.K, info["K"], rtol=1e-6)
        assert s.material.shape == (H, W) and s.material.max() > 0


def test_poses_speed_gps_match_generator(generated):
    _, info, ds = generated
    cam_to_world = info["sequences"][0]["cam_to_world"]
    for i in range(len(ds)):
        s = ds[i]
        t = ds.lines[i].frame_index
        ref = np.stack([np.linalg.inv(cam_to_world[t + f]) @ cam_to_world[t]
                        for f in ds.frame_ids])
        np.testing.assert_allclose(s.poses_gt, ref, atol=1e-5)
        # forward speed over one 0.1 s frame interval vs the pose's translation
        step = np.linalg.norm(ref[2, :3, 3]) / np.diff(s.timestamps[[0, 2]])[0]
        assert s.speed == pytest.approx(step, rel=0.02)
        np.testing.assert_allclose(np.linalg.norm(s.gps, axis=1),
                                   np.linalg.norm(ref[:, :3, 3], axis=1), rtol=3e-3, atol=1e-6)


def test_velodyne_gt_agrees_with_dense_depth(generated):
    """Exported scan depth vs the rendered depth map at the same pixel (undoing the MATLAB -1),
    where the dense map is locally smooth (the pixel rounding of the protocol aside)."""
    root, _, _ = generated
    lines, _ = read_split_file(os.path.join(root, "splits", "train_files.txt"))
    for line in lines:
        dense = io.read_depth_png(os.path.join(root, line.folder, "proj_depth", "groundtruth",
                                               "image_02", f"{line.frame_index:010d}.png"))
        lo = cv2.erode(dense, np.ones((3, 3), np.uint8))
        hi = cv2.dilate(dense, np.ones((3, 3), np.uint8))
        smooth = (lo > 0) & (hi - lo < 0.02 * dense)
        for vel_depth in (False, True):
            sparse = gt_export.export_gt_depths(root, [line])[0] if vel_depth else \
                gt_export.velodyne_depth(root, line, vel_depth=False)
            assert sparse.shape == dense.shape
            ys, xs = np.nonzero(sparse[:-1, :-1])
            keep = smooth[ys + 1, xs + 1]
            diff = sparse[ys, xs][keep] - dense[ys + 1, xs + 1][keep]
            assert keep.sum() > 100
            if vel_depth:     # velodyne forward distance: the rig's ~0.27 m lever arm
                assert 0.15 < np.median(diff) < 0.40
            else:             # camera z: the same surface to a few centimetres
                assert np.median(np.abs(diff)) < 0.02
                assert np.percentile(np.abs(diff), 90) < 0.06


def test_warp_with_ground_truth(generated):
    """Frame +1 warped into the target with the rendered depth and the oxts pose matches the
    target far better than with a wrong depth scale (moving cars and sky excluded)."""
    geometry = pytest.importorskip("jaxdepth.geometry")
    _, _, ds = generated
    for i in range(len(ds)):
        s = ds[i]
        static = (s.depth_gt > 0) & (s.material != synthetic.MATERIAL_IDS["car_moving"])

        def error(scale):
            warped, valid = geometry.warp(s.images[None, 2], scale * s.depth_gt[None, ..., None],
                                          s.K[None], s.poses_gt[None, 2])
            m = np.asarray(valid)[0, ..., 0] * static
            e = np.abs(np.asarray(warped)[0] - s.images[0]).mean(-1)
            return float((e * m).sum() / m.sum())

        good = error(1.0)
        identity = float((np.abs(s.images[2] - s.images[0]).mean(-1) * static).sum()
                         / static.sum())
        assert good < 0.5 * identity
        assert good < 0.6 * min(error(0.5), error(2.0))
        assert good < 0.8 * min(error(0.7), error(1.4))
