"""Warps the right image of a real stereo pair into the left view with its ground-truth
disparity and prints the photometric error against wrong disparities.

  .venv/bin/python bin/demo_core.py [--downsample 4] [--shift 2]

Data: skimage.data.stereo_motorcycle (Middlebury 2014, shipped with scikit-image).
"""
from absl import logging

from jaxdepth import cli, demo
from jaxdepth.config import flags
from jaxdepth.config.tools import DemoCoreFlags

flags.define_flags(DemoCoreFlags)


def main(argv):
    del argv
    logging.set_verbosity(logging.WARNING)  # keep jax's backend probing off the output
    opts = flags.from_flags(DemoCoreFlags)
    result = demo.demo(downsample=opts.downsample, shift=opts.shift)
    h, w, _ = result["shape"]
    print(f"motorcycle pair at {w}x{h}: mean reprojection error of right -> left warp")
    for name in ("true", "constant", "shifted"):
        print(f"  {name:>8s} disparity: {result[name]:.4f}")


if __name__ == "__main__":
    cli.run(main)
