"""Depth maps for an image or a folder of images:

  python bin/infer.py IMAGE_OR_FOLDER --checkpoint runs/kitti_mono [--output_dir out/]
  python bin/infer.py PREVIOUS TARGET --checkpoint runs/kitti_multiframe   # a frame pair

Writes <name>_disp.png (colour-mapped disparity) and <name>_depth.npy per image, on CPU. With
a multi-frame checkpoint a folder is a video: each frame uses the one before it.
"""
import sys

from absl import app, flags

flags.DEFINE_string("checkpoint", None, "run directory or checkpoint folder", required=True)
flags.DEFINE_string("output_dir", "", "where to write (default: beside the inputs)")
FLAGS = flags.FLAGS


def main(argv):
    from jaxdepth.training.flags import quiet_library_logs

    quiet_library_logs()
    if len(argv) not in (2, 3):
        raise app.UsageError("give one IMAGE_OR_FOLDER, or a PREVIOUS TARGET frame pair")
    import os

    from jaxdepth.training.infer import infer, list_images

    target = argv[-1]
    try:
        paths = sum((list_images(p) for p in argv[1:]), [])
        out = FLAGS.output_dir or (target if os.path.isdir(target) else os.path.dirname(target))
        written = infer(paths, FLAGS.checkpoint, out or ".")
    except (FileNotFoundError, ValueError) as e:
        sys.exit(f"infer.py: {e}")
    print(f"wrote {len(written)} files to {out or '.'}")


if __name__ == "__main__":
    app.run(main)
