r"""Exports KITTI ground-truth depth for a split in Monodepth2's gt_depths.npz format.

  python bin/export_gt_depth.py --data_path kitti_data --split eigen --output gt_depths.npz
  python bin/export_gt_depth.py --data_path kitti_data --split eigen_benchmark --output gt.npz
  python bin/export_gt_depth.py --data_path kitti_data --split_file my_test.txt --gt improved \
      --output gt.npz

--gt velodyne projects the scans into camera 2 (Eigen protocol); --gt improved reads
proj_depth/groundtruth/image_02/*.png; --gt auto picks improved for eigen_benchmark.
"""
import os
import sys

from absl import app, flags

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jaxdepth import cli  # noqa: E402
from jaxdepth.data import gt_export  # noqa: E402
from jaxdepth.data.splits import SHIPPED_SPLITS  # noqa: E402

flags.DEFINE_string("data_path", None, "root of the KITTI raw tree")
flags.DEFINE_string("split", "", f"a split shipped in splits/: {', '.join(SHIPPED_SPLITS)}")
flags.DEFINE_string("split_file", "", "a split file (instead of --split)")
flags.DEFINE_enum("gt", "auto", ["auto", "velodyne", "improved"], "ground-truth source")
flags.DEFINE_string("output", None, "output .npz (key 'data': one depth map per split line)")
flags.mark_flags_as_required(["data_path", "output"])
FLAGS = flags.FLAGS


def main(argv):
    del argv
    if bool(FLAGS.split) == bool(FLAGS.split_file):
        raise app.UsageError("give exactly one of --split or --split_file")
    cli.check_writable(FLAGS.output, "output")   # before reading every scan of the split
    # a bad scan / calibration / split line is a DataError naming it: one line, exit 2
    n = gt_export.export_split(FLAGS.data_path, FLAGS.output, split=FLAGS.split,
                               split_file=FLAGS.split_file, gt=FLAGS.gt)
    print(f"wrote {n} ground-truth depth maps to {FLAGS.output}")


if __name__ == "__main__":
    cli.run(main)
