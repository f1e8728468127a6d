"""Depth metrics and the KITTI Eigen evaluation protocol (as Monodepth2's evaluate_depth.py),
in numpy.

Evaluation works on variable-size masked pixel sets, one image at a time; numpy avoids a
recompilation per mask size. Every function accepts array-likes (numpy, jax, lists).
"""
from __future__ import annotations

import numpy as np

# The uncertainty metrics' public name is metrics.sparsification (the package's API); they live in
# their own module.
from jaxdepth.sparsification import sparsification  # noqa: F401  (re-export)

# Fractional crop bounds (rows top, rows bottom, cols left, cols right), truncated with int().
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
EIGEN_CROP = (0.3324324, 0.91351351, 0.0359477, 0.96405229)
METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def depth_errors(gt, pred):
    """The seven Eigen et al. depth metrics over already-masked depths.

    gt, pred: (N,) (any equal shapes; flattened) positive depths in metres.
    Returns dict of floats: abs_rel = mean|gt - pred| / gt, sq_rel = mean (gt - pred)^2 / gt,
    rmse, rmse_log (natural log), and a1 / a2 / a3 = fraction with max(gt/pred, pred/gt)
    below 1.25, 1.25^2, 1.25^3.
    """
    gt = np.asarray(gt, dtype=np.float64).ravel()
    pred = np.asarray(pred, dtype=np.float64).ravel()
    if gt.shape != pred.shape:
        raise ValueError(f"depth_errors: gt has {gt.size} values, pred has {pred.size}")
    if gt.size == 0:
        raise ValueError("depth_errors: no pixels (empty gt / pred)")
    for name, arr in (("gt", gt), ("pred", pred)):
        if not np.all(arr > 0) or not np.all(np.isfinite(arr)):
            raise ValueError(f"depth_errors: {name} must be finite and > 0 (mask it first)")
    ratio = np.maximum(gt / pred, pred / gt)
    diff = gt - pred
    log_diff = np.log(gt) - np.log(pred)
    return {
        "abs_rel": float(np.mean(np.abs(diff) / gt)),
        "sq_rel": float(np.mean(diff**2 / gt)),
        "rmse": float(np.sqrt(np.mean(diff**2))),
        "rmse_log": float(np.sqrt(np.mean(log_diff**2))),
        "a1": float(np.mean(ratio < 1.25)),
        "a2": float(np.mean(ratio < 1.25**2)),
        "a3": float(np.mean(ratio < 1.25**3)),
    }


def _crop_mask(height, width, bounds):
    top, bottom, left, right = bounds
    mask = np.zeros((height, width), dtype=bool)
    mask[int(top * height):int(bottom * height), int(left * width):int(right * width)] = True
    return mask


def garg_crop_mask(height, width):
    """(H, W) bool, True inside Garg's crop: rows [int(0.40810811 H), int(0.99189189 H)),
    cols [int(0.03594771 W), int(0.96405229 W)) (Monodepth2's Eigen-split evaluation).
    """
    return _crop_mask(height, width, GARG_CROP)


def eigen_crop_mask(height, width):
    """(H, W) bool, True inside Eigen's crop: rows [int(0.3324324 H), int(0.91351351 H)),
    cols [int(0.0359477 W), int(0.96405229 W)).
    """
    return _crop_mask(height, width, EIGEN_CROP)


def valid_depth_mask(gt, min_depth=1e-3, max_depth=80.0, crop="garg"):
    """(H, W) bool: min_depth < gt < max_depth (strict), inside the crop.

    gt: (H, W) depth in metres, 0 (or nan) where unknown. crop: "garg", "eigen" or None
    (None: no crop, as for the improved-GT eigen_benchmark split).
    """
    gt = np.asarray(gt)
    if gt.ndim != 2:
        raise ValueError(f"valid_depth_mask: gt must be (H, W), got shape {gt.shape}")
    with np.errstate(invalid="ignore"):
        mask = (gt > min_depth) & (gt < max_depth)
    if crop == "garg":
        mask &= garg_crop_mask(*gt.shape)
    elif crop == "eigen":
        mask &= eigen_crop_mask(*gt.shape)
    elif crop is not None:
        raise ValueError(f"valid_depth_mask: crop must be 'garg', 'eigen' or None, got {crop!r}")
    return mask


def median_scale(gt, pred):
    """median(gt) / median(pred) over already-masked depths (monocular scale alignment)."""
    return float(np.median(np.asarray(gt, np.float64)) / np.median(np.asarray(pred, np.float64)))


def evaluate_depth(gt_depths, pred_depths, crop="garg", min_depth=1e-3, max_depth=80.0,
                   scaling="median"):
    """Per-image evaluation of predicted depths against ground truth, averaged over images.

    gt_depths:   sequence of (H_i, W_i) depths in metres, 0 where unknown.
    pred_depths: sequence of (H_i, W_i) predicted depths already resized to the GT size
                 (resize the disparity, then invert, as Monodepth2 does; the caller does it).
    Per image: valid_depth_mask(gt, min_depth, max_depth, crop); with scaling="median" the
    prediction is multiplied by median_scale over the valid pixels ("none": left as is);
    then clamped to [min_depth, max_depth]; then depth_errors.
    Returns dict: the seven metrics averaged over images; the per-image ratio
    median(gt) / median(pred) over the valid pixels, measured for either scaling (with "none"
    it says how metric the model is): 'scale_ratio_median' (median over images),
    'scale_ratio_mean', 'scale_ratio_std' (standard deviation of ratios / median, the relative
    spread Monodepth2's evaluation reports); and 'num_images'.
    """
    if scaling not in ("median", "none"):
        raise ValueError(f"evaluate_depth: scaling must be 'median' or 'none', got {scaling!r}")
    if len(gt_depths) != len(pred_depths):
        raise ValueError(f"evaluate_depth: {len(gt_depths)} gt_depths vs "
                         f"{len(pred_depths)} pred_depths")
    if len(gt_depths) == 0:
        raise ValueError("evaluate_depth: no images")
    per_image, ratios = [], []
    for i, (gt, pred) in enumerate(zip(gt_depths, pred_depths)):
        gt = np.asarray(gt, np.float64)
        pred = np.asarray(pred, np.float64)
        if gt.shape != pred.shape:
            raise ValueError(f"evaluate_depth: image {i}: pred shape {pred.shape} != gt shape "
                             f"{gt.shape} (resize the prediction to the GT size first)")
        mask = valid_depth_mask(gt, min_depth, max_depth, crop)
        if not mask.any():
            raise ValueError(f"evaluate_depth: image {i} has no valid ground-truth pixel")
        gt_v, pred_v = gt[mask], pred[mask]
        ratio = median_scale(gt_v, pred_v)
        ratios.append(ratio)
        pred_v = np.clip(pred_v * (ratio if scaling == "median" else 1.0), min_depth, max_depth)
        per_image.append(depth_errors(gt_v, pred_v))
    result = {k: float(np.mean([m[k] for m in per_image])) for k in METRIC_NAMES}
    median_ratio = float(np.median(ratios))
    result["scale_ratio_median"] = median_ratio
    result["scale_ratio_mean"] = float(np.mean(ratios))
    result["scale_ratio_std"] = float(np.std(np.asarray(ratios) / median_ratio))
    result["num_images"] = len(per_image)
    return result
