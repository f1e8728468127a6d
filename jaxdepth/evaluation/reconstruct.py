"""Uncertainty-aware 3D reconstruction of one ScanNet scene from a checkpoint (VDN §4.2,
Eq. 11, Fig. 4; the ScanNet protocol of VDN §4.1).

Every `frame_stride`-th frame with a valid pose is predicted at the checkpoint's training
resolution (colour resized with INTER_AREA, K scaled; the GT depth is moved onto that grid).
Depth scaling: 'median' multiplies each prediction by median(gt) / median(pred) over its
pixels with GT (monocular models: their scale is unknown), 'none' keeps it (models trained
with ground-truth poses are metric), 'auto' picks median for --pose_source=net checkpoints
and none for gt ones; the choice is printed. A depth variance scales with the square of the
depth, so the uncertainty is multiplied by the same factor squared.

The predictions are fused with `recon.tsdf.fuse` (every row on the same voxel grid, the one
of the unmasked predictions), once unmasked and, for models with an uncertainty, keeping the
`keep` percent least uncertain pixels of the whole scene (one threshold over all fused
frames: a percentile of the pixels' uncertainty). The ground-truth depth of the same frames
is fused too, as the reference row. Every mesh is scored against the scene's
`<scene>_vh_clean_2.ply` with `recon.metrics.mesh_prf` (precision, recall, F at eps), and
the kept pixels' 2D depth RMSE is reported beside it. Pixels beyond `max_fuse_depth` are
integrated in no row (Open3D's depth_trunc).

The per-pixel check (`pixel_check`) says whether the uncertainty marks the errors: Spearman's
rank correlation of the uncertainty with |depth - gt| over the fused pixels, and, for scenes
with material ids (jaxdepth's synthetic rooms), the errors, the relative uncertainty and the
same correlation per surface material and for the textureless surfaces as a group.
"""
from __future__ import annotations

import csv
import json
import os
from typing import Dict, Optional, Sequence

import cv2
import numpy as np
import trimesh
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy import stats
from tqdm.auto import tqdm

from jaxdepth import metrics
from jaxdepth.data.augment import resize_image
from jaxdepth.data.calib import scale_intrinsics
from jaxdepth.data.scannet import ScanNetScene, depth_to_image_grid
from jaxdepth.data.synthetic import indoor
from jaxdepth.evaluation import uncertainty as evu
from jaxdepth.evaluation.model import load_checkpoint, with_point_estimate
from jaxdepth.recon import metrics as mesh_metrics, tsdf

DEFAULT_KEEP = (100, 90, 80, 70, 60, 50, 40, 30)
COLUMNS = ("row", "keep_percent", "threshold", "fraction_kept", "rmse_2d", "abs_rel_2d",
           "precision", "recall", "fscore", "faces")


def _run_dir(path: str) -> Optional[str]:
    """The run directory of a checkpoint path (the folder with config.json), if any."""
    p = os.path.abspath(path)
    for _ in range(4):
        if os.path.isfile(os.path.join(p, "config.json")):
            return p
        p = os.path.dirname(p)
    return None


def _load_model(checkpoint: str):
    """`model.load_checkpoint`, every failure to read a model there a FileNotFoundError
    naming --checkpoint (a missing folder, or one that holds no checkpoint)."""
    if not os.path.exists(checkpoint):
        raise FileNotFoundError(f"--checkpoint={checkpoint}: no such run directory or "
                                "checkpoint folder")
    try:
        return load_checkpoint(checkpoint)
    except FileNotFoundError:
        raise
    except Exception as err:  # orbax reports a non-checkpoint folder in many ways
        raise FileNotFoundError(f"--checkpoint={checkpoint}: not a jaxdepth checkpoint "
                                f"({type(err).__name__}: {err})") from None


def load_scene(scene_dir: str):
    """(ScanNetScene, GT trimesh); FileNotFoundError naming the missing folder or mesh."""
    if not os.path.isdir(scene_dir):
        raise FileNotFoundError(f"--scene={scene_dir}: no such scene folder")
    scene = ScanNetScene(scene_dir)
    if not os.path.isfile(scene.mesh_path):
        raise FileNotFoundError(f"--scene={scene_dir}: no ground-truth mesh {scene.mesh_path}")
    mesh = trimesh.load(scene.mesh_path, process=False, force="mesh")
    if len(mesh.faces) == 0:
        raise ValueError(f"{scene.mesh_path}: the ground-truth mesh has no faces")
    return scene, mesh


def choose_scaling(scaling: str, cfg) -> str:
    """'auto' resolved for the checkpoint: median for pose-network runs, none for GT-pose
    ones (metric)."""
    if scaling not in ("auto", "median", "none"):
        raise ValueError(f"--scaling={scaling}: auto, median or none")
    if scaling == "auto":
        return "median" if cfg.model.pose_source == "net" else "none"
    return scaling


def predict_scene(method, variables, cfg, scene: ScanNetScene, frame_stride: int = 10,
                  scaling: str = "none", batch_size: int = 4, progress: bool = True) -> Dict:
    """Predictions for every frame_stride-th frame (positions 0, stride, ...) with a valid pose.

    Returns frames (N,) file numbers, poses (N, 4, 4) camera-to-world, K (3, 3) of the
    (H, W) training grid, depth (N, H, W) metres (scaled), uncertainty (N, H, W) or None,
    gt (N, H, W) metres (0 = unknown), material (N, H, W) int32 surface ids (nearest
    neighbour onto the grid) or None where the scene has none, ratio (N,) the scale factors
    applied (1 for 'none'), raw_ratio (N,) median(gt) / median(pred) before any scaling,
    skipped_invalid_pose.
    """
    if frame_stride < 1:
        raise ValueError(f"--frame_stride={frame_stride}: must be >= 1")
    h, w = cfg.data.height, cfg.data.width
    positions = np.arange(0, len(scene.frame_index), frame_stride)
    keep = positions[scene.valid[positions]]
    if not len(keep):
        raise ValueError(f"{scene.path}: no frame with a valid pose among every "
                         f"{frame_stride}th frame")
    K = None
    images, gts, materials = [], [], []
    for p in tqdm(keep, disable=not progress, desc="read frames", unit="frame"):
        rgb = scene.read_color(scene.frame_index[p])
        if K is None:
            K = scale_intrinsics(scene.K_color, (rgb.shape[1], rgb.shape[0]), (w, h))
        images.append(resize_image(rgb, w, h).astype(np.float32) / np.float32(255.0))
        gts.append(depth_to_image_grid(scene.read_depth(scene.frame_index[p]), scene.K_depth,
                                       K, w, h))
        if scene.has_materials:
            ids = scene.read_material(scene.frame_index[p]).astype(np.uint16)
            materials.append(cv2.resize(ids, (w, h), interpolation=cv2.INTER_NEAREST))
    images, gt = np.stack(images), np.stack(gts)
    outs: Dict[str, list] = {"depth": [], "uncertainty": []}
    for s in tqdm(range(0, len(images), batch_size), disable=not progress, desc="predict",
                  unit="batch"):
        chunk = images[s:s + batch_size]
        n = len(chunk)
        if n < batch_size:   # a full batch keeps one compiled shape
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], batch_size - n, 0)])
        pred = method.predict(variables, chunk)
        outs["depth"].extend(pred["depth"][:n, ..., 0])
        if "uncertainty" in pred:
            outs["uncertainty"].extend(pred["uncertainty"][:n, ..., 0])
    depth = np.stack(outs["depth"]).astype(np.float32)
    unc = np.stack(outs["uncertainty"]).astype(np.float32) if outs["uncertainty"] else None
    raw = np.array([metrics.median_scale(g[g > 0], d[g > 0]) if (g > 0).any() else 1.0
                    for g, d in zip(gt, depth)])
    ratio = raw if scaling == "median" else np.ones(len(depth))
    depth = depth * ratio[:, None, None].astype(np.float32)
    if unc is not None:
        unc = unc * (ratio ** 2)[:, None, None].astype(np.float32)
    material = np.stack(materials).astype(np.int32) if materials else None
    return dict(frames=scene.frame_index[keep], poses=scene.poses[keep], K=K, depth=depth,
                uncertainty=unc, gt=gt, material=material, ratio=ratio, raw_ratio=raw,
                skipped_invalid_pose=int(len(positions) - len(keep)))


def keep_mask(uncertainty, valid, keep_percent: float):
    """(mask (N, H, W) bool, threshold): the keep_percent % least uncertain valid pixels of
    all frames (uncertainty <= the keep_percent-th percentile; 100 keeps every valid pixel)."""
    if not 0 < keep_percent <= 100:
        raise ValueError(f"keep percent {keep_percent} not in (0, 100]")
    if keep_percent >= 100 or uncertainty is None:
        return valid.copy(), float("inf")
    threshold = float(np.percentile(uncertainty[valid], keep_percent))
    return valid & (uncertainty <= threshold), threshold


def depth_errors_2d(pred, gt, mask) -> Dict[str, float]:
    """Pooled RMSE and AbsRel of pred against gt over the mask's pixels with gt > 0."""
    sel = mask & (gt > 0)
    if not sel.any():
        return {"rmse_2d": float("nan"), "abs_rel_2d": float("nan")}
    rmse, abs_rel = _pooled_errors(np.abs(pred[sel].astype(np.float64) - gt[sel]),
                                   gt[sel].astype(np.float64))
    return {"rmse_2d": rmse, "abs_rel_2d": abs_rel}


def _pooled_errors(err, gt):
    """(RMSE, AbsRel) of absolute errors `err` against depths `gt` (flat float64)."""
    return float(np.sqrt(np.mean(err ** 2))), float(np.mean(err / gt))


def _pixel_row(err, gt, unc, unc_median, share) -> Dict[str, float]:
    rmse, abs_rel = _pooled_errors(err, gt)
    row = {"pixel_share": share, "abs_rel": abs_rel, "rmse": rmse}
    if unc is not None:
        row["relative_uncertainty"] = float(np.median(unc) / unc_median)
        row["spearman"] = (float(stats.spearmanr(unc, err)[0])
                           if len(err) >= 10 and np.ptp(unc) > 0 and np.ptp(err) > 0
                           else float("nan"))
    return row


def pixel_check(depth, gt, uncertainty, valid, material=None,
                names: Sequence[str] = indoor.MATERIALS,
                textureless: Sequence[str] = indoor.TEXTURELESS_MATERIALS) -> Dict:
    """Where the errors are and whether the uncertainty marks them, over the pixels of
    `valid` (N, H, W) with gt > 0.

    Each row: pixel_share, abs_rel and rmse of depth against gt; with an uncertainty also
    relative_uncertainty (the rows' median over the whole set's median) and spearman (rank
    correlation of the uncertainty with |depth - gt|; nan under 10 pixels or for a constant).
    Returns {"all": row, "materials": {name: row}} where material (N, H, W) ids index
    `names`; the group "textureless" pools the `textureless` names present.
    """
    sel = valid & (gt > 0)
    if not sel.any():
        return {"all": {}, "materials": {}}
    err = np.abs(depth[sel].astype(np.float64) - gt[sel])
    g = gt[sel].astype(np.float64)
    unc = None if uncertainty is None else uncertainty[sel].astype(np.float64)
    med = None if unc is None else float(np.median(unc))
    out = {"all": _pixel_row(err, g, unc, med, 1.0), "materials": {}}
    if material is None:
        return out
    ids = material[sel]
    groups = [(names[i] if 0 <= i < len(names) else f"id {i}", ids == i)
              for i in np.unique(ids)]
    flat = np.isin(ids, [names.index(n) for n in textureless if n in names])
    if flat.any():
        groups.append(("textureless", flat))
    for name, m in groups:
        out["materials"][name] = _pixel_row(err[m], g[m], None if unc is None else unc[m],
                                            med, float(m.mean()))
    return out


def format_pixel_check(check: Dict) -> str:
    """Text block of `pixel_check`."""
    if not check["all"]:
        return "per-pixel check: no pixel with ground truth"
    has_unc = "spearman" in check["all"]
    head = f"{'per-pixel check':24s}{'share':>7s}{'abs_rel':>9s}{'rmse':>8s}"
    head += f"{'rel. unc.':>10s}{'spearman':>10s}" if has_unc else ""
    lines = [head + ("  (spearman: uncertainty vs |error|)" if has_unc else "")]
    for name, r in [("all pixels", check["all"])] + list(check["materials"].items()):
        line = f"{name:24s}{r['pixel_share']:7.3f}{r['abs_rel']:9.4f}{r['rmse']:8.3f}"
        if has_unc:
            line += f"{r['relative_uncertainty']:10.3f}{r['spearman']:10.3f}"
        lines.append(line)
    return "\n".join(lines)


def reconstruct_scene(checkpoint: str, scene_dir: str, output_dir: str = "", *,
                      voxel_size: float = 0.05, truncation: float = 0.20,
                      frame_stride: int = 10, keep_percents: Sequence[float] = DEFAULT_KEEP,
                      scaling: str = "auto", eps: float = 0.05, max_fuse_depth: float = 8.0,
                      batch_size: int = 4, progress: bool = True,
                      point_estimate: str = "") -> Dict:
    """Predict, fuse, mesh and score one scene (module docstring). Writes into output_dir
    (default <run_dir>/reconstruction/<scene>): mesh_keep<P>.ply, mesh_gt_depth.ply,
    reconstruction.{csv,md,json} and reconstruction_curves.png. point_estimate: VDN's depth
    (mode, median, location; "" = the checkpoint's, `model.with_point_estimate`). Returns a
    summary dict with 'rows' (COLUMNS), 'table', 'depth_metrics', 'uncertainty_metrics',
    'pixel_check' (`pixel_check` over the fused pixels), 'scaling', 'point_estimate',
    'precision_monotone' and the written 'files'."""
    scene, gt_mesh = load_scene(scene_dir)
    cfg, method, variables = _load_model(checkpoint)
    cfg, method = with_point_estimate(cfg, point_estimate, method)
    scaling = choose_scaling(scaling, cfg)
    if not output_dir:
        run = _run_dir(checkpoint) or "."
        output_dir = os.path.join(run, "reconstruction", scene.name)
    os.makedirs(output_dir, exist_ok=True)
    pred = predict_scene(method, variables, cfg, scene, frame_stride, scaling, batch_size,
                         progress)
    depth, gt, unc = pred["depth"], pred["gt"], pred["uncertainty"]
    limit = max_fuse_depth if max_fuse_depth > 0 else np.inf
    valid = np.isfinite(depth) & (depth > 0) & (depth <= limit)
    gt_valid = (gt > 0) & (gt <= limit)
    keeps = sorted({float(k) for k in keep_percents} | {100.0}, reverse=True)
    if unc is None:
        keeps = [100.0]
    origin, dims = tsdf.grid_spec(depth, pred["poses"], pred["K"], voxel_size, truncation,
                                  masks=valid)
    bounds = np.stack([origin, origin + voxel_size * (np.asarray(dims) - 1)])
    gt_index = mesh_metrics.TriangleIndex(gt_mesh)
    rows, files = [], []

    def score(name, mesh, row):
        p, r, f = mesh_metrics.mesh_prf(mesh, gt_index, eps)
        path = os.path.join(output_dir, f"mesh_{name}.ply")
        mesh.export(path)
        files.append(path)
        rows.append({**row, "precision": p, "recall": r, "fscore": f,
                     "faces": int(len(mesh.faces))})

    for k in tqdm(keeps, disable=not progress, desc="fuse + score", unit="mesh"):
        mask, thr = keep_mask(unc, valid, k)
        mesh = tsdf.fuse(depth, pred["poses"], pred["K"], voxel_size, truncation, masks=mask,
                         bounds=bounds)
        score(f"keep{int(round(k)):03d}", mesh,
              {"row": "prediction", "keep_percent": k, "threshold": thr,
               "fraction_kept": float(mask.sum() / max(valid.sum(), 1)),
               **depth_errors_2d(depth, gt, mask)})
    mesh = tsdf.fuse(gt, pred["poses"], pred["K"], voxel_size, truncation, masks=gt_valid)
    score("gt_depth", mesh, {"row": "gt depth", "keep_percent": 100.0, "threshold": float("inf"),
                             "fraction_kept": 1.0, "rmse_2d": 0.0, "abs_rel_2d": 0.0})
    summary = _summarise(cfg, scene, pred, rows, valid, scaling, eps, voxel_size, truncation,
                         frame_stride, limit)
    files += _write_outputs(summary, output_dir)
    summary["files"], summary["output_dir"] = files, output_dir
    return summary


def _summarise(cfg, scene, pred, rows, valid, scaling, eps, voxel, trunc, stride, limit):
    unc = pred["uncertainty"]
    gts = list(pred["gt"])
    preds = list(pred["depth"])
    depth_rows = metrics.evaluate_depth(gts, preds, crop=None, min_depth=1e-3,
                                        max_depth=cfg.model.max_depth, scaling="none")
    unc_cols = {}
    if unc is not None:
        sp = evu.sparsification_metrics(gts, preds, list(unc), None, "none",
                                        max_depth=cfg.model.max_depth)
        unc_cols = evu.uncertainty_columns(sp)
    sweep = sorted((r for r in rows if r["row"] == "prediction"),
                   key=lambda r: r["keep_percent"])
    prec = [r["precision"] for r in sweep]
    monotone = bool(len(prec) > 1 and all(b <= a + 1e-12 for a, b in zip(prec, prec[1:])))
    note = (f"depth scaling: {scaling} (per image; mean factor {np.mean(pred['ratio']):.4f}; "
            f"raw median(gt)/median(pred) mean {np.mean(pred['raw_ratio']):.4f}, std "
            f"{np.std(pred['raw_ratio']):.4f})")
    estimate = cfg.vdn.point_estimate if cfg.loss.method == "vdn" else ""
    header = (f"{scene.name}: {len(pred['frames'])} frames (every {stride}th, "
              f"{pred['skipped_invalid_pose']} skipped for invalid poses), "
              f"{cfg.loss.method} (pose_source={cfg.model.pose_source}"
              f"{f', depth: the posterior {estimate}' if estimate else ''}), voxel {voxel} m, "
              f"truncation {trunc} m, eps {eps} m, fused depth <= {limit} m\n{note}")
    table = header + "\n" + format_table(rows)
    if unc is None:
        table += "\n(no uncertainty: the model predicts none, so only the unmasked row)"
    else:
        table += ("\nprecision non-increasing as more uncertain pixels are admitted: "
                  f"{'yes' if monotone else 'no'}")
    check = pixel_check(pred["depth"], pred["gt"], unc, valid, pred["material"])
    table += "\n" + format_pixel_check(check)
    return {"scene": scene.name, "method": cfg.loss.method,
            "pose_source": cfg.model.pose_source, "point_estimate": estimate,
            "scaling": scaling, "scaling_note": note,
            "rows": rows, "table": table, "pixel_check": check,
            "depth_metrics": {k: float(v) for k, v in depth_rows.items()},
            "uncertainty_metrics": unc_cols, "precision_monotone": monotone,
            "frames": [int(f) for f in pred["frames"]]}


def format_table(rows) -> str:
    head = (f"{'row':12s}{'keep %':>8s}{'kept':>8s}{'rmse_2d':>10s}{'absrel':>9s}"
            f"{'precision':>11s}{'recall':>9s}{'F':>8s}{'faces':>9s}")
    lines = [head]
    for r in rows:
        lines.append(f"{r['row']:12s}{r['keep_percent']:8.0f}{r['fraction_kept']:8.3f}"
                     f"{r['rmse_2d']:10.4f}{r['abs_rel_2d']:9.4f}{r['precision']:11.4f}"
                     f"{r['recall']:9.4f}{r['fscore']:8.4f}{r['faces']:9d}")
    return "\n".join(lines)


def format_markdown(summary) -> str:
    lines = [f"# {summary['scene']}: {summary['method']}", "", summary["scaling_note"], "",
             "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in summary["rows"]:
        lines.append("| " + " | ".join(f"{r[c]:.4f}" if isinstance(r[c], float) else str(r[c])
                                      for c in COLUMNS) + " |")
    lines += ["", "```", format_pixel_check(summary["pixel_check"]), "```"]
    return "\n".join(lines) + "\n"


def _write_outputs(summary, out_dir) -> list:
    paths = [os.path.join(out_dir, f"reconstruction.{ext}") for ext in ("csv", "md", "json")]
    with open(paths[0], "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(summary["rows"])
    with open(paths[1], "w") as fh:
        fh.write(format_markdown(summary))
    with open(paths[2], "w") as fh:
        json.dump({k: v for k, v in summary.items() if k != "table"}, fh, indent=2,
                  default=float)
    paths.append(plot_curves(summary["rows"], os.path.join(out_dir,
                                                           "reconstruction_curves.png"),
                             title=f"{summary['scene']}: {summary['method']}"))
    return paths


def plot_curves(rows, path: str, title: str = "") -> str:
    """Precision, recall and 2D RMSE against the fraction of pixels kept (VDN Fig. 4), the
    fusion of the ground-truth depth as a dashed reference. Draws on matplotlib's Agg canvas
    directly, so the global backend is left untouched."""
    sweep = sorted((r for r in rows if r["row"] == "prediction"),
                   key=lambda r: r["fraction_kept"])
    ref = next((r for r in rows if r["row"] == "gt depth"), None)
    x = [r["fraction_kept"] for r in sweep]
    fig = Figure(figsize=(12, 3.6))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3)
    for ax, key, label in zip(axes, ("precision", "recall", "rmse_2d"),
                              ("precision", "recall", "2D RMSE (m)")):
        ax.plot(x, [r[key] for r in sweep], "o-", label="prediction")
        if ref is not None and key != "rmse_2d":
            ax.axhline(ref[key], ls="--", c="gray", label="GT depth fused")
        ax.set_xlabel("fraction of pixels kept")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path
