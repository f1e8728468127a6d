r"""Evaluate a checkpoint with the Eigen protocol.

  python bin/evaluate.py --checkpoint runs/kitti_mono --data_path kitti_data --split eigen
  python bin/evaluate.py --checkpoint runs/synthetic --data_path data/synthetic_driving \
      --split_file data/synthetic_driving/splits/test_files.txt --scaling both --baselines
  python bin/evaluate.py --checkpoint runs/synthetic_vdn --data_path data/synthetic_driving \
      --split_file data/synthetic_driving/splits/test_files.txt --uncertainty --output r.json

Monodepth2's evaluate_depth.py command lines work with the same meaning:

  python bin/evaluate.py --load_weights_folder ~/mono_640x192 --eval_mono --eval_split eigen
  python bin/evaluate.py --load_weights_folder ~/stereo_640x192 --eval_stereo --post_process
  python bin/evaluate.py --ext_disp_to_eval disps_eigen_split.npy --eval_mono \
      --eval_split eigen_benchmark --eval_eigen_to_benchmark

--load_weights_folder / --checkpoint: a jaxdepth run directory, or a Monodepth2 weights
folder (encoder.pth, depth.pth; PyTorch needed only for .pth) or its bin/convert_weights.py
conversion (.npz). --ext_disp_to_eval scores a saved (N, H, W) disparity file by the same
protocol; with a model too, both appear in one table.
"""
import json
import os

from absl import app, flags

from jaxdepth import cli

flags.DEFINE_string("checkpoint", None, "run directory or checkpoint folder, or a Monodepth2 "
                    "weights folder (encoder.pth, depth.pth, or their .npz conversion)")
flags.DEFINE_string("data_path", None, "KITTI raw root (or synthetic data root); default, as "
                    "Monodepth2: kitti_data/ in the repository")
flags.DEFINE_string("split", "", "a split shipped in splits/ (eigen, eigen_benchmark, "
                    "benchmark; same as Monodepth2's --eval_split)")
flags.DEFINE_string("split_file", "", "a split file (overrides --split)")
flags.DEFINE_enum("gt", "", ["", "velodyne", "improved"],
                  "ground truth: velodyne scans (Eigen) or improved / dense PNGs; default "
                  "from the split (eigen: velodyne, eigen_benchmark: improved)")
flags.DEFINE_string("gt_depths", "", "exported gt_depths.npz (bin/export_gt_depth.py, or "
                    "Monodepth2's); default with --eval_split: splits/<split>/gt_depths.npz "
                    "where it exists, as Monodepth2")
flags.DEFINE_enum("scaling", "median", ["median", "none", "both"],
                  "per-image median scaling (monocular), none (metric models), or both")
flags.DEFINE_bool("baselines", False, "also report a constant-depth predictor (and the mean "
                  "training depth map with --train_split_file)")
flags.DEFINE_string("train_split_file", "", "training split for the mean-depth-map baseline")
flags.DEFINE_string("img_ext", "", "image extension (default: detected)")
flags.DEFINE_integer("batch_size", 4, "prediction batch size")
flags.DEFINE_string("output", "", "write the results as JSON here")
flags.DEFINE_bool("uncertainty", False, "add AUSE / AURG (abs_rel, rmse, a1) to the table and "
                  "write sparsification PNGs next to --output (else into the run directory)")
flags.DEFINE_integer("num_test_samples", 0, "VDN: posterior samples for the depth variance "
                     "(0 = the checkpoint's --num_test_samples)")
flags.DEFINE_bool("materials", False, "with --uncertainty on synthetic data: uncertainty on "
                  "textureless vs textured materials (also <output>_materials.json)")
flags.DEFINE_bool("multiframe", False, "ManyDepth: + previous frame (first frames: 1 frame)")
flags.DEFINE_bool("moving_objects", False, "synthetic data: errors on moving-object pixels vs "
                  "the static scene, and on frames with / without moving objects "
                  "(also <output>_moving.json)")
# Monodepth2's evaluation flags (options.py), same meaning.
flags.DEFINE_string("load_weights_folder", None, "Monodepth2: the model to evaluate (same as "
                    "--checkpoint): a Monodepth2 weights folder or a jaxdepth run directory")
flags.DEFINE_enum("eval_split", "", ["", "eigen", "eigen_benchmark", "benchmark", "odom_9",
                                     "odom_10"],
                  "Monodepth2: the shipped split (same as --split; default eigen with "
                  "--load_weights_folder / --ext_disp_to_eval); benchmark writes KITTI "
                  "benchmark PNGs instead of scoring; odom_9 / odom_10: bin/evaluate_pose.py")
flags.DEFINE_bool("eval_mono", False, "Monodepth2: monocular model, per-image median scaling "
                  "(the default)")
flags.DEFINE_bool("eval_stereo", False, "Monodepth2: stereo model: no median scaling, depths "
                  "x 5.4 (--scaling=none --pred_depth_scale_factor=5.4)")
flags.DEFINE_bool("disable_median_scaling", False, "Monodepth2: same as --scaling=none")
flags.DEFINE_float("pred_depth_scale_factor", 1.0, "Monodepth2: multiply predicted depths by "
                   "this before any median scaling")
flags.DEFINE_bool("post_process", False, "Monodepth2: average the disparity with that of the "
                  "mirrored image, with Monodepth's edge ramps (two forward passes)")
flags.DEFINE_bool("save_pred_disps", False, "Monodepth2: write the (N, H, W) disparities at the "
                  "network's resolution to disps_<split>_split.npy in --eval_out_dir (default: "
                  "the model folder)")
flags.DEFINE_string("eval_out_dir", "", "Monodepth2: folder for --save_pred_disps and the "
                    "benchmark PNGs (default: the model folder)")
flags.DEFINE_string("ext_disp_to_eval", "", "Monodepth2: an (N, H, W) .npy of disparities to "
                    "score by the same protocol (beside the model's with a model)")
flags.DEFINE_bool("eval_eigen_to_benchmark", False, "Monodepth2: --ext_disp_to_eval holds eigen "
                  "split disparities; score the eigen_benchmark lines among them "
                  "(splits/benchmark/eigen_to_benchmark_ids.npy)")
flags.DEFINE_list("models_to_load", ["encoder", "depth", "pose_encoder", "pose"],
                  "Monodepth2: accepted; evaluation reads encoder and depth, as Monodepth2's")
flags.DEFINE_integer("num_workers", None, "Monodepth2: data-loading workers (jaxdepth: loader "
                     "threads, default 2)", lower_bound=0)
flags.DEFINE_bool("png", False, "Monodepth2: the images are .png (same as --img_ext=.png)")
FLAGS = flags.FLAGS

from jaxdepth.config.monodepth2 import MONODEPTH2_PARTS  # noqa: E402


def _repo_path(*parts) -> str:
    return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), *parts)


def _options() -> dict:
    """Monodepth2's flags folded into jaxdepth's, or a ConfigError naming the conflict."""
    from jaxdepth.config import ConfigError

    def given(name):
        return FLAGS[name].present

    model = FLAGS.checkpoint or ""
    if FLAGS.load_weights_folder:
        lwf = os.path.expanduser(FLAGS.load_weights_folder)
        if model and os.path.abspath(model) != os.path.abspath(lwf):
            raise ConfigError(f"--load_weights_folder={lwf} and --checkpoint={model}: two "
                              "models; give one (they mean the same)")
        model = lwf
    ext = os.path.expanduser(FLAGS.ext_disp_to_eval)
    if not model and not ext:
        raise ConfigError("give the model: --checkpoint (or Monodepth2's --load_weights_folder)"
                          ", or --ext_disp_to_eval FILE.npy")
    if FLAGS.eval_split in ("odom_9", "odom_10"):
        raise ConfigError(f"--eval_split={FLAGS.eval_split}: Monodepth2's odometry (pose) split;"
                          f" run bin/evaluate_pose.py --checkpoint={model or 'MODEL'} "
                          f"--sequences={FLAGS.eval_split[5:]}")
    if FLAGS.split and FLAGS.eval_split and FLAGS.split != FLAGS.eval_split:
        raise ConfigError(f"--split={FLAGS.split} and --eval_split={FLAGS.eval_split}: give one")
    split = FLAGS.split or FLAGS.eval_split
    if not split and not FLAGS.split_file:
        if not (FLAGS.load_weights_folder or ext):
            raise app.UsageError("give --split or --split_file")
        split = "eigen"                                   # Monodepth2's default --eval_split
    bad = sorted(set(FLAGS.models_to_load) - set(MONODEPTH2_PARTS))
    if bad:
        raise ConfigError(f"--models_to_load: unknown {bad}; Monodepth2's are "
                          f"{list(MONODEPTH2_PARTS)}")
    scaling, factor = FLAGS.scaling, FLAGS.pred_depth_scale_factor
    if FLAGS.eval_mono and FLAGS.eval_stereo:
        raise ConfigError("--eval_mono and --eval_stereo: choose one")
    if FLAGS.eval_stereo or FLAGS.disable_median_scaling:
        flag = "--eval_stereo" if FLAGS.eval_stereo else "--disable_median_scaling"
        if given("scaling") and scaling != "none":
            raise ConfigError(f"{flag} turns median scaling off, but --scaling={scaling}")
        scaling = "none"
    if FLAGS.eval_stereo:
        if given("pred_depth_scale_factor") and factor != 5.4:
            raise ConfigError(f"--eval_stereo scales depths by 5.4 (Monodepth2), but "
                              f"--pred_depth_scale_factor={factor:g}: give one")
        factor = 5.4
    if factor <= 0:
        raise ConfigError(f"--pred_depth_scale_factor={factor:g}: must be > 0")
    img_ext = FLAGS.img_ext
    if FLAGS.png:
        if img_ext and img_ext != ".png":
            raise ConfigError(f"--png and --img_ext={img_ext}: give one")
        img_ext = ".png"
    if FLAGS.eval_eigen_to_benchmark and not ext:
        raise ConfigError("--eval_eigen_to_benchmark selects eigen_benchmark maps from "
                          "--ext_disp_to_eval: give the file (evaluate a model on "
                          "--eval_split=eigen_benchmark directly)")
    split_name = split or os.path.splitext(os.path.basename(FLAGS.split_file))[0]
    out_dir = FLAGS.eval_out_dir or model
    if (FLAGS.save_pred_disps or split == "benchmark") and not out_dir:
        raise ConfigError("--save_pred_disps / --eval_split=benchmark: give --eval_out_dir "
                          "(there is no model folder to write into)")
    gt_file = FLAGS.gt_depths
    if not gt_file and FLAGS.eval_split:
        shipped = _repo_path("splits", FLAGS.eval_split, "gt_depths.npz")
        gt_file = shipped if os.path.isfile(shipped) else ""
    if model and not os.path.exists(model):
        flag = "load_weights_folder" if FLAGS.load_weights_folder else "checkpoint"
        raise ConfigError(f"--{flag}={model}: no such run directory or Monodepth2 weights "
                          "folder")
    data_path = FLAGS.data_path or _repo_path("kitti_data")
    needs_data = (model or (not gt_file and split != "benchmark")
                  or (FLAGS.baselines and FLAGS.train_split_file))
    if needs_data and not os.path.isdir(data_path):
        raise ConfigError(f"--data_path={data_path}: no such folder"
                          f"{'' if FLAGS.data_path else ' (the default, as Monodepth2)'}")
    return dict(model=model, ext=ext, split=split, split_name=split_name, scaling=scaling,
                factor=factor, img_ext=img_ext, out_dir=out_dir, gt_file=gt_file,
                data_path=data_path, num_threads=2 if FLAGS.num_workers is None
                else FLAGS.num_workers)


def main(argv):
    from jaxdepth.config.flags import quiet_library_logs

    quiet_library_logs()
    del argv
    opt = _options()       # flag errors before the heavy imports
    from jaxdepth.data.gt_export import DEFAULT_GT
    from jaxdepth.data.splits import EIGEN_TO_BENCHMARK_IDS, shipped_split_file, splits_dir
    from jaxdepth.evaluation.depth import benchmark_predictions, evaluate_checkpoint

    stem = os.path.splitext(FLAGS.output)[0]
    plot_dir = os.path.dirname(os.path.abspath(FLAGS.output)) if FLAGS.output else opt["model"]
    # Before the long work: a read-only output folder fails now, not after the evaluation.
    cli.check_writable(FLAGS.output, "output")
    if FLAGS.uncertainty and not FLAGS.output:
        cli.check_writable(plot_dir, "checkpoint", is_dir=True)
    save_disps = ""
    if FLAGS.save_pred_disps:
        save_disps = os.path.join(opt["out_dir"], f"disps_{opt['split_name']}_split.npy")
        cli.check_writable(save_disps, "eval_out_dir" if FLAGS.eval_out_dir
                           else "save_pred_disps")
    split_file = FLAGS.split_file or str(shipped_split_file(opt["split"]))
    if opt["split"] == "benchmark" and not FLAGS.split_file:
        out = os.path.join(opt["out_dir"], "benchmark_predictions")
        cli.check_writable(out, "eval_out_dir", is_dir=True)
        res = benchmark_predictions(opt["model"], opt["data_path"], split_file, out,
                                    ext_disp=opt["ext"], save_pred_disps=save_disps,
                                    post_process=FLAGS.post_process,
                                    batch_size=FLAGS.batch_size, img_ext=opt["img_ext"],
                                    num_threads=opt["num_threads"])
        print(f"evaluated: {res['description']}")
        if save_disps:
            print(f"wrote {save_disps}")
        print(f"wrote {len(res['pngs'])} benchmark predictions (depth = 5.4 / disparity at "
              f"1216x352, as Monodepth2) to {out}; the KITTI benchmark has no public ground "
              "truth, so nothing is scored")
        return
    res = evaluate_checkpoint(
        opt["model"], opt["data_path"], split_file,
        gt=FLAGS.gt or DEFAULT_GT.get(opt["split"], "velodyne"), gt_file=opt["gt_file"],
        scaling=opt["scaling"], baselines=FLAGS.baselines,
        train_split_file=FLAGS.train_split_file, batch_size=FLAGS.batch_size,
        img_ext=opt["img_ext"], uncertainty=FLAGS.uncertainty, plot_dir=plot_dir,
        plot_prefix=os.path.basename(stem) + "_sparsification" if stem else "sparsification",
        num_test_samples=FLAGS.num_test_samples, materials=FLAGS.materials,
        multiframe=FLAGS.multiframe, moving_objects=FLAGS.moving_objects,
        post_process=FLAGS.post_process, pred_depth_scale_factor=opt["factor"],
        ext_disp=opt["ext"], save_pred_disps=save_disps, num_threads=opt["num_threads"],
        ext_disp_indices=str(splits_dir() / EIGEN_TO_BENCHMARK_IDS)
        if FLAGS.eval_eigen_to_benchmark else "")
    print(res["table"])
    if save_disps:
        print(f"wrote {save_disps}")
    if FLAGS.output:
        # temp file + rename: an interrupted write never leaves a truncated JSON behind
        cli.write_text_atomic(FLAGS.output, json.dumps(
            {k: {m: float(v) for m, v in r.items()} for k, r in res["rows"].items()}, indent=2))
        if res["moving"]:
            cli.write_text_atomic(stem + "_moving.json", json.dumps(res["moving"], indent=2))
        if res["materials"]:
            cli.write_text_atomic(stem + "_materials.json",
                                  json.dumps(res["materials"], indent=2))
    for path in res["plots"]:
        print(f"wrote {path}")


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError,))
