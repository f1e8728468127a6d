"""Depth maps for an image or a folder of images:

  python bin/infer.py IMAGE_OR_FOLDER --checkpoint runs/kitti_mono [--output_dir out/]

Writes <name>_disp.png (colour-mapped disparity) and <name>_depth.npy per image, on CPU.
"""
import sys

from absl import app, flags

flags.DEFINE_string("checkpoint", None, "run directory or checkpoint folder", required=True)
flags.DEFINE_string("output_dir", "", "where to write (default: beside the inputs)")
FLAGS = flags.FLAGS


def main(argv):
    from jaxdepth.training.flags import quiet_library_logs

    quiet_library_logs()
    if len(argv) != 2:
        raise app.UsageError("give exactly one IMAGE_OR_FOLDER")
    import os

    from jaxdepth.training.infer import infer, list_images

    target = argv[1]
    try:
        paths = list_images(target)
        out = FLAGS.output_dir or (target if os.path.isdir(target) else os.path.dirname(target))
        written = infer(paths, FLAGS.checkpoint, out or ".")
    except (FileNotFoundError, ValueError) as e:
        sys.exit(f"infer.py: {e}")
    print(f"wrote {len(written)} files to {out or '.'}")


if __name__ == "__main__":
    app.run(main)
