"""Depth evaluation of a checkpoint: the Eigen protocol (as Monodepth2's evaluate_depth.py,
`evaluation.protocol`) on KITTI raw or on synthetic data in KITTI's layout, for a model and /
or saved disparities, with the sections asked for beside the depth rows: the two trivial
baselines the synthetic demo reports, uncertainty (AUSE / AURG, plots, by material), moving
objects, and the cost-volume rows of a multi-frame model.

`evaluate_checkpoint` combines small builders (`depth_rows`, `baseline_rows`,
`uncertainty_columns`, `moving.evaluate_moving`, `multiframe.cost_volume_rows`, ...) from what
a `DepthEvaluation` asks for.
"""
from __future__ import annotations

import dataclasses
import json
import os
from typing import Dict, List, Optional

import cv2
import numpy as np

from jaxdepth import methods
from jaxdepth.config import Config, ConfigError, replace
from jaxdepth.data import gt_export
from jaxdepth.data.splits import read_split_file
from jaxdepth.evaluation import moving as evm
from jaxdepth.evaluation import multiframe as mfe
from jaxdepth.evaluation import uncertainty as evu
from jaxdepth.evaluation.model import load_model, with_point_estimate
from jaxdepth.evaluation.predict import predict_maps, predict_split, supports_post_process
from jaxdepth.evaluation.protocol import (evaluate_predictions, format_table,
                                          resize_disparity_to_depth, zoomed_ground_truth)
from jaxdepth.training.datasets import split_file as training_split_file

# Monodepth2's stereo models: training baseline 0.1 vs KITTI's 0.54 m (evaluate_depth.py).
STEREO_SCALE_FACTOR = 5.4


@dataclasses.dataclass(frozen=True)
class DepthEvaluation:
    """What `evaluate_checkpoint` (and `benchmark_predictions`) evaluates, and how.

    checkpoint: a jaxdepth run / checkpoint folder or a Monodepth2 weights folder
    (`model.load_model`); may be "" with ext_disp.
    gt, gt_file: ground truth ('velodyne': the Garg crop; 'improved') computed now, or read
    from an exported .npz; scaling: 'median', 'none' or 'both' (a row per scaling);
    pred_depth_scale_factor: depths are multiplied by it before any median scaling (5.4 for
    Monodepth2's stereo models); post_process: Monodepth2's flip-and-average of the model's
    disparity; num_test_samples > 0 overrides the checkpoint's --num_test_samples (VDN), and
    a point_estimate its --point_estimate (VDN: mode, median, location).
    ext_disp: an (N, H, W) .npy of disparities (Monodepth2's --ext_disp_to_eval layout)
    evaluated by the same protocol, as 'ext_disp (<scaling> scaling)' rows beside the model's
    (or alone without a checkpoint); ext_disp_indices: a .npy of indices selecting its maps
    (Monodepth2's eigen_to_benchmark_ids.npy).
    save_pred_disps: write the model's (N, H, W) disparities at its resolution there
    (Monodepth2's disps_<split>_split.npy), or the external ones without a model.
    Sections:
    baselines: a constant-depth row, and with train_split_file the mean training depth map;
    uncertainty: AUSE / AURG (abs_rel, rmse, a1) of the method's 'uncertainty' map in each
    model row and the table, the averaged curves under 'sparsification', and with plot_dir
    one PNG per metric, <plot_dir>/<plot_prefix>_<metric>.png ('plots');
    materials (synthetic data, with uncertainty): the median-normalised uncertainty on the
    textureless vs textured materials ('materials', `uncertainty.uncertainty_by_material`);
    multiframe: predict with the previous frame as well (a method with `predict_multi`;
    frames at a sequence start fall back to the single-frame network, counted under
    'multiframe'), and two rows that score the cost volume itself on the two-frame images'
    fully observed pixels: its argmin depth, and the model's depth on the same pixels;
    moving_objects (synthetic data): errors on moving-object pixels vs the static scene and
    the rows of frames with / without moving objects ('moving', `moving.evaluate_moving`).
    zoom < 1: the model sees every test image centre-cropped to that fraction of each axis
    and resized back (`predict.zoomed_batch`, the training's zoom augmentation) and is scored
    on the same window of the ground truth (`protocol.zoomed_ground_truth`): a model that
    reads its scale off the image content predicts the magnified scene nearer.
    """
    checkpoint: str = ""
    data_path: str = ""
    split_file: str = ""
    gt: str = "velodyne"
    gt_file: str = ""
    scaling: str = "median"
    pred_depth_scale_factor: float = 1.0
    post_process: bool = False
    num_test_samples: int = 0
    point_estimate: str = ""
    ext_disp: str = ""
    ext_disp_indices: str = ""
    save_pred_disps: str = ""
    baselines: bool = False
    train_split_file: str = ""
    uncertainty: bool = False
    plot_dir: str = ""
    plot_prefix: str = "sparsification"
    materials: bool = False
    multiframe: bool = False
    moving_objects: bool = False
    batch_size: int = 4
    img_ext: str = ""
    num_threads: int = 2
    progress: bool = True
    zoom: float = 1.0


# ----------------------------------------------------------------------------- files

def load_disparities(path: str) -> np.ndarray:
    """Disparities saved by Monodepth2's evaluate_depth.py --save_pred_disps (or by
    bin/evaluate.py --save_pred_disps): (N, H, W) float scaled disparity, one map per split
    line, in split order. Read without unpickling."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"--ext_disp_to_eval={path}: no such file")
    try:
        disps = np.load(path, allow_pickle=False)
    except ValueError as err:
        raise ValueError(f"--ext_disp_to_eval={path}: not a plain numeric .npy ({err})") from None
    if not isinstance(disps, np.ndarray) or disps.ndim != 3 or disps.dtype.kind not in "fiu":
        raise ValueError(f"--ext_disp_to_eval={path}: expected an (N, H, W) array of "
                         f"disparities, got {getattr(disps, 'shape', type(disps).__name__)}")
    if not np.all(np.isfinite(disps)):
        raise ValueError(f"--ext_disp_to_eval={path}: holds NaN or Inf disparities")
    return disps.astype(np.float32)


def external_disparities(path: str, indices: str = ""):
    """(maps, description) of `load_disparities(path)`, the maps selected by the index file
    `indices` when given (Monodepth2's eigen_to_benchmark_ids.npy)."""
    ext = load_disparities(path)
    desc = f"disparities {os.path.abspath(path)} {tuple(ext.shape)}"
    if indices:
        ids = np.load(indices, allow_pickle=False)
        if ids.ndim != 1 or ids.dtype.kind not in "iu" or (len(ids) and (
                ids.min() < 0 or ids.max() >= len(ext))):
            raise ValueError(f"{indices}: expected indices into the {len(ext)} maps of {path}")
        ext = ext[ids]
        desc += f", maps {os.path.basename(indices)} ({len(ext)})"
    return ext, desc


def save_disparities(path: str, disps) -> str:
    """Writes (N, H, W) float32 disparities in Monodepth2's --save_pred_disps layout."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    np.save(path, np.stack([np.asarray(d, np.float32) for d in disps]))
    return path


def write_benchmark_predictions(disps, out_dir: str) -> List[str]:
    """Monodepth2's --eval_split benchmark output: each disparity resized to 1216x352,
    depth = 5.4 / disparity (its stereo scale, whatever the model), clipped to [0, 80] m,
    as uint16 PNGs of metres * 256 named 0000000000.png, ... in split order."""
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for i, d in enumerate(disps):
        d = cv2.resize(np.asarray(d, np.float32), (1216, 352))
        depth = np.clip(STEREO_SCALE_FACTOR / np.maximum(d, 1e-8), 0, 80)
        paths.append(os.path.join(out_dir, f"{i:010d}.png"))
        cv2.imwrite(paths[-1], np.uint16(depth * 256))
    return paths


def ground_truth(data_path: str, split_file: str, gt: str = "velodyne",
                 gt_file: str = "") -> List[np.ndarray]:
    """GT depth maps of a split: from an exported .npz, or computed now (velodyne / improved)."""
    lines, _ = read_split_file(split_file)
    if gt_file:
        depths = gt_export.load_gt_depths(gt_file)
        gt_export.check_gt_maps(depths, lines, gt_file)   # names the file and split line
        return depths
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


# ----------------------------------------------------------------------------- builders

def depth_rows(gts, sources: Dict[str, Optional[list]], crop: Optional[str], scalings):
    """'<source> (<scaling> scaling)' -> metrics, per scaling for every source with depths
    (sources: name -> depths at the GT size, or None)."""
    rows = {}
    for s in scalings:
        for name, preds in sources.items():
            if preds is not None:
                rows[f"{name} ({s} scaling)"] = evaluate_predictions(gts, preds, crop, s)
    return rows


def uncertainty_columns(gts, preds, uncertainties, crop, scalings, method_name: str):
    """(columns, curves): per scaling the AUSE / AURG columns of the model row
    'model (<scaling> scaling)', and the sparsification curves under
    '<method_name> (<scaling> scaling)' (`uncertainty.sparsification_metrics`)."""
    columns, curves = {}, {}
    for s in scalings:
        curves[f"{method_name} ({s} scaling)"] = sp = evu.sparsification_metrics(
            gts, preds, uncertainties, crop, s)
        columns[f"model ({s} scaling)"] = evu.uncertainty_columns(sp)
    return columns, curves


def baseline_rows(gts, crop: Optional[str], data_path: str, train_split_file: str = ""):
    """The trivial predictors, median-scaled: a constant depth, and with a training split
    its mean dense depth map (`mean_depth_map`, one per GT size)."""
    rows = {"constant depth (median)": evaluate_predictions(
        gts, [np.full(g.shape, 10.0, np.float32) for g in gts], crop, "median")}
    if train_split_file:
        mean_maps = {}
        preds_mean = []
        for g in gts:
            if g.shape not in mean_maps:
                mean_maps[g.shape] = mean_depth_map(data_path, train_split_file, g.shape)
            preds_mean.append(mean_maps[g.shape])
        rows["mean training depth (median)"] = evaluate_predictions(gts, preds_mean, crop,
                                                                    "median")
    return rows


def table_title(described: List[str], req: DepthEvaluation, num_images: int, crop) -> str:
    """The table's head: what was evaluated, on which split and ground truth, by which
    protocol."""
    protocol = []
    if req.post_process:
        protocol.append("model flip post-processed")
    factor = float(req.pred_depth_scale_factor)
    if factor != 1.0:
        protocol.append(f"depth x {factor:g}")
    if req.zoom < 1.0:
        protocol.append(f"images zoomed: the centre {req.zoom:g} of each axis resized back, "
                        "scored on that window of the ground truth")
    head = "\n".join(f"evaluated: {d}" for d in described) + "\n"
    return head + (f"{os.path.basename(req.split_file)}: {num_images} images, {req.gt} ground "
                   f"truth{' ' + os.path.abspath(req.gt_file) if req.gt_file else ''}"
                   f"{', Garg crop' if crop else ''}, depth cap 80 m"
                   f"{''.join(', ' + p for p in protocol)}")


# ----------------------------------------------------------------------------- entry points

def _check_request(req: DepthEvaluation) -> None:
    """The combinations that cannot be evaluated, before anything is read."""
    if req.materials and not req.uncertainty:
        raise ValueError("--materials compares uncertainties: give --uncertainty too")
    if not req.checkpoint and not req.ext_disp:
        raise ValueError("give a model (--checkpoint / --load_weights_folder) or "
                         "--ext_disp_to_eval FILE.npy")
    if not req.checkpoint and (req.uncertainty or req.multiframe or req.moving_objects
                               or req.post_process):
        raise ValueError("--uncertainty, --multiframe, --moving_objects and --post_process "
                         "need a model (--checkpoint / --load_weights_folder)")
    if not 0.0 < req.zoom <= 1.0:
        raise ValueError(f"--test_zoom={req.zoom:g}: the kept fraction of each image axis, "
                         "in (0, 1]")
    if req.zoom < 1.0 and (not req.checkpoint or req.ext_disp or req.multiframe
                           or req.moving_objects or req.baselines):
        raise ValueError("--test_zoom zooms the images a model sees: give --checkpoint, and not "
                         "--ext_disp_to_eval, --multiframe, --moving_objects or --baselines")
    if req.ext_disp_indices and not req.ext_disp:
        raise ValueError("--eval_eigen_to_benchmark selects maps of --ext_disp_to_eval: give "
                         "the file (a model is evaluated on --eval_split eigen_benchmark "
                         "directly)")


def _check_method(req: DepthEvaluation, cfg: Config, method) -> None:
    """The requests the loaded method cannot serve."""
    if req.multiframe and (req.uncertainty or not hasattr(method, "predict_multi")):
        raise ConfigError(f"--multiframe: needs a multi-frame checkpoint ({cfg.loss.method} "
                          "is single-frame) and no --uncertainty")
    if req.post_process and (req.uncertainty or req.multiframe
                             or not supports_post_process(method)):
        raise ValueError(f"--post_process: flips the single-image prediction; not with "
                         f"--uncertainty / --multiframe, nor for --method={cfg.loss.method}")


def _predict(req: DepthEvaluation, cfg: Config, method, variables):
    """(disparities, maps, multi-frame record) of the model on the split: the multi-frame
    path, the maps with the uncertainty (and materials), or the disparities alone."""
    args = (method, variables, cfg, req.data_path, req.split_file)
    if req.multiframe:
        disps, info = mfe.predict_split_multiframe(*args, req.batch_size, req.img_ext,
                                                   req.progress)
        return disps, {}, info
    if req.uncertainty:
        maps = predict_maps(*args, required=("disp", "uncertainty"), batch_size=req.batch_size,
                            img_ext=req.img_ext, progress=req.progress,
                            num_threads=req.num_threads, load_material=req.materials,
                            load_depth_gt="improved" if req.materials else False,
                            zoom=req.zoom)
        return maps["disp"], maps, {}
    disps = predict_split(*args, req.batch_size, req.img_ext, req.progress,
                          post_process=req.post_process, num_threads=req.num_threads,
                          zoom=req.zoom)
    return disps, {}, {}


def _check_counts(req: DepthEvaluation, gts, disps, ext) -> None:
    """One map per ground-truth map, from the model and from the disparity file."""
    for what, maps, where in (("predictions", disps, req.gt_file or req.split_file),
                              ("external disparities", ext, req.ext_disp)):
        if maps is not None and len(maps) != len(gts):
            hint = (" (eigen-split disparities for eigen_benchmark: --eval_eigen_to_benchmark)"
                    if what.startswith("external") and len(maps) == 697 and len(gts) == 652
                    else "")
            raise ValueError(f"{where}: {len(maps)} {what} but {len(gts)} ground-truth maps "
                             f"({req.gt_file or req.split_file}){hint}")


def _depths(disps, gts, factor: float):
    """The disparities as depths at the GT sizes, times `factor` (None for None)."""
    if disps is None:
        return None
    return [float(factor) * resize_disparity_to_depth(d, g.shape) for d, g in zip(disps, gts)]


def evaluate_checkpoint(req: DepthEvaluation) -> Dict:
    """Evaluates a model and / or saved disparities on a split (`DepthEvaluation`).

    Returns {'rows': {name: metrics}, 'table': str, 'scale_ratio', 'num_images',
    'sparsification', 'plots', 'materials', 'multiframe', 'moving'} (the last five empty
    when their section was not asked for)."""
    _check_request(req)
    ext = None
    if req.ext_disp:
        ext, ext_desc = external_disparities(req.ext_disp, req.ext_disp_indices)
    described, disps, maps, mf_info = [], None, {}, {}
    if req.checkpoint:
        cfg, method, variables, desc = load_model(req.checkpoint)
        if req.num_test_samples:
            cfg = replace(cfg, vdn=dict(num_test_samples=req.num_test_samples))
            method = methods.get(cfg)
        if req.point_estimate:
            cfg, method = with_point_estimate(cfg, req.point_estimate)
            desc += f", depth: the posterior's {req.point_estimate}"
        described.append(desc)
    if ext is not None:
        described.append(ext_desc)
    if req.checkpoint:
        _check_method(req, cfg, method)
    gts = ground_truth(req.data_path, req.split_file, req.gt, req.gt_file)
    if req.checkpoint:
        disps, maps, mf_info = _predict(req, cfg, method, variables)
    _check_counts(req, gts, disps, ext)
    if req.save_pred_disps:
        save_disparities(req.save_pred_disps, disps if disps is not None else ext)

    named_crop = crop = "garg" if req.gt == "velodyne" else None
    if req.zoom < 1.0:  # the crop goes into the ground truth's zoomed window
        gts = [zoomed_ground_truth(g, req.zoom, (cfg.data.height, cfg.data.width), crop)
               for g in gts]
        crop = None
    preds, ext_preds = (_depths(d, gts, req.pred_depth_scale_factor) for d in (disps, ext))
    scalings = ("median", "none") if req.scaling == "both" else (req.scaling,)
    rows = depth_rows(gts, {"model": preds, "ext_disp": ext_preds}, crop, scalings)
    spars = {}
    if req.uncertainty:
        uncs = [evu.resize_map(u, g.shape) for u, g in zip(maps["uncertainty"], gts)]
        columns, spars = uncertainty_columns(gts, preds, uncs, crop, scalings, cfg.loss.method)
        for name, cols in columns.items():
            rows[name].update(cols)
    if req.baselines:
        rows.update(baseline_rows(gts, crop, req.data_path, req.train_split_file))
    if mf_info:
        cv_rows, mf_info = mfe.cost_volume_rows(gts, preds, mf_info, crop, scalings[0])
        rows.update(cv_rows)

    sections = [format_table(rows, table_title(described, req, len(gts), named_crop))]
    if mf_info:
        sections.append(mfe.describe(mf_info))
    plots = []
    if req.uncertainty:
        sections.append(evu.format_uncertainty_table(rows))
        if req.plot_dir:
            plots = evu.write_sparsification_plots(spars, req.plot_dir, req.plot_prefix)
    moving = {}
    if req.moving_objects:
        mats, dense = evm.load_materials(req.data_path, req.split_file,
                                         (cfg.data.height, cfg.data.width), req.img_ext)
        moving = evm.evaluate_moving(disps, preds, gts, crop, scalings[0], mats, dense)
        sections.append(evm.format_moving_table(moving["pixels"], moving["frames"]))
    by_material = evu.uncertainty_by_material(maps) if req.uncertainty and req.materials else {}
    if by_material:
        sections.append(evu.format_material_table(by_material))
    extra = {k: float(v) for k, v in rows[next(iter(rows))].items()
             if k.startswith("scale_ratio")}
    return {"rows": rows, "table": "\n".join(sections), "scale_ratio": extra,
            "num_images": len(gts), "sparsification": spars, "plots": plots,
            "materials": by_material, "multiframe": mf_info, "moving": moving}


def benchmark_predictions(req: DepthEvaluation, out_dir: str) -> Dict:
    """Monodepth2's --eval_split benchmark: no ground truth, so the disparities of the model
    (or of `req.ext_disp`) are written as KITTI benchmark PNGs into `out_dir`
    (`write_benchmark_predictions`) and not scored. Returns {'pngs', 'description'}."""
    if req.ext_disp:
        disps = list(load_disparities(req.ext_disp))
        desc = f"disparities {os.path.abspath(req.ext_disp)}"
    elif req.checkpoint:
        cfg, method, variables, desc = load_model(req.checkpoint)
        disps = predict_split(method, variables, cfg, req.data_path, req.split_file,
                              req.batch_size, req.img_ext, req.progress,
                              post_process=req.post_process, num_threads=req.num_threads)
    else:
        raise ValueError("give a model (--checkpoint / --load_weights_folder) or "
                         "--ext_disp_to_eval FILE.npy")
    if req.save_pred_disps:
        save_disparities(req.save_pred_disps, disps)
    return {"pngs": write_benchmark_predictions(disps, out_dir), "description": desc}


def evaluate_after_training(cfg: Config) -> Dict:
    """The synthetic demo's final table: model vs constant vs mean-depth-map on the held-out
    test sequences, velodyne ground truth (the real protocol, Garg crop)."""
    test = os.path.join(cfg.data.data_path, "splits", "test_files.txt")
    if not os.path.isfile(test):
        test = training_split_file(cfg, "test")
    res = evaluate_checkpoint(DepthEvaluation(
        checkpoint=cfg.run.run_dir, data_path=cfg.data.data_path, split_file=test,
        gt="velodyne", scaling="both", baselines=True,
        train_split_file=training_split_file(cfg, "train"), img_ext=cfg.data.img_ext,
        progress=cfg.run.progress))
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
