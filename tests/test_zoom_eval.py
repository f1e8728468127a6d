"""bin/evaluate.py --test_zoom: the zoomed test image and the ground-truth window it is
scored on see the same scene points (checked on a linear depth field, where every resize
involved is exact away from the borders), the protocol's crop stays on the pixels it covers,
and the requests it cannot serve stop with one message."""
import cv2
import numpy as np
import pytest

from jaxdepth import metrics
from jaxdepth.data.batch import Batch
from jaxdepth.evaluation.depth import DepthEvaluation, evaluate_checkpoint
from jaxdepth.evaluation.predict import zoomed_batch
from jaxdepth.evaluation.protocol import resize_disparity_to_depth, zoomed_ground_truth

H, W = 32, 96          # network input
GH, GW = 64, 192       # ground truth, twice the input (as KITTI's GT is larger than the input)


def _ramp():
    yy, xx = np.mgrid[0:GH, 0:GW].astype(np.float64)
    return (5.0 + 0.05 * xx + 0.1 * yy).astype(np.float32)


def _batch_reading(depth):
    """A batch whose image is the depth itself (a 'model' that reads depth off its pixel)."""
    img = cv2.resize(depth, (W, H), interpolation=cv2.INTER_AREA)   # 2x2 means: exact
    images = np.repeat(img[None, None, :, :, None], 3, axis=-1)
    K = np.array([[[50.0, 0, 47.5], [0, 50.0, 15.5], [0, 0, 1]]], np.float32)
    return Batch(images=images, images_aug=images.copy(), K=K,
                 depth_gt=cv2.resize(depth, (W, H), interpolation=cv2.INTER_NEAREST)[None])


@pytest.mark.parametrize("frac", [0.5, 0.75, 0.6])
def test_zoomed_image_lines_up_with_its_ground_truth_window(frac):
    depth = _ramp()
    zb = zoomed_batch(_batch_reading(depth), frac)
    assert zb.images.shape == (1, 1, H, W, 3) and zb.images.dtype == np.float32
    gt = zoomed_ground_truth(depth, frac, (H, W), crop=None)
    pred = resize_disparity_to_depth(1.0 / zb.images[0, 0, :, :, 0], gt.shape)
    inner = (slice(3, -3), slice(3, -3))   # the resizes clamp at the borders
    rel = np.abs(pred[inner] - gt[inner]) / gt[inner]
    # One training pixel of misalignment moves the ramp by 0.1-0.2 m of 5-20 m (> 0.5 %).
    assert rel.max() < 2e-3, rel.max()
    # A window with even margins is the centre: its mean depth is the map's centre depth
    # (0.6 of 32 rows leaves 13, split 6 / 7: that window sits half a pixel off-centre).
    if (H - round(frac * H)) % 2 == 0 and (W - round(frac * W)) % 2 == 0:
        assert gt.mean() == pytest.approx(
            depth[GH // 2 - 1:GH // 2 + 1, GW // 2 - 1:GW // 2 + 1].mean(), rel=1e-3)
    # K describes the magnified image: focal lengths scaled by the realised zoom.
    cw = round(frac * W)
    assert zb.K[0, 0, 0] == pytest.approx(50.0 * W / cw, rel=1e-6)
    # The label maps come along (nearest neighbour): the GT depth at training size.
    assert zb.depth_gt.shape == (1, H, W)


def test_zoom_one_is_the_identity_window():
    depth = _ramp()
    np.testing.assert_array_equal(zoomed_ground_truth(depth, 1.0, (H, W), None), depth)


def test_garg_crop_applies_before_the_window():
    depth = _ramp()
    frac = 0.5
    gt = zoomed_ground_truth(depth, frac, (H, W), crop="garg")
    # The centre half spans GT rows 16..48 and columns 48..144; Garg's crop starts at row
    # int(0.40810811 * 64) = 26, so the window's first 10 rows are unknown (0) and the rest
    # keep their depth (the crop's columns 6..185 cover the window's).
    assert gt.shape == (32, 96)
    assert np.all(gt[:10] == 0)
    np.testing.assert_array_equal(gt[10:], depth[26:48, 48:144])
    # The same pixels as the full-image protocol would use, where the window covers them.
    full = metrics.valid_depth_mask(depth, crop="garg")[16:48, 48:144]
    np.testing.assert_array_equal(gt > 0, full)


@pytest.mark.parametrize("kwargs,needle", [
    (dict(zoom=1.5, checkpoint="x"), "--test_zoom=1.5"),
    (dict(zoom=0.0, checkpoint="x"), "--test_zoom=0"),
    (dict(zoom=0.7, ext_disp="d.npy"), "--test_zoom"),
    (dict(zoom=0.7, checkpoint="x", baselines=True), "--baselines"),
    (dict(zoom=0.7, checkpoint="x", multiframe=True), "--multiframe"),
])
def test_unservable_zoom_requests_stop_before_any_work(kwargs, needle):
    with pytest.raises(ValueError, match=needle.replace("-", r"\-")):
        evaluate_checkpoint(DepthEvaluation(**kwargs))
