"""Evaluate a checkpoint with the Eigen protocol.

  python bin/evaluate.py --checkpoint runs/kitti_mono --data_path kitti_data --split eigen
  python bin/evaluate.py --checkpoint runs/synthetic --data_path data/synthetic_driving \
      --split_file data/synthetic_driving/splits/test_files.txt --scaling both --baselines
  python bin/evaluate.py --checkpoint runs/synthetic_vdn --data_path data/synthetic_driving \
      --split_file data/synthetic_driving/splits/test_files.txt --uncertainty --output r.json
"""
import json
import os
import sys

from absl import app, flags

flags.DEFINE_string("checkpoint", None, "run directory or checkpoint folder", required=True)
flags.DEFINE_string("data_path", None, "KITTI raw root (or synthetic data root)", required=True)
flags.DEFINE_string("split", "", "a split shipped in splits/ (eigen, eigen_benchmark)")
flags.DEFINE_string("split_file", "", "a split file (overrides --split)")
flags.DEFINE_enum("gt", "", ["", "velodyne", "improved"],
                  "ground truth: velodyne scans (Eigen) or improved / dense PNGs; default "
                  "from the split (eigen: velodyne, eigen_benchmark: improved)")
flags.DEFINE_string("gt_depths", "", "exported gt_depths.npz (bin/export_gt_depth.py)")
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
FLAGS = flags.FLAGS


def main(argv):
    from jaxdepth.training.flags import quiet_library_logs

    quiet_library_logs()
    del argv
    from jaxdepth.data.gt_export import DEFAULT_GT
    from jaxdepth.data.splits import shipped_split_file
    from jaxdepth.training.evaluate import evaluate_checkpoint

    if not FLAGS.split_file and not FLAGS.split:
        sys.exit("evaluate.py: give --split or --split_file")
    stem = os.path.splitext(FLAGS.output)[0]
    plot_dir = os.path.dirname(os.path.abspath(FLAGS.output)) if FLAGS.output else FLAGS.checkpoint
    try:
        split_file = FLAGS.split_file or str(shipped_split_file(FLAGS.split))
        res = evaluate_checkpoint(
            FLAGS.checkpoint, FLAGS.data_path, split_file,
            gt=FLAGS.gt or DEFAULT_GT.get(FLAGS.split, "velodyne"), gt_file=FLAGS.gt_depths,
            scaling=FLAGS.scaling, baselines=FLAGS.baselines,
            train_split_file=FLAGS.train_split_file, batch_size=FLAGS.batch_size,
            img_ext=FLAGS.img_ext, uncertainty=FLAGS.uncertainty, plot_dir=plot_dir,
            plot_prefix=os.path.basename(stem) + "_sparsification" if stem else "sparsification",
            num_test_samples=FLAGS.num_test_samples, materials=FLAGS.materials,
            multiframe=FLAGS.multiframe, moving_objects=FLAGS.moving_objects)
    except (FileNotFoundError, ValueError) as e:
        sys.exit(f"evaluate.py: {e}")
    print(res["table"])
    if FLAGS.output:
        with open(FLAGS.output, "w") as f:
            json.dump({k: {m: float(v) for m, v in r.items()} for k, r in res["rows"].items()},
                      f, indent=2)
        if res["moving"]:
            with open(stem + "_moving.json", "w") as f:
                json.dump(res["moving"], f, indent=2)
        if res["materials"]:
            with open(stem + "_materials.json", "w") as f:
                json.dump(res["materials"], f, indent=2)
    for path in res["plots"]:
        print(f"wrote {path}")


if __name__ == "__main__":
    app.run(main)
