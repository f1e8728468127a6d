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
from jaxdepth import cli
from jaxdepth.config import flags
from jaxdepth.config.evaluation import EvaluateFlags, evaluate_from_flags

flags.define_flags(EvaluateFlags)


def main(argv):
    del argv
    flags.quiet_library_logs()
    opts = evaluate_from_flags()   # flag errors first, before the slow imports
    # jax and orbax after parsing: --help stays quick and lists this tool's flags only
    from jaxdepth.evaluation import commands

    # bad input (ConfigError, DataError, OSError, ValueError): one line, exit 2, via cli.run
    commands.evaluate(opts)


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError,))
