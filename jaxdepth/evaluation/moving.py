"""Depth errors on independently moving objects vs the static scene (synthetic data).

The synthetic driving world labels every pixel with its material (`material_02`), and its
cars that drive (the car ahead at about the camera's speed and the oncoming traffic) have their
own material, ``car_moving``. Two splits of the test images are reported:

- pixels: per image, the prediction is median-scaled over all its valid pixels (the usual
  per-image protocol), then the seven metrics are computed separately on the moving-object
  pixels and on the rest, and averaged over the images that have at least `min_pixels` of
  each. Dense ground truth (``proj_depth/groundtruth``) at the training resolution, cap 80 m.
- frames: the Eigen-protocol rows (the caller's ground truth and crop) of the images with
  moving-object pixels (at least `min_fraction` of the valid pixels) and of those without any.
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from jaxdepth import metrics
from jaxdepth.data.synthetic.driving import MATERIAL_IDS
from jaxdepth.evaluation.loader import eval_loader
from jaxdepth.evaluation.protocol import evaluate_predictions, resize_disparity_to_depth

MOVING_MATERIALS = ("car_moving",)


def load_materials(data_path: str, split_file: str, size: Tuple[int, int], img_ext: str = "",
                   batch_size: int = 8):
    """(materials, dense depth) lists of size = (height, width) maps for every line of a
    split, as the loader gives them (nearest-neighbour resized). Raises a clear error for data
    without material maps (real KITTI)."""
    loader = eval_loader(data_path, size, split_file, img_ext=img_ext, batch_size=batch_size,
                         load_material=True, load_depth_gt="improved")
    mats, gts = [], []
    for batch in loader.epoch(0):
        mats.extend(np.asarray(batch.material))
        gts.extend(np.asarray(batch.depth_gt))
    return mats, gts


def moving_pixel_errors(disps: Sequence[np.ndarray], materials: Sequence[np.ndarray],
                        dense_gts: Sequence[np.ndarray], min_depth=1e-3, max_depth=80.0,
                        min_pixels=20, moving_ids=None) -> Dict[str, dict]:
    """The pixel split (module docstring). disps: scaled disparities (any size, resized
    bilinearly to the ground truth's); materials, dense_gts: (H, W) per image.
    Returns {'moving objects': metrics, 'static scene': metrics}, each with 'num_images' and
    'num_pixels', over the images that have both groups."""
    ids = np.asarray(moving_ids if moving_ids is not None
                     else [MATERIAL_IDS[m] for m in MOVING_MATERIALS])
    groups = ("moving objects", "static scene")
    per = {g: [] for g in groups}
    pixels = {g: 0 for g in groups}
    for disp, mat, gt in zip(disps, materials, dense_gts):
        gt = np.asarray(gt, np.float64)
        valid = (gt > min_depth) & (gt < max_depth)
        if not valid.any():
            continue
        pred = resize_disparity_to_depth(disp, gt.shape).astype(np.float64)
        pred = np.clip(pred * metrics.median_scale(gt[valid], pred[valid]), min_depth, max_depth)
        moving = np.isin(mat, ids)
        sel = {"moving objects": valid & moving, "static scene": valid & ~moving}
        if min(int(s.sum()) for s in sel.values()) < min_pixels:
            continue
        for g in groups:
            per[g].append(metrics.depth_errors(gt[sel[g]], pred[sel[g]]))
            pixels[g] += int(sel[g].sum())
    out = {}
    for g in groups:
        rows = per[g]
        res = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]} if rows else {}
        out[g] = {**res, "num_images": len(rows), "num_pixels": pixels[g]}
    return out


def frames_with_moving_objects(materials: Sequence[np.ndarray], dense_gts: Sequence[np.ndarray],
                               min_fraction=0.005, max_depth=80.0, moving_ids=None):
    """Boolean per image: moving-object pixels make up at least `min_fraction` of its valid
    pixels; and a second boolean: none at all (images in between belong to neither)."""
    ids = np.asarray(moving_ids if moving_ids is not None
                     else [MATERIAL_IDS[m] for m in MOVING_MATERIALS])
    has, none = [], []
    for mat, gt in zip(materials, dense_gts):
        valid = (np.asarray(gt) > 0) & (np.asarray(gt) < max_depth)
        frac = float((valid & np.isin(mat, ids)).sum()) / max(int(valid.sum()), 1)
        has.append(frac >= min_fraction)
        none.append(frac == 0.0)
    return np.array(has), np.array(none)


def evaluate_moving(disps: Sequence[np.ndarray], pred_depths: Sequence[np.ndarray],
                    gts: Sequence[np.ndarray], crop: Optional[str], scaling: str,
                    materials: Sequence[np.ndarray], dense_gts: Sequence[np.ndarray]) -> Dict:
    """Both splits of the module docstring: {'pixels': `moving_pixel_errors` of the
    disparities, 'frames': {'<group> (<scaling>)': the caller's protocol (`gts`, `crop`,
    `scaling`) on the depths of the frames with / without moving objects ({} for none)}}."""
    frames = {}
    for name, sel in zip(("frames with moving objects", "frames without"),
                         frames_with_moving_objects(materials, dense_gts)):
        idx = np.flatnonzero(sel)
        frames[f"{name} ({scaling})"] = evaluate_predictions(
            [gts[i] for i in idx], [pred_depths[i] for i in idx], crop,
            scaling) if len(idx) else {}
    return {"pixels": moving_pixel_errors(disps, materials, dense_gts), "frames": frames}


def format_moving_table(pixel_split: Dict[str, dict], frame_rows: Dict[str, dict]) -> str:
    keys = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
    lines = ["moving objects (material car_moving) vs static scene:",
             f"{'':34s}" + "".join(f"{k:>10s}" for k in keys) + f"{'images':>8s}"]
    for name, r in list(pixel_split.items()) + list(frame_rows.items()):
        if "abs_rel" not in r:
            lines.append(f"{name:34s} (no images)")
            continue
        lines.append(f"{name:34s}" + "".join(f"{r[k]:10.4f}" for k in keys) +
                     f"{int(r['num_images']):8d}")
    lines.append("pixel rows: dense ground truth at the training size, per-image median scale "
                 "over all pixels; frame rows: the table's protocol on the frames with / "
                 "without moving-object pixels")
    return "\n".join(lines)
