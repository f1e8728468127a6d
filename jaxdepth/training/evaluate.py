"""Depth evaluation of a checkpoint: the Eigen protocol (methods.md §1.12) on KITTI raw or on
synthetic data in KITTI's layout, with the two trivial baselines the synthetic demo reports.

Per image: the predicted *disparity* is resized to the ground-truth size (bilinear), inverted,
compared on GT in (1e-3, 80) m inside the Garg crop (velodyne GT) or on all valid pixels
(improved / dense GT), per-image median scaling unless ``scaling='none'``, metrics averaged
over images.
"""
from __future__ import annotations

import json
import os
from typing import Dict, List, Optional

import cv2
import numpy as np

from jaxdepth import metrics
from jaxdepth.data import gt_export
from jaxdepth.data.kitti import KITTIRawDataset
from jaxdepth.data.loader import BatchLoader
from jaxdepth.data.splits import read_split_file
from jaxdepth.training import checkpoint as ckpt_lib
from jaxdepth.training import methods
from jaxdepth.training.config import Config, replace

METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def load_checkpoint(path: str):
    """-> (config, method, variables) of a jaxdepth run directory or checkpoint folder."""
    import orbax.checkpoint as ocp

    record = ckpt_lib.read_record(path)
    cfg = Config.from_dict(record["config"])
    method = methods.get(cfg)
    directory, step = ckpt_lib.find_checkpoint(path)
    mngr = ocp.CheckpointManager(directory)
    step = mngr.latest_step() if step is None else step
    restored = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore()))
    mngr.close()
    state = restored["state"]
    return cfg, method, {"params": state["params"], "batch_stats": state["batch_stats"]}


def predict_split(method, variables, cfg: Config, data_path: str, split_file: str,
                  batch_size: int = 4, img_ext: str = "", progress: bool = True):
    """Scaled disparity (H, W) at the training resolution for every line of a split."""
    from tqdm.auto import tqdm

    ds = KITTIRawDataset(data_path, split_file=split_file, height=cfg.data.height,
                         width=cfg.data.width, frame_ids=(0,), img_ext=img_ext or None,
                         is_train=False, **method.loader_options())
    loader = BatchLoader(ds, batch_size, shuffle=False, drop_last=False, num_threads=2)
    disps = []
    for batch in tqdm(loader.epoch(0), total=len(loader), disable=not progress, desc="predict",
                      unit="batch"):
        disps.extend(method.predict_batch(variables, batch)["disp"][..., 0])
    return disps


def resize_disparity_to_depth(disp: np.ndarray, shape) -> np.ndarray:
    """Resize a disparity map to the GT size (bilinear) and invert it (Monodepth2's order)."""
    h, w = shape
    d = cv2.resize(np.asarray(disp, np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    return 1.0 / np.maximum(d, 1e-8)


def ground_truth(data_path: str, split_file: str, gt: str = "velodyne",
                 gt_file: str = "") -> List[np.ndarray]:
    """GT depth maps of a split: from an exported .npz, or computed now (velodyne / improved)."""
    if gt_file:
        return gt_export.load_gt_depths(gt_file)
    lines, _ = read_split_file(split_file)
    return gt_export.export_gt_depths(data_path, lines, gt=gt)


def mean_depth_map(data_path: str, split_file: str, shape, max_lines: int = 400) -> np.ndarray:
    """Per-pixel mean of the dense ground truth of (up to `max_lines`) training frames, at
    `shape`: the 'mean training depth map' baseline (pixels never observed get the global mean)."""
    lines, _ = read_split_file(split_file)
    step = max(1, len(lines) // max_lines)
    total = np.zeros(shape, np.float64)
    count = np.zeros(shape, np.float64)
    for line in lines[::step]:
        d = gt_export.improved_depth(data_path, line)
        d = cv2.resize(d, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
        valid = d > 0
        total[valid] += d[valid]
        count[valid] += 1
    out = np.where(count > 0, total / np.maximum(count, 1), 0.0)
    out[count == 0] = out[count > 0].mean() if (count > 0).any() else 1.0
    return out.astype(np.float32)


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


def evaluate_checkpoint(checkpoint: str, data_path: str, split_file: str, *, gt="velodyne",
                        gt_file="", scaling="median", baselines=False, train_split_file="",
                        batch_size=4, img_ext="", progress=True, uncertainty=False,
                        plot_dir="", plot_prefix="sparsification", num_test_samples=0,
                        materials=False, multiframe=False, moving_objects=False) -> Dict:
    """Evaluates a checkpoint on a split; returns {'rows': {name: metrics}, 'table': str}.

    uncertainty: also AUSE / AURG (abs_rel, rmse, a1) of the method's 'uncertainty' map in
    each model row and the table, the averaged curves under 'sparsification', and with
    plot_dir one PNG per metric, <plot_dir>/<plot_prefix>_<metric>.png ('plots');
    materials (synthetic data, with uncertainty): the median-normalised uncertainty on the
    textureless vs textured materials ('materials', `uncertainty_by_material`);
    num_test_samples > 0 overrides the checkpoint's --num_test_samples (VDN);
    multiframe: predict with the previous frame as well (multi-frame methods; frames at a
    sequence start fall back to the single-frame network, counted under 'multiframe'); two
    more rows score the cost volume itself on the two-frame images' fully observed pixels:
    its argmin depth, and the model's depth on the same pixels;
    moving_objects (synthetic data): errors on moving-object pixels vs the static scene and
    the rows of frames with / without moving objects ('moving', `evaluate_moving`).
    """
    if materials and not uncertainty:
        raise ValueError("--materials compares uncertainties: give --uncertainty too")
    cfg, method, variables = load_checkpoint(checkpoint)
    if num_test_samples:
        cfg = replace(cfg, vdn=dict(num_test_samples=num_test_samples))
        method = methods.get(cfg)
    if multiframe and (uncertainty or not getattr(method, "multiframe", False)):
        raise ValueError(f"--multiframe: needs a multi-frame checkpoint ({cfg.loss.method} is "
                         "single-frame) and no --uncertainty")
    gts = ground_truth(data_path, split_file, gt, gt_file)
    mf_info = {}
    if multiframe:
        disps, mf_info = method.predict_split_multiframe(variables, cfg, data_path, split_file,
                                                         batch_size, img_ext, progress)
    elif uncertainty:
        from jaxdepth.training import evaluate_uncertainty as evu

        maps = evu.predict_maps(method, variables, cfg, data_path, split_file,
                                ("disp", "uncertainty"), batch_size, img_ext, progress,
                                load_material=materials,
                                load_depth_gt="improved" if materials else False)
        disps = maps["disp"]
        uncs = [evu.resize_map(u, g.shape) for u, g in zip(maps["uncertainty"], gts)]
    else:
        disps = predict_split(method, variables, cfg, data_path, split_file, batch_size,
                              img_ext, progress)
    if len(disps) != len(gts):
        raise ValueError(f"{len(disps)} predictions but {len(gts)} ground-truth maps "
                         f"({gt_file or split_file})")
    crop = "garg" if gt == "velodyne" else None
    preds = [resize_disparity_to_depth(d, g.shape) for d, g in zip(disps, gts)]
    scalings = ("median", "none") if scaling == "both" else (scaling,)
    rows, spars = {}, {}
    for s in scalings:
        rows[f"model ({s} scaling)"] = evaluate_predictions(gts, preds, crop, s)
        if uncertainty:
            spars[f"{cfg.loss.method} ({s} scaling)"] = sp = evu.sparsification_metrics(
                gts, preds, uncs, crop, s)
            rows[f"model ({s} scaling)"].update(evu.uncertainty_columns(sp))
    if baselines:
        rows["constant depth (median)"] = evaluate_predictions(
            gts, [np.full(g.shape, 10.0, np.float32) for g in gts], crop, "median")
        if train_split_file:
            mean_maps = {}
            preds_mean = []
            for g in gts:
                if g.shape not in mean_maps:
                    mean_maps[g.shape] = mean_depth_map(data_path, train_split_file, g.shape)
                preds_mean.append(mean_maps[g.shape])
            rows["mean training depth (median)"] = evaluate_predictions(gts, preds_mean, crop,
                                                                        "median")
    title = (f"{os.path.basename(split_file)}: {len(gts)} images, {gt} ground truth"
             f"{', Garg crop' if crop else ''}, depth cap 80 m")
    if mf_info:
        from jaxdepth.training import multiframe_eval as mfe

        idx, masked, argmins, frac = mfe.cost_volume_ground_truth(gts, mf_info.pop("cost_volume"))
        if idx:
            s = scalings[0]
            rows[f"cost-volume argmin, observed pixels ({s})"] = evaluate_predictions(
                masked, argmins, crop, s)
            rows[f"model, same pixels ({s})"] = evaluate_predictions(
                masked, [preds[i] for i in idx], crop, s)
            mf_info["observed_fraction"] = frac
    table = format_table(rows, title)
    if mf_info:
        table += "\n" + mfe.describe(mf_info)
    plots = []
    if uncertainty:
        table += "\n" + evu.format_uncertainty_table(rows)
        if plot_dir:
            plots = evu.write_sparsification_plots(spars, plot_dir, plot_prefix)
    moving = {}
    if moving_objects:
        from jaxdepth.training import evaluate_moving as evm

        mats, dense = evm.load_materials(data_path, split_file, cfg.data.height,
                                         cfg.data.width, img_ext)
        pixel_split = evm.moving_pixel_errors(disps, mats, dense)
        frame_rows = {}
        for name, sel in zip(("frames with moving objects", "frames without"),
                             evm.frames_with_moving_objects(mats, dense)):
            idx = np.flatnonzero(sel)
            frame_rows[f"{name} ({scalings[0]})"] = evaluate_predictions(
                [gts[i] for i in idx], [preds[i] for i in idx], crop,
                scalings[0]) if len(idx) else {}
        moving = {"pixels": pixel_split, "frames": frame_rows}
        table += "\n" + evm.format_moving_table(pixel_split, frame_rows)
    by_material = evu.uncertainty_by_material(maps) if uncertainty and materials else {}
    if by_material:
        table += "\n" + evu.format_material_table(by_material)
    extra = {k: float(v) for k, v in rows[next(iter(rows))].items()
             if k.startswith("scale_ratio")}
    return {"rows": rows, "table": table, "scale_ratio": extra, "num_images": len(gts),
            "sparsification": spars, "plots": plots, "materials": by_material,
            "multiframe": mf_info, "moving": moving}


def evaluate_after_training(cfg: Config) -> Dict:
    """The synthetic demo's final table: model vs constant vs mean-depth-map on the held-out
    test sequences, velodyne ground truth (the real protocol, Garg crop)."""
    from jaxdepth.training.datasets import split_file

    test = os.path.join(cfg.data.data_path, "splits", "test_files.txt")
    if not os.path.isfile(test):
        test = split_file(cfg, "test")
    res = evaluate_checkpoint(cfg.run.run_dir, cfg.data.data_path, test, gt="velodyne",
                              scaling="both", baselines=True,
                              train_split_file=split_file(cfg, "train"),
                              img_ext=cfg.data.img_ext, progress=cfg.run.progress)
    print(res["table"])
    sr = res["scale_ratio"]
    if sr:
        print(f"per-image scale ratio median(gt)/median(pred): mean "
              f"{sr.get('scale_ratio_mean', float('nan')):.3f}, median "
              f"{sr.get('scale_ratio_median', float('nan')):.3f}, std / median "
              f"{sr.get('scale_ratio_std', float('nan')):.3f}")
    with open(os.path.join(cfg.run.run_dir, "eval_test.json"), "w") as f:
        json.dump({k: {m: float(v) for m, v in r.items()} for k, r in res["rows"].items()}, f,
                  indent=2)
    return res

