r"""Evaluate a checkpoint's pose network: ATE on 5-frame snippets (as Monodepth2's evaluate_pose.py), with the
least-squares scale and without it (metric models trained with velocity / GPS).

  python bin/evaluate_pose.py --checkpoint runs/kitti_odom --data_path kitti_odom \
      --sequences 9,10
  python bin/evaluate_pose.py --checkpoint runs/synthetic_velocity \
      --data_path data/synthetic_driving \
      --split_file data/synthetic_driving/splits/test_files.txt
"""
from jaxdepth import cli
from jaxdepth.config import flags
from jaxdepth.config.evaluation import EvaluatePoseFlags

flags.define_flags(EvaluatePoseFlags)


def main(argv):
    del argv
    flags.quiet_library_logs()
    opts = flags.from_flags(EvaluatePoseFlags)   # flag errors first, before the slow imports
    # jax and orbax after parsing: --help stays quick and lists this tool's flags only
    from jaxdepth.evaluation import commands

    # bad input (ConfigError, DataError, OSError, ValueError): one line, exit 2, via cli.run
    commands.evaluate_pose(opts)


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError,))
