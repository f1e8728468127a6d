"""Train a depth network: `python bin/train.py --flagfile configs/kitti.flags [--flag=value ...]`.

Flags after the flagfile override it; `--help` lists jaxdepth's flags by section, `--helpfull`
adds absl's. Monodepth2's training command lines work as well (`--log_dir ~/tmp --model_name m
--png --scales 0 1 2 3`; README "Monodepth2 flags"). The effective flags are written to
<run_dir>/flags.txt.
"""
from absl import app

from jaxdepth import cli
from jaxdepth.config import flags as jd_flags
from jaxdepth.config import check_files
from jaxdepth.config.monodepth2 import train_flags_parser

jd_flags.define_train_flags()


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    jd_flags.quiet_library_logs()
    # ConfigError, DataError, OSError, TrainingDiverged: one line, exit status 2 (cli.run)
    cfg = jd_flags.config_from_flags()
    check_files(cfg)   # the files flags name, before the (slow) training imports
    # jax and orbax after parsing: --help and --dry_run stay quick
    from jaxdepth.evaluation import commands

    commands.train(cfg, flags_text=jd_flags.effective_flags())

if __name__ == "__main__":
    cli.run(main, flags_parser=train_flags_parser(__doc__))
