"""Train a depth network: `python bin/train.py --flagfile configs/kitti.flags [--flag=value ...]`.

Flags after the flagfile override it; all flags are listed by `--helpfull`. The effective
flags are written to <run_dir>/flags.txt.
"""
import sys

from absl import app

from jaxdepth.training import flags as jd_flags
from jaxdepth.training.config import ConfigError

jd_flags.define_train_flags()


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    jd_flags.quiet_library_logs()
    try:
        cfg = jd_flags.config_from_flags()
    except ConfigError as e:
        sys.exit(f"train.py: {e}")
    from jaxdepth.training.loop import TrainingDiverged, train

    try:
        summary = train(cfg, flags_text=jd_flags.effective_flags())
    except (TrainingDiverged, ConfigError, FileNotFoundError) as e:
        sys.exit(f"train.py: {e}")
    print(f"finished at step {summary['step']}; run directory: {summary['run_dir']}")
    if cfg.run.evaluate_after:
        from jaxdepth.training.evaluate import evaluate_after_training

        evaluate_after_training(cfg)


if __name__ == "__main__":
    app.run(main)
