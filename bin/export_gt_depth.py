r"""Exports KITTI ground-truth depth for a split in Monodepth2's gt_depths.npz format.

  python bin/export_gt_depth.py --data_path kitti_data --split eigen --output gt_depths.npz
  python bin/export_gt_depth.py --data_path kitti_data --split eigen_benchmark --output gt.npz
  python bin/export_gt_depth.py --data_path kitti_data --split_file my_test.txt --gt improved \
      --output gt.npz

--gt velodyne projects the scans into camera 2 (Eigen protocol); --gt improved reads
proj_depth/groundtruth/image_02/*.png; --gt auto picks improved for eigen_benchmark.
"""
from jaxdepth import cli
from jaxdepth.config import flags
from jaxdepth.config.evaluation import ExportGtDepthFlags
from jaxdepth.data import gt_export

flags.define_flags(ExportGtDepthFlags)


def main(argv):
    del argv
    opts = flags.from_flags(ExportGtDepthFlags).validate()
    cli.check_writable(opts.output, "output")   # before reading every scan of the split
    # a bad scan / calibration / split line is a DataError naming it: one line, exit 2
    n = gt_export.export_split(opts.data_path, opts.output, split=opts.split,
                               split_file=opts.split_file, gt=opts.gt)
    print(f"wrote {n} ground-truth depth maps to {opts.output}")


if __name__ == "__main__":
    cli.run(main)
