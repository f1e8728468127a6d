r"""The ceiling of a two-frame cost volume on a dataset: ManyDepth's plane sweep run on the RGB
images themselves with the ground-truth poses, scored on the pixels whose every depth
hypothesis was observed, at the cost volume's 1/4 resolution and at full resolution.

  python bin/plane_sweep.py --data_path data/synthetic_driving \
      --split_file data/synthetic_driving/splits/test_files.txt --height 128 --width 384

A multi-frame model cannot read more depth off its two frames than this; `bin/evaluate.py
--multiframe` prints the same rows for a trained model's own cost volume.
"""
from jaxdepth import cli
from jaxdepth.config import flags
from jaxdepth.config.evaluation import PlaneSweepFlags

flags.define_flags(PlaneSweepFlags)


def main(argv):
    del argv
    flags.quiet_library_logs()
    from jaxdepth.evaluation import commands

    commands.plane_sweep(flags.from_flags(PlaneSweepFlags))


if __name__ == "__main__":
    cli.run(main)
