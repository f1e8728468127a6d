"""Depth maps for an image or a folder of images:

  python bin/infer.py IMAGE_OR_FOLDER --checkpoint runs/kitti_mono [--output_dir out/]
  python bin/infer.py PREVIOUS TARGET --checkpoint runs/kitti_multiframe   # a frame pair

Writes <name>_disp.png (colour-mapped disparity) and <name>_depth.npy per image, on CPU; a VDN
checkpoint also <name>_depth_var.npy (depth variance), <name>_depth_var.png (colour-mapped)
and <name>_scale.npy (posterior scale). <name> is the image's stem, with its extension added
where two inputs share a stem (a.jpg, a.png -> a_jpg, a_png). A folder's earlier outputs are
not read as inputs. With a multi-frame checkpoint a folder is a video: each frame uses the
one before it.
"""
from absl import app, flags

from jaxdepth import cli

flags.DEFINE_string("checkpoint", None, "run directory or checkpoint folder, or a Monodepth2 "
                    "weights folder (encoder.pth, depth.pth, or their .npz conversion)",
                    required=True)
flags.DEFINE_string("output_dir", "", "where to write (default: beside the inputs)")
FLAGS = flags.FLAGS


def main(argv):
    from jaxdepth.config.flags import quiet_library_logs

    quiet_library_logs()
    if len(argv) not in (2, 3):
        raise app.UsageError("give one IMAGE_OR_FOLDER, or a PREVIOUS TARGET frame pair")
    import os

    from jaxdepth.evaluation.infer import infer, list_images

    target = argv[-1]
    # bad input (ConfigError, DataError, OSError, ValueError): one line, exit 2, via cli.run
    paths = sum((list_images(p, log=print) for p in argv[1:]), [])
    out = FLAGS.output_dir or (target if os.path.isdir(target) else os.path.dirname(target))
    cli.check_writable(out or ".", "output_dir", is_dir=True)   # before loading the model
    written = infer(paths, FLAGS.checkpoint, out or ".")
    print(f"wrote {len(written)} files to {out or '.'}")


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError,))
