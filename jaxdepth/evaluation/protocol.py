"""The Eigen protocol's pieces that every depth table shares (as Monodepth2's
evaluate_depth.py): a predicted disparity is resized to the ground-truth size (bilinear) and
inverted, compared on GT in (1e-3, 80) m inside the Garg crop (velodyne GT) or on all valid
pixels (improved / dense GT), per-image median scaling unless ``scaling='none'``, metrics
averaged over images; and the fixed-width table of such rows."""
from __future__ import annotations

from typing import Dict, Optional

import cv2
import numpy as np

from jaxdepth import metrics
from jaxdepth.data.augment import crop_window

METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def resize_disparity_to_depth(disp: np.ndarray, shape) -> np.ndarray:
    """Resize a disparity map to the GT size (bilinear) and invert it (Monodepth2's order)."""
    h, w = shape
    d = cv2.resize(np.asarray(disp, np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    return 1.0 / np.maximum(d, 1e-8)


def zoomed_ground_truth(gt: np.ndarray, frac: float, image_size, crop: Optional[str]):
    """The ground truth of a test image zoomed by `frac` (`predict.zoomed_batch`): the
    protocol's crop ('garg' / 'eigen' / None) applied to the whole map first (its pixels
    outside set to 0, unknown), then the window that `augment.crop_window` takes of the
    (H, W) = `image_size` network input, scaled to the map's size. The zoomed image's
    predicted depth is then compared on it with no further crop (`crop=None`): the same
    pixels, seen magnified."""
    gt = np.asarray(gt)
    if crop is not None:
        inside = {"garg": metrics.garg_crop_mask, "eigen": metrics.eigen_crop_mask}[crop]
        gt = np.where(inside(*gt.shape), gt, 0).astype(gt.dtype)
    height, width = image_size
    x0, y0, cw, ch = crop_window(height, width, frac, frac)
    gh, gw = gt.shape
    rows = slice(round(y0 * gh / height), round((y0 + ch) * gh / height))
    cols = slice(round(x0 * gw / width), round((x0 + cw) * gw / width))
    return np.ascontiguousarray(gt[rows, cols])


def evaluate_predictions(gts, pred_depths, crop: Optional[str], scaling: str) -> Dict:
    return metrics.evaluate_depth(gts, pred_depths, crop=crop, min_depth=1e-3, max_depth=80.0,
                                  scaling=scaling)


def format_table(rows: Dict[str, Dict], title: str = "") -> str:
    """Rows name -> metrics dict as a fixed-width table (lower is better, except a1..a3), plus
    the mean and relative spread of the per-image scale ratio median(gt) / median(pred),
    measured before any scaling (about 1 for a metric model), where the rows have it."""
    ratio = any("scale_ratio_mean" in r for r in rows.values())
    width = max([28] + [len(name) + 1 for name in rows])
    head = " " * width + "".join(f"{m:>10s}" for m in METRIC_NAMES)
    head += f"{'sr_mean':>10s}{'sr_std':>10s}" if ratio else ""
    lines = [title, head] if title else [head]
    for name, res in rows.items():
        line = f"{name:{width}s}" + "".join(f"{res[m]:10.4f}" for m in METRIC_NAMES)
        if ratio:
            line += "".join(f"{res[k]:10.4f}" if k in res else f"{'-':>10s}"
                            for k in ("scale_ratio_mean", "scale_ratio_std"))
        lines.append(line)
    if ratio:
        lines.append("sr_mean, sr_std: per-image ratio median(gt) / median(pred) before scaling; "
                     "mean over images, std / median")
    return "\n".join(lines)
