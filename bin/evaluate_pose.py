r"""Evaluate a checkpoint's pose network: ATE on 5-frame snippets (as Monodepth2's evaluate_pose.py), with the
least-squares scale and without it (metric models trained with velocity / GPS).

  python bin/evaluate_pose.py --checkpoint runs/kitti_odom --data_path kitti_odom \
      --sequences 9,10
  python bin/evaluate_pose.py --checkpoint runs/synthetic_velocity \
      --data_path data/synthetic_driving \
      --split_file data/synthetic_driving/splits/test_files.txt
"""
from absl import app, flags

from jaxdepth import cli

flags.DEFINE_string("checkpoint", None, "run directory or checkpoint folder", required=True)
flags.DEFINE_string("data_path", None, "KITTI odometry root (sequences/, poses/), or the KITTI "
                    "raw / synthetic root with --split_file", required=True)
flags.DEFINE_list("sequences", ["9", "10"], "odometry sequences (shipped splits/odom/"
                  "test_files_NN.txt)")
flags.DEFINE_string("split_file", "", "KITTI raw layout split instead of odometry sequences; "
                    "ground truth from the oxts poses")
flags.DEFINE_string("img_ext", "", "image extension (default: detected)")
flags.DEFINE_integer("batch_size", 8, "prediction batch size")
flags.DEFINE_string("output", "", "write the results as JSON here")
FLAGS = flags.FLAGS


def main(argv):
    del argv
    from jaxdepth.config.flags import quiet_library_logs

    quiet_library_logs()
    from jaxdepth.evaluation.pose import evaluate_pose_checkpoint

    try:
        sequences = [int(s) for s in FLAGS.sequences]
    except ValueError:
        raise app.UsageError(f"--sequences={','.join(FLAGS.sequences)}: expected integers")
    cli.check_writable(FLAGS.output, "output")   # before the long work
    # bad input (ConfigError, DataError, OSError, ValueError): one line, exit 2, via cli.run
    res = evaluate_pose_checkpoint(
        FLAGS.checkpoint, FLAGS.data_path, sequences=sequences, split_file=FLAGS.split_file,
        batch_size=FLAGS.batch_size, img_ext=FLAGS.img_ext, output=FLAGS.output)
    print(res["table"])


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError,))
