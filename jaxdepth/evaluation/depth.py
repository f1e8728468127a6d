"""Depth evaluation of a checkpoint: the Eigen protocol (as Monodepth2's evaluate_depth.py)
on KITTI raw or on synthetic data in KITTI's layout, with the two trivial baselines the
synthetic demo reports.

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
from jaxdepth import methods
from jaxdepth.config import Config, replace

METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
# Monodepth2's stereo models: training baseline 0.1 vs KITTI's 0.54 m (evaluate_depth.py).
STEREO_SCALE_FACTOR = 5.4


def load_model(path: str):
    """-> (config, method, variables, description) of a jaxdepth run directory / checkpoint
    folder, or of a Monodepth2 weights folder (encoder.pth, depth.pth and optionally
    pose_encoder.pth, pose.pth; or their .npz conversions). `description` says what was loaded
    (the run and its step, or the Monodepth2 files and their training size)."""
    from jaxdepth.models import pretrained

    if pretrained.is_monodepth2_folder(path):
        return _load_monodepth2(path)
    # verified against its integrity record: a damaged checkpoint is a CheckpointError
    state, record = ckpt_lib.load_for_inference(path)
    cfg = Config.from_dict(record["config"])
    method = methods.get(cfg)
    directory, step = ckpt_lib.find_checkpoint(path)
    step = record.get("step", step)
    which = "best" if os.path.basename(directory) == "best" else "step"
    desc = (f"checkpoint {os.path.abspath(path)}: {cfg.loss.method}, {which} {step} "
            f"({directory}), {cfg.data.width}x{cfg.data.height}")
    return cfg, method, {"params": state["params"], "batch_stats": state["batch_stats"]}, desc


def load_checkpoint(path: str):
    """-> (config, method, variables) of a jaxdepth run directory or checkpoint folder, or of a
    Monodepth2 weights folder (`load_model`)."""
    return load_model(path)[:3]


def _load_monodepth2(path: str):
    """`load_model` for a Monodepth2 weights folder: Monodepth2's network (ResNet encoder,
    depth decoder, the separate-ResNet pose network when its weights are there) at the
    training size stored in encoder.pth, with Monodepth2's depth range 0.1 .. 100."""
    from jaxdepth.models.pretrained import load_monodepth2_folder

    info = load_monodepth2_folder(path)
    pose = info["pose_num_layers"]
    cfg = replace(Config(), data=dict(height=info["height"], width=info["width"]),
                  model=dict(num_layers=info["num_layers"], pose_num_layers=pose or 18,
                             scales=info["scales"], pose_source="net" if pose else "gt",
                             min_depth=0.1, max_depth=100.0),
                  loss=dict(method="monodepth2"))
    names = ", ".join(os.path.basename(f) for f in info["files"])
    desc = (f"Monodepth2 weights {os.path.abspath(path)} ({names}): ResNet-"
            f"{info['num_layers']}, {info['width']}x{info['height']}"
            f"{', trained with stereo' if info['use_stereo'] else ''}")
    return cfg, methods.get(cfg), info["variables"], desc


def post_process_disparity(disp: np.ndarray, disp_flipped: np.ndarray) -> np.ndarray:
    """Monodepth(v1)'s flip post-processing, as Monodepth2's `batch_post_process_disparity`.

    disp: (N, H, W) prediction on the images; disp_flipped: (N, H, W) prediction on the
    mirrored images, mirrored back. The left 5 % of columns take `disp_flipped`, the right
    5 % `disp`, with linear ramps over the next 5 % to the mean of the two, which fills the
    middle: each side's border is where that view's prediction sees no left-camera context."""
    w = disp.shape[-1]
    x = np.linspace(0.0, 1.0, w)
    left = 1.0 - np.clip(20.0 * (x - 0.05), 0.0, 1.0)    # weight of disp_flipped at the left
    right = left[::-1]                                     # weight of disp at the right
    mean = 0.5 * (disp + disp_flipped)
    return right * disp + left * disp_flipped + (1.0 - left - right) * mean


def supports_post_process(method) -> bool:
    """Flip post-processing needs a prediction from the image alone (a method that reads
    K or superpixels from the batch would need them mirrored too)."""
    return type(method).predict_batch is methods.Method.predict_batch


def predict_split(method, variables, cfg: Config, data_path: str, split_file: str,
                  batch_size: int = 4, img_ext: str = "", progress: bool = True,
                  post_process: bool = False, num_threads: int = 2):
    """Scaled disparity (H, W) at the training resolution for every line of a split;
    post_process: Monodepth2's flip-and-average (`post_process_disparity`)."""
    from tqdm.auto import tqdm

    if post_process and not supports_post_process(method):
        raise ValueError(f"--post_process: not available for --method={cfg.loss.method} (its "
                         "prediction reads more of the batch than the image)")
    ds = KITTIRawDataset(data_path, split_file=split_file, height=cfg.data.height,
                         width=cfg.data.width, frame_ids=(0,), img_ext=img_ext or None,
                         is_train=False, **method.loader_options())
    loader = BatchLoader(ds, batch_size, shuffle=False, drop_last=False,
                         num_threads=num_threads)
    disps = []
    for batch in tqdm(loader.epoch(0), total=len(loader), disable=not progress, desc="predict",
                      unit="batch"):
        if post_process:
            images = np.asarray(batch.images[:, 0])
            both = method.predict(variables, np.concatenate([images, images[:, :, ::-1]]))
            d = both["disp"][..., 0]
            n = len(images)
            disps.extend(post_process_disparity(d[:n], d[n:, :, ::-1]).astype(np.float32))
        else:
            disps.extend(method.predict_batch(variables, batch)["disp"][..., 0])
    return disps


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


def resize_disparity_to_depth(disp: np.ndarray, shape) -> np.ndarray:
    """Resize a disparity map to the GT size (bilinear) and invert it (Monodepth2's order)."""
    h, w = shape
    d = cv2.resize(np.asarray(disp, np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    return 1.0 / np.maximum(d, 1e-8)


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
                        materials=False, multiframe=False, moving_objects=False,
                        post_process=False, pred_depth_scale_factor=1.0, ext_disp="",
                        ext_disp_indices="", save_pred_disps="", num_threads=2) -> Dict:
    """Evaluates a checkpoint on a split; returns {'rows': {name: metrics}, 'table': str}.

    checkpoint: a jaxdepth run / checkpoint folder or a Monodepth2 weights folder
    (`load_model`); may be "" with ext_disp;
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
    the rows of frames with / without moving objects ('moving', `evaluate_moving`);
    post_process: Monodepth2's flip-and-average of the model's disparity;
    pred_depth_scale_factor: depths are multiplied by it before any median scaling (5.4 for
    Monodepth2's stereo models);
    ext_disp: an (N, H, W) .npy of disparities (Monodepth2's --ext_disp_to_eval layout)
    evaluated by the same protocol, as 'ext_disp (<scaling> scaling)' rows beside the model's
    (or alone without a checkpoint); ext_disp_indices: a .npy of indices selecting its maps
    (Monodepth2's eigen_to_benchmark_ids.npy);
    save_pred_disps: write the model's (N, H, W) disparities at its resolution there
    (Monodepth2's disps_<split>_split.npy), or the external ones without a model.
    """
    if materials and not uncertainty:
        raise ValueError("--materials compares uncertainties: give --uncertainty too")
    if not checkpoint and not ext_disp:
        raise ValueError("give a model (--checkpoint / --load_weights_folder) or "
                         "--ext_disp_to_eval FILE.npy")
    if not checkpoint and (uncertainty or multiframe or moving_objects or post_process):
        raise ValueError("--uncertainty, --multiframe, --moving_objects and --post_process "
                         "need a model (--checkpoint / --load_weights_folder)")
    if ext_disp_indices and not ext_disp:
        raise ValueError("--eval_eigen_to_benchmark selects maps of --ext_disp_to_eval: give "
                         "the file (a model is evaluated on --eval_split eigen_benchmark "
                         "directly)")
    ext = None
    if ext_disp:
        ext = load_disparities(ext_disp)
        ext_desc = f"disparities {os.path.abspath(ext_disp)} {tuple(ext.shape)}"
        if ext_disp_indices:
            ids = np.load(ext_disp_indices, allow_pickle=False)
            if ids.ndim != 1 or ids.dtype.kind not in "iu" or (len(ids) and (
                    ids.min() < 0 or ids.max() >= len(ext))):
                raise ValueError(f"{ext_disp_indices}: expected indices into the {len(ext)} "
                                 f"maps of {ext_disp}")
            ext = ext[ids]
            ext_desc += f", maps {os.path.basename(ext_disp_indices)} ({len(ext)})"
    described = []
    if checkpoint:
        cfg, method, variables, desc = load_model(checkpoint)
        described.append(desc)
        if num_test_samples:
            cfg = replace(cfg, vdn=dict(num_test_samples=num_test_samples))
            method = methods.get(cfg)
    if ext is not None:
        described.append(ext_desc)
    if multiframe and (uncertainty or not getattr(method, "multiframe", False)):
        raise ValueError(f"--multiframe: needs a multi-frame checkpoint ({cfg.loss.method} is "
                         "single-frame) and no --uncertainty")
    if post_process and (uncertainty or multiframe or not supports_post_process(method)):
        raise ValueError(f"--post_process: flips the single-image prediction; not with "
                         f"--uncertainty / --multiframe, nor for --method={cfg.loss.method}")
    gts = ground_truth(data_path, split_file, gt, gt_file)
    mf_info, disps = {}, None
    if not checkpoint:                 # --ext_disp_to_eval alone: nothing to predict
        disps = None
    elif multiframe:
        disps, mf_info = method.predict_split_multiframe(variables, cfg, data_path, split_file,
                                                         batch_size, img_ext, progress)
    elif uncertainty:
        from jaxdepth.evaluation import uncertainty as evu

        maps = evu.predict_maps(method, variables, cfg, data_path, split_file,
                                ("disp", "uncertainty"), batch_size, img_ext, progress,
                                load_material=materials,
                                load_depth_gt="improved" if materials else False)
        disps = maps["disp"]
        uncs = [evu.resize_map(u, g.shape) for u, g in zip(maps["uncertainty"], gts)]
    else:
        disps = predict_split(method, variables, cfg, data_path, split_file, batch_size,
                              img_ext, progress, post_process=post_process,
                              num_threads=num_threads)
    for what, maps_, where in (("predictions", disps, gt_file or split_file),
                               ("external disparities", ext, ext_disp)):
        if maps_ is not None and len(maps_) != len(gts):
            hint = (" (eigen-split disparities for eigen_benchmark: --eval_eigen_to_benchmark)"
                    if what.startswith("external") and len(maps_) == 697 and len(gts) == 652
                    else "")
            raise ValueError(f"{where}: {len(maps_)} {what} but {len(gts)} ground-truth maps "
                             f"({gt_file or split_file}){hint}")
    if save_pred_disps:
        save_disparities(save_pred_disps, disps if disps is not None else ext)
    crop = "garg" if gt == "velodyne" else None
    factor = float(pred_depth_scale_factor)
    if disps is not None:
        preds = [factor * resize_disparity_to_depth(d, g.shape) for d, g in zip(disps, gts)]
    ext_preds = None if ext is None else [factor * resize_disparity_to_depth(d, g.shape)
                                          for d, g in zip(ext, gts)]
    scalings = ("median", "none") if scaling == "both" else (scaling,)
    rows, spars = {}, {}
    for s in scalings:
        if disps is not None:
            rows[f"model ({s} scaling)"] = evaluate_predictions(gts, preds, crop, s)
        if uncertainty:
            spars[f"{cfg.loss.method} ({s} scaling)"] = sp = evu.sparsification_metrics(
                gts, preds, uncs, crop, s)
            rows[f"model ({s} scaling)"].update(evu.uncertainty_columns(sp))
        if ext_preds is not None:
            rows[f"ext_disp ({s} scaling)"] = evaluate_predictions(gts, ext_preds, crop, s)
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
    protocol = []
    if post_process:
        protocol.append("model flip post-processed")
    if factor != 1.0:
        protocol.append(f"depth x {factor:g}")
    title = "\n".join(f"evaluated: {d}" for d in described) + "\n"
    title += (f"{os.path.basename(split_file)}: {len(gts)} images, {gt} ground truth"
              f"{' ' + os.path.abspath(gt_file) if gt_file else ''}"
              f"{', Garg crop' if crop else ''}, depth cap 80 m"
              f"{''.join(', ' + p for p in protocol)}")
    if mf_info:
        from jaxdepth.evaluation import multiframe as mfe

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
        from jaxdepth.evaluation import moving as evm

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


def benchmark_predictions(checkpoint: str, data_path: str, split_file: str, out_dir: str, *,
                          ext_disp="", save_pred_disps="", post_process=False, batch_size=4,
                          img_ext="", num_threads=2, progress=True) -> Dict:
    """Monodepth2's --eval_split benchmark: no ground truth, so the disparities of the model
    (or of `ext_disp`) are written as KITTI benchmark PNGs into `out_dir`
    (`write_benchmark_predictions`) and not scored. Returns {'pngs', 'description'}."""
    if ext_disp:
        disps = list(load_disparities(ext_disp))
        desc = f"disparities {os.path.abspath(ext_disp)}"
    elif checkpoint:
        cfg, method, variables, desc = load_model(checkpoint)
        disps = predict_split(method, variables, cfg, data_path, split_file, batch_size,
                              img_ext, progress, post_process=post_process,
                              num_threads=num_threads)
    else:
        raise ValueError("give a model (--checkpoint / --load_weights_folder) or "
                         "--ext_disp_to_eval FILE.npy")
    if save_pred_disps:
        save_disparities(save_pred_disps, disps)
    return {"pngs": write_benchmark_predictions(disps, out_dir), "description": desc}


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

