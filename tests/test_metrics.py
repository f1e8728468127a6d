"""jaxdepth.metrics against per-element loops, analytic cases and hand-computed crop bounds."""
import math

import numpy as np
import pytest

from jaxdepth import metrics


def errors_loop(gt, pred):
    n = len(gt)
    abs_rel = sq_rel = se = sle = 0.0
    a = [0, 0, 0]
    for g, p in zip(gt, pred):
        abs_rel += abs(g - p) / g
        sq_rel += (g - p) ** 2 / g
        se += (g - p) ** 2
        sle += (math.log(g) - math.log(p)) ** 2
        r = max(g / p, p / g)
        for k in range(3):
            a[k] += r < 1.25 ** (k + 1)
    return {"abs_rel": abs_rel / n, "sq_rel": sq_rel / n, "rmse": math.sqrt(se / n),
            "rmse_log": math.sqrt(sle / n), "a1": a[0] / n, "a2": a[1] / n, "a3": a[2] / n}


def test_depth_errors_match_loop_on_random_data():
    rng = np.random.default_rng(0)
    gt = rng.uniform(1.0, 80.0, 500)
    pred = gt * np.exp(rng.normal(scale=0.3, size=500))
    out = metrics.depth_errors(gt, pred)
    ref = errors_loop(gt.tolist(), pred.tolist())
    assert set(out) == set(metrics.METRIC_NAMES)
    for k in ref:
        assert out[k] == pytest.approx(ref[k], rel=1e-10), k
    assert 0.0 < out["a1"] < out["a2"] < out["a3"] < 1.0


def test_depth_errors_analytic_cases():
    gt = np.array([1.0, 2.0, 4.0, 8.0])
    out = metrics.depth_errors(gt, 2.0 * gt)  # ratio 2 > 1.25^3 = 1.953
    assert out["abs_rel"] == pytest.approx(1.0)
    assert out["sq_rel"] == pytest.approx(gt.mean())
    assert out["rmse"] == pytest.approx(math.sqrt(np.mean(gt**2)))
    assert out["rmse_log"] == pytest.approx(math.log(2.0))
    assert (out["a1"], out["a2"], out["a3"]) == (0.0, 0.0, 0.0)
    out = metrics.depth_errors(gt, gt / 1.5)  # ratio 1.5: only a2, a3
    assert out["abs_rel"] == pytest.approx(1.0 / 3.0)
    assert (out["a1"], out["a2"], out["a3"]) == (0.0, 1.0, 1.0)
    out = metrics.depth_errors(list(gt), list(gt))  # lists are accepted
    assert out["abs_rel"] == 0.0 and out["rmse_log"] == 0.0 and out["a1"] == 1.0


def test_depth_errors_rejects_bad_input():
    with pytest.raises(ValueError, match="gt has 2 values, pred has 3"):
        metrics.depth_errors([1.0, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="empty"):
        metrics.depth_errors([], [])
    with pytest.raises(ValueError, match="pred must be"):
        metrics.depth_errors([1.0, 2.0], [1.0, 0.0])


def test_crop_masks_for_kitti_size():
    # Hand-computed: 0.40810811 * 375 = 153.04, 0.99189189 * 375 = 371.96,
    # 0.03594771 * 1242 = 44.65, 0.96405229 * 1242 = 1197.35; Eigen rows
    # 0.3324324 * 375 = 124.66, 0.91351351 * 375 = 342.57.
    garg = metrics.garg_crop_mask(375, 1242)
    ref = np.zeros((375, 1242), bool)
    ref[153:371, 44:1197] = True
    np.testing.assert_array_equal(garg, ref)
    eigen = metrics.eigen_crop_mask(375, 1242)
    ref = np.zeros((375, 1242), bool)
    ref[124:342, 44:1197] = True
    np.testing.assert_array_equal(eigen, ref)
    assert garg.sum() == 218 * 1153 and eigen.sum() == 218 * 1153


def test_valid_depth_mask():
    gt = np.zeros((375, 1242))
    gt[200, 100] = 80.0  # the bounds are strict
    gt[200, 101] = 79.9
    gt[200, 102] = 1e-3
    gt[200, 103] = 2e-3
    gt[10, 100] = 5.0  # outside both crops
    gt[130, 100] = 5.0  # inside Eigen's crop, above Garg's
    gt[200, 104] = np.nan
    assert np.argwhere(metrics.valid_depth_mask(gt)).tolist() == [[200, 101], [200, 103]]
    assert np.argwhere(metrics.valid_depth_mask(gt, crop="eigen")).tolist() == [
        [130, 100], [200, 101], [200, 103]]
    assert metrics.valid_depth_mask(gt, crop=None).sum() == 4
    assert metrics.valid_depth_mask(gt, max_depth=100.0).sum() == 3
    with pytest.raises(ValueError, match="crop"):
        metrics.valid_depth_mask(gt, crop="kitti")
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        metrics.valid_depth_mask(gt[None])


def test_median_scale():
    assert metrics.median_scale([1.0, 2.0, 30.0], [0.5, 0.25, 10.0]) == pytest.approx(4.0)


def _gt_image(rng, h, w, frac):
    gt = rng.uniform(2.0, 70.0, (h, w))
    gt[rng.uniform(size=(h, w)) > frac] = 0.0
    return gt


def test_evaluate_depth_per_image_protocol():
    """Two images with different valid counts and scales: the result is the per-image mean
    of depth_errors after median scaling and clamping, computed here step by step."""
    rng = np.random.default_rng(1)
    gts = [_gt_image(rng, 20, 30, 0.9), _gt_image(rng, 24, 32, 0.3)]
    preds = [gts[0] / 3.0 * np.exp(rng.normal(scale=0.1, size=gts[0].shape)),
             np.full(gts[1].shape, 0.5)]
    preds[0][gts[0] == 0] = 1.0
    out = metrics.evaluate_depth(gts, preds)
    expected, ratios = [], []
    for gt, pred in zip(gts, preds):
        rows = slice(int(0.40810811 * gt.shape[0]), int(0.99189189 * gt.shape[0]))
        cols = slice(int(0.03594771 * gt.shape[1]), int(0.96405229 * gt.shape[1]))
        g, p = gt[rows, cols], pred[rows, cols]
        keep = (g > 1e-3) & (g < 80.0)
        g, p = g[keep], p[keep]
        ratio = np.median(g) / np.median(p)
        ratios.append(ratio)
        expected.append(errors_loop(g.tolist(), np.clip(p * ratio, 1e-3, 80.0).tolist()))
    for k in metrics.METRIC_NAMES:
        assert out[k] == pytest.approx((expected[0][k] + expected[1][k]) / 2, rel=1e-9), k
    assert out["scale_ratio_median"] == pytest.approx(np.median(ratios))
    assert out["scale_ratio_std"] == pytest.approx(np.std(np.array(ratios) / np.median(ratios)))
    assert out["scale_ratio_std"] > 0.1
    assert out["num_images"] == 2
    assert 2.5 < ratios[0] < 3.5


def test_evaluate_depth_clamps_and_no_scaling():
    gt = np.full((10, 10), 50.0)
    pred = np.full((10, 10), 500.0)  # clamped to 80 before the errors
    out = metrics.evaluate_depth([gt], [pred], crop=None, scaling="none")
    assert out["abs_rel"] == pytest.approx(30.0 / 50.0)
    # the ratio is measured (not applied) without scaling: median(gt) / median(pred) = 0.1
    assert out["scale_ratio_median"] == pytest.approx(0.1) and out["scale_ratio_std"] == 0.0
    assert out["scale_ratio_mean"] == pytest.approx(0.1)
    out = metrics.evaluate_depth([gt], [pred], crop=None)
    assert out["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert out["scale_ratio_median"] == pytest.approx(0.1)


def test_evaluate_depth_rejects_bad_input():
    gt = np.full((10, 10), 5.0)
    with pytest.raises(ValueError, match="image 1: pred shape"):
        metrics.evaluate_depth([gt, gt], [gt, gt[:5]])
    with pytest.raises(ValueError, match="image 0 has no valid"):
        metrics.evaluate_depth([np.zeros((10, 10))], [gt])
    with pytest.raises(ValueError, match="scaling"):
        metrics.evaluate_depth([gt], [gt], scaling="stereo")
    with pytest.raises(ValueError, match="1 gt_depths vs 2"):
        metrics.evaluate_depth([gt], [gt, gt])
