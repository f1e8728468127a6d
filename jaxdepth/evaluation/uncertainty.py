"""Uncertainty evaluation of a checkpoint: sparsification curves, AUSE / AURG (Poggi et al.
2020, `jaxdepth.sparsification`) and, on synthetic data, uncertainty by surface material.

Per image, on exactly the pixels and the median-scaled, clamped prediction of the depth
evaluation (`metrics.evaluate_depth`): the method's uncertainty map (bilinearly resized to the
ground-truth size, like the disparity) ranks the pixels; curves, AUSE and AURG are computed
per image and averaged. Rescaling a prediction by a per-image factor rescales a depth
variance by a constant, so the ranking (and every number here) is unchanged by the scaling.
"""
from __future__ import annotations

import os
from typing import Dict

import cv2
import numpy as np

from jaxdepth import metrics
from jaxdepth.sparsification import (METRICS, plot_sparsification, sparsification,
                                     sparsification_average)

# Material ids of the synthetic generator (jaxdepth.data.synthetic.driving.MATERIALS): the
# deliberately textureless surfaces and a textured surface at similar distances.
TEXTURELESS = {"facade_blank": 6, "wall_blank": 7}
TEXTURED = {"facade_textured": 5}


def resize_map(x: np.ndarray, shape) -> np.ndarray:
    """(h, w) -> shape (H, W), bilinear (the uncertainty follows the disparity's resize)."""
    h, w = shape
    return cv2.resize(np.asarray(x, np.float32), (w, h), interpolation=cv2.INTER_LINEAR)


def sparsification_metrics(gts, pred_depths, uncertainties, crop, scaling="median",
                           min_depth=1e-3, max_depth=80.0) -> Dict[str, dict]:
    """Per-image sparsification for abs_rel, rmse and a1 (as 1 - a1), averaged over images.

    gts, pred_depths, uncertainties: sequences of (H_i, W_i) maps at the GT size (0 = no GT).
    Pixels, scaling and clamping exactly as `metrics.evaluate_depth`. Returns
    {metric: dict(curve (51,), oracle (51,), ause, aurg)}.
    """
    per_metric = {m: [] for m in METRICS}
    for i, (gt, pred, unc) in enumerate(zip(gts, pred_depths, uncertainties)):
        gt, pred, unc = (np.asarray(a, np.float64) for a in (gt, pred, unc))
        if not (gt.shape == pred.shape == unc.shape):
            raise ValueError(f"sparsification_metrics: image {i}: gt {gt.shape}, pred "
                             f"{pred.shape}, uncertainty {unc.shape} must match")
        mask = metrics.valid_depth_mask(gt, min_depth, max_depth, crop)
        if not mask.any():
            raise ValueError(f"sparsification_metrics: image {i} has no valid ground truth")
        gt_v, pred_v, unc_v = gt[mask], pred[mask], unc[mask]
        ratio = metrics.median_scale(gt_v, pred_v) if scaling == "median" else 1.0
        pred_v = np.clip(pred_v * ratio, min_depth, max_depth)
        for m in METRICS:
            per_metric[m].append(sparsification(gt_v, pred_v, unc_v, m))
    return {m: sparsification_average(r) for m, r in per_metric.items()}


def uncertainty_columns(spars: Dict[str, dict]) -> Dict[str, float]:
    """{'ause_abs_rel': ..., 'aurg_abs_rel': ..., ...} for a results row."""
    out = {}
    for m in METRICS:
        out[f"ause_{m}"] = float(spars[m]["ause"])
        out[f"aurg_{m}"] = float(spars[m]["aurg"])
    return out


def format_uncertainty_table(rows: Dict[str, Dict]) -> str:
    """The AUSE / AURG block of the results table (rows without them are left out)."""
    cols = [f"{k}_{m}" for m in METRICS for k in ("ause", "aurg")]
    head = f"{'':28s}" + "".join(f"{c:>13s}" for c in cols)
    lines = ["uncertainty (AUSE lower is better, AURG higher; a1 as 1 - a1)", head]
    for name, res in rows.items():
        if cols[0] in res:
            lines.append(f"{name:28s}" + "".join(f"{res[c]:13.4f}" for c in cols))
    return "\n".join(lines)


def write_sparsification_plots(curves: Dict[str, Dict[str, dict]], out_dir: str,
                               prefix: str = "sparsification") -> list:
    """curves: method name -> `sparsification_metrics` result. One PNG per metric in out_dir,
    `<prefix>_<metric>.png`, every method's curve with its oracle. Returns the paths."""
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for m in METRICS:
        label = "1 - a1" if m == "a1" else m
        data = {name: (c[m]["curve"], c[m]["oracle"]) for name, c in curves.items()}
        path = os.path.join(out_dir, f"{prefix}_{m}.png")
        paths.append(plot_sparsification(data, path, title=f"sparsification: {label}"))
    return paths


DEPTH_BINS = ((0.0, 8.0), (8.0, 15.0), (15.0, 25.0), (25.0, 40.0), (40.0, 80.0))


def uncertainty_by_material(maps: Dict[str, list], max_depth=80.0, groups=None,
                            depth_bins=DEPTH_BINS, min_pixels=20) -> Dict[str, dict]:
    """Median-normalised uncertainty per material group, at the training resolution.

    maps: `predict.predict_maps(..., load_material=True, load_depth_gt=True)` output with
    'uncertainty' (and optionally 'scale'). Per image, each map is divided by its median over
    the pixels with ground truth (0 < depth < max_depth; depth variances of different images
    differ by their squared scale), then pooled per group. Returns
    {group: dict(pixels, uncertainty (mean normalised), scale (if present), mean_depth)} and
    'paired': the fraction of images containing both groups in which the textureless mean
    exceeds the textured one; and 'by_depth': the same comparison at matched depth, one row
    per ground-truth depth bin [lo, hi) of `depth_bins` (a depth variance grows steeply with
    depth, so the pooled means compare the groups' depths as much as their textures): the
    mean over images of each group's mean normalised uncertainty, over images with at least
    `min_pixels` of the group in the bin, and the paired fraction over images with both.
    """
    groups = groups or {"textureless (6, 7)": tuple(TEXTURELESS.values()),
                        "textured (5)": tuple(TEXTURED.values())}
    keys = [k for k in ("uncertainty", "scale") if k in maps]
    sums = {g: {k: 0.0 for k in keys + ["depth"]} for g in groups}
    counts = {g: 0 for g in groups}
    wins, both = 0, 0
    per_image = []  # (normalised uncertainty, gt, {group: valid pixels of it}) for by_depth
    for i, (mat, gt) in enumerate(zip(maps["material"], maps["depth_gt"])):
        gt = np.asarray(gt)
        valid = (gt > 0) & (gt < max_depth)
        if not valid.any():
            continue
        normed = {k: np.asarray(maps[k][i], np.float64) /
                  max(float(np.median(np.asarray(maps[k][i])[valid])), 1e-30) for k in keys}
        masks = {g: valid & np.isin(mat, ids) for g, ids in groups.items()}
        per_image.append((normed["uncertainty"], gt, masks))
        image_means = {}
        for g, sel in masks.items():
            n = int(sel.sum())
            if not n:
                continue
            counts[g] += n
            for k in keys:
                sums[g][k] += float(normed[k][sel].sum())
            sums[g]["depth"] += float(gt[sel].sum())
            image_means[g] = float(normed["uncertainty"][sel].mean())
        if len(image_means) == 2:
            both += 1
            a, b = (image_means[g] for g in groups)
            wins += int(a > b)
    out = {}
    for g in groups:
        n = max(counts[g], 1)
        out[g] = {"pixels": counts[g], "mean_depth": sums[g]["depth"] / n,
                  **{k: sums[g][k] / n for k in keys}}
    out["paired"] = {"images": both, "fraction_textureless_higher": wins / max(both, 1)}
    out["by_depth"] = _by_depth(per_image, list(groups), depth_bins, min_pixels)
    return out


def _by_depth(per_image, names, depth_bins, min_pixels):
    """The 'by_depth' rows from the per-image normalised maps of `uncertainty_by_material`."""
    rows = []
    for lo, hi in depth_bins:
        means = {g: [] for g in names}
        wins = both = 0
        for u, gt, masks in per_image:
            in_bin = (gt >= lo) & (gt < hi)
            image = {}
            for g in names:
                sel = in_bin & masks[g]
                if int(sel.sum()) >= min_pixels:
                    image[g] = float(u[sel].mean())
                    means[g].append(image[g])
            if len(image) == len(names) == 2:
                both += 1
                wins += int(image[names[0]] > image[names[1]])
        rows.append({"depth": [lo, hi],
                     **{g: {"images": len(v), "uncertainty": float(np.mean(v)) if v else None}
                        for g, v in means.items()},
                     "paired_images": both, "fraction_first_higher": wins / max(both, 1)})
    return rows


def format_material_table(by_material: Dict[str, dict]) -> str:
    """Text block of `uncertainty_by_material`."""
    lines = ["uncertainty by material (per-image median-normalised; 1 = the image's median)"]
    for g, r in by_material.items():
        if g in ("paired", "by_depth"):
            continue
        extra = f"  scale {r['scale']:.3f}" if "scale" in r else ""
        lines.append(f"  {g:20s} pixels {r['pixels']:8d}  mean depth {r['mean_depth']:6.2f} m"
                     f"  uncertainty {r.get('uncertainty', float('nan')):.3f}{extra}")
    p = by_material["paired"]
    lines.append(f"  images with both groups: {p['images']}, textureless higher in "
                 f"{100 * p['fraction_textureless_higher']:.1f} %")
    rows = by_material.get("by_depth", [])
    if rows:
        names = [g for g in by_material if g not in ("paired", "by_depth")]
        lines.append("  at matched ground-truth depth (mean over images of the normalised mean):")
        for r in rows:
            cells = "".join(f"  {g.split(' ')[0]} " + (f"{r[g]['uncertainty']:.3f}" if
                            r[g]["uncertainty"] is not None else "-") + f" ({r[g]['images']})"
                            for g in names)
            lines.append(f"    {r['depth'][0]:4.0f}-{r['depth'][1]:<4.0f} m{cells}  "
                         f"{names[0].split(' ')[0]} higher in {r['paired_images']} paired "
                         f"images: {100 * r['fraction_first_higher']:.1f} %")
    return "\n".join(lines)
