r"""Where a VDN checkpoint's disparity posterior sits: quantiles of its location mu, scale sigma
and location logit, the pixels at the bounds of the disparity range and of the scale clip, and
the per-image spread of mu, on the images of a split and on the VampPrior's pseudo-images (the
probe that shows a collapsed posterior).

  python bin/probe_posterior.py --checkpoint runs/synthetic_vdn \
      --data_path data/synthetic_driving \
      --split_file data/synthetic_driving/splits/test_files.txt --output probe.json

--gradients adds the norms of the photometric and the weighted KL gradients per parameter
group (depth encoder, location decoder, scale decoder, pose, pseudo-images) on the split's
first batch, at the checkpoint and at the run's initialisation; it needs a split whose lines
have their source frames (a train or val split).
"""
from jaxdepth import cli
from jaxdepth.config import flags
from jaxdepth.config.evaluation import ProbePosteriorFlags

flags.define_flags(ProbePosteriorFlags)


def main(argv):
    del argv
    flags.quiet_library_logs()
    # jax and orbax after parsing: --help stays quick and lists this tool's flags only
    from jaxdepth.evaluation import commands

    commands.probe_posterior(flags.from_flags(ProbePosteriorFlags))


if __name__ == "__main__":
    cli.run(main)
