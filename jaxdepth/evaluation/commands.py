"""The command lines: each bin/ script that runs a model parses its flags (`jaxdepth.config`)
and calls one function here, which checks the output paths before the long work, runs it,
prints what a user reads and writes the files. (Imported by the scripts after parsing, so
that `--help` stays quick and lists the script's own flags, not orbax's.) The two mesh
commands are in `recon_commands`: trimesh, scipy.stats and the reconstruction module are
imported by them only, not by every training or evaluation command line."""
from __future__ import annotations

import json
import os
from typing import Sequence

from jaxdepth.config import Config, ConfigError, require_writable
from jaxdepth.config.evaluation import (EvaluateFlags, EvaluatePoseFlags, InferFlags,
                                        PlaneSweepFlags, ProbePosteriorFlags)
from jaxdepth.data.io import atomic_open
from jaxdepth.data.splits import EIGEN_TO_BENCHMARK_IDS, shipped_split_file, splits_dir
from jaxdepth.evaluation import multiframe as mfe
from jaxdepth.evaluation.depth import (DepthEvaluation, benchmark_predictions,
                                       evaluate_after_training, evaluate_checkpoint,
                                       ground_truth)
from jaxdepth.evaluation.infer import infer as infer_images, list_images
from jaxdepth.evaluation.pose import evaluate_pose_checkpoint
from jaxdepth.evaluation.posterior import format_probe, probe_checkpoint
from jaxdepth.evaluation.protocol import evaluate_predictions, format_table
from jaxdepth.training import loop


def _write_json(path: str, obj) -> None:
    # temp file + rename: an interrupted write never leaves a truncated JSON behind
    with atomic_open(path) as fh:
        fh.write(json.dumps(obj, indent=2))


def train(cfg: Config, flags_text: str) -> None:
    """bin/train.py: trains (`training.loop.train`), says where the run is, and with
    --evaluate_after prints the Eigen-protocol table of the test split."""
    summary = loop.train(cfg, flags_text=flags_text)
    print(f"finished at step {summary['step']}; run directory: {summary['run_dir']}")
    if cfg.run.evaluate_after:
        evaluate_after_training(cfg)


def evaluate(opts: EvaluateFlags) -> None:
    """bin/evaluate.py, its flags folded (`config.evaluation.fold_monodepth2`): the table (or
    for --eval_split benchmark the benchmark PNGs), --output JSON (and <output>_moving.json /
    _materials.json), --save_pred_disps, the sparsification PNGs."""
    stem = os.path.splitext(opts.output)[0]
    plot_dir = os.path.dirname(os.path.abspath(opts.output)) if opts.output else opts.checkpoint
    # Before the long work: a read-only output folder fails now, not after the evaluation.
    require_writable("output", opts.output)
    if opts.uncertainty and not opts.output:
        require_writable("checkpoint", plot_dir, is_dir=True)
    save_disps = ""
    if opts.save_pred_disps:
        save_disps = os.path.join(opts.out_dir, f"disps_{opts.split_name}_split.npy")
        require_writable("eval_out_dir" if opts.eval_out_dir else "save_pred_disps", save_disps)
    req = DepthEvaluation(
        checkpoint=opts.checkpoint, data_path=opts.data_path,
        split_file=opts.split_file or str(shipped_split_file(opts.split)), gt=opts.gt,
        gt_file=opts.gt_depths, scaling=opts.scaling,
        pred_depth_scale_factor=opts.pred_depth_scale_factor, post_process=opts.post_process,
        num_test_samples=opts.num_test_samples, point_estimate=opts.point_estimate,
        ext_disp=opts.ext_disp_to_eval,
        ext_disp_indices=str(splits_dir() / EIGEN_TO_BENCHMARK_IDS)
        if opts.eval_eigen_to_benchmark else "", save_pred_disps=save_disps,
        baselines=opts.baselines, train_split_file=opts.train_split_file,
        uncertainty=opts.uncertainty, plot_dir=plot_dir,
        plot_prefix=os.path.basename(stem) + "_sparsification" if stem else "sparsification",
        materials=opts.materials, multiframe=opts.multiframe,
        moving_objects=opts.moving_objects, batch_size=opts.batch_size, img_ext=opts.img_ext,
        num_threads=opts.num_workers, zoom=opts.test_zoom)
    if opts.split == "benchmark" and not opts.split_file:
        out = os.path.join(opts.out_dir, "benchmark_predictions")
        require_writable("eval_out_dir", out, is_dir=True)
        res = benchmark_predictions(req, out)
        print(f"evaluated: {res['description']}")
        if save_disps:
            print(f"wrote {save_disps}")
        print(f"wrote {len(res['pngs'])} benchmark predictions (depth = 5.4 / disparity at "
              f"1216x352, as Monodepth2) to {out}; the KITTI benchmark has no public ground "
              "truth, so nothing is scored")
        return
    res = evaluate_checkpoint(req)
    print(res["table"])
    if save_disps:
        print(f"wrote {save_disps}")
    if opts.output:
        _write_json(opts.output, {k: {m: float(v) for m, v in r.items()}
                                  for k, r in res["rows"].items()})
        if res["moving"]:
            _write_json(stem + "_moving.json", res["moving"])
        if res["materials"]:
            _write_json(stem + "_materials.json", res["materials"])
    for path in res["plots"]:
        print(f"wrote {path}")


def evaluate_pose(opts: EvaluatePoseFlags) -> None:
    """bin/evaluate_pose.py: the ATE table (and --output JSON)."""
    require_writable("output", opts.output)   # before the long work
    res = evaluate_pose_checkpoint(
        opts.checkpoint, opts.data_path, sequences=opts.sequences, split_file=opts.split_file,
        batch_size=opts.batch_size, img_ext=opts.img_ext, output=opts.output)
    print(res["table"])


def infer(opts: InferFlags, inputs: Sequence[str]) -> None:
    """bin/infer.py: depth (and uncertainty) files for the images named by `inputs` (one
    image or folder, or a PREVIOUS TARGET frame pair), beside them or in --output_dir."""
    target = inputs[-1]
    paths = sum((list_images(p, log=print) for p in inputs), [])
    out = opts.output_dir or (target if os.path.isdir(target) else os.path.dirname(target))
    require_writable("output_dir", out or ".", is_dir=True)   # before loading the model
    written = infer_images(paths, opts.checkpoint, out or ".",
                           point_estimate=opts.point_estimate)
    print(f"wrote {len(written)} files to {out or '.'}")


def probe_posterior(opts: ProbePosteriorFlags) -> None:
    """bin/probe_posterior.py: the table of where a VDN's posterior sits, and --output JSON."""
    if opts.max_images < 1:
        raise ConfigError(f"--max_images={opts.max_images}: must be >= 1")
    require_writable("output", opts.output)
    result = probe_checkpoint(opts.checkpoint, opts.data_path, opts.split_file,
                              max_images=opts.max_images, batch_size=opts.batch_size,
                              img_ext=opts.img_ext, gradients=opts.gradients)
    print(format_probe(result))
    if opts.output:
        _write_json(opts.output, result)
        print(f"wrote {opts.output}")



def plane_sweep(opts: PlaneSweepFlags) -> None:
    """bin/plane_sweep.py: the table of the ground-truth-pose plane sweep's argmin depth on
    its fully observed pixels, per stride, metric and median-scaled (and --output JSON)."""
    strides = opts.stride_values
    require_writable("output", opts.output)
    gts = ground_truth(opts.data_path, opts.split_file, opts.gt)
    crop = "garg" if opts.gt == "velodyne" else None
    rows, observed = {}, {}
    for stride in strides:
        volumes = mfe.gt_pose_plane_sweep(
            opts.data_path, opts.split_file, (opts.height, opts.width), stride=stride,
            num_bins=opts.num_bins, min_depth=opts.min_depth, max_depth=opts.max_depth,
            batch_size=opts.batch_size, img_ext=opts.img_ext, progress=opts.progress)
        _, masked, argmins, frac = mfe.cost_volume_ground_truth(gts, volumes)
        if not masked:
            raise ConfigError(f"--split_file={opts.split_file}: no line has its previous frame")
        name = f"1/{stride}: {opts.height // stride}x{opts.width // stride}"
        observed[name] = frac
        for scaling in ("none", "median"):
            rows[f"{name} ({scaling})"] = evaluate_predictions(masked, argmins, crop, scaling)
    title = (f"ground-truth-pose plane sweep of the RGB images, {opts.num_bins} depths "
             f"{opts.min_depth:g}-{opts.max_depth:g} m, on "
             f"{os.path.basename(opts.split_file)}'s {len(masked)} frames with a previous "
             f"frame, {opts.gt} ground truth{', Garg crop' if crop else ''}, at each "
             "resolution's fully observed pixels (" +
             ", ".join(f"{n}: {100 * f:.1f} %" for n, f in observed.items()) + ")")
    print(format_table(rows, title))
    if opts.output:
        _write_json(opts.output, {"rows": {k: {m: float(v) for m, v in r.items()}
                                           for k, r in rows.items()},
                                  "observed_fraction": observed})
        print(f"wrote {opts.output}")
