"""Depth maps for an image or a folder of images:

  python bin/infer.py IMAGE_OR_FOLDER --checkpoint runs/kitti_mono [--output_dir out/]
  python bin/infer.py PREVIOUS TARGET --checkpoint runs/kitti_multiframe   # a frame pair

Writes <name>_disp.png (colour-mapped disparity) and <name>_depth.npy per image, on CPU; a VDN
checkpoint also <name>_depth_var.npy (depth variance), <name>_depth_var.png (colour-mapped)
and <name>_scale.npy (posterior scale); its depth is the posterior's mode, or with
--point_estimate=median / location that estimate. <name> is the image's stem, with its
extension added where two inputs share a stem (a.jpg, a.png -> a_jpg, a_png). A folder's
earlier outputs are not read as inputs. With a multi-frame checkpoint a folder is a video:
each frame uses the one before it.
"""
from absl import app

from jaxdepth import cli
from jaxdepth.config import flags
from jaxdepth.config.evaluation import InferFlags

flags.define_flags(InferFlags)


def main(argv):
    flags.quiet_library_logs()
    if len(argv) not in (2, 3):
        raise app.UsageError("give one IMAGE_OR_FOLDER, or a PREVIOUS TARGET frame pair")
    # jax and orbax after parsing: --help stays quick and lists this tool's flags only
    from jaxdepth.evaluation import commands

    # bad input (ConfigError, DataError, OSError, ValueError): one line, exit 2, via cli.run
    commands.infer(flags.from_flags(InferFlags), argv[1:])


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError,))
