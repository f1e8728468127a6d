r"""Precompute the superpixels of a split's target frames into the cache beside the data.

  python bin/precompute_superpixels.py --data_path kitti_data --split eigen_zhou \
      --method felzenszwalb
  python bin/precompute_superpixels.py --data_path data/synthetic_driving --split train \
      --method slic --slic_sigma 0.8

Parallel over images (processes), with a progress bar; resumable: entries already cached with
the same method and parameters are skipped, stale ones (other parameters) are recomputed. The
defaults are the paper's (and --method planes's): Felzenszwalb scale 120, sigma 0.8, min_size
80; SLIC 100 segments, compactness 0.9, sigma 0.8. Training with other values needs the same
values here, or the loader ignores the cache and computes superpixels while loading.
"""
import os
import sys

from absl import app, flags

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jaxdepth import cli  # noqa: E402
from jaxdepth.data import superpixels as sp  # noqa: E402

flags.DEFINE_string("data_path", None, "root of the KITTI raw tree (or synthetic data)")
flags.DEFINE_string("split", "", "split name: splits/<name>/*_files.txt (data_path or repo), "
                    "or <data_path>/splits/<name>_files.txt")
flags.DEFINE_multi_string("split_file", [], "split file(s), instead of --split")
flags.DEFINE_enum("method", "felzenszwalb", list(sp.METHODS), "superpixel algorithm")
flags.DEFINE_float("scale", 120.0, "Felzenszwalb scale")
flags.DEFINE_float("sigma", 0.8, "Felzenszwalb Gaussian pre-smoothing")
flags.DEFINE_integer("min_size", 80, "Felzenszwalb minimum segment size (pixels)")
flags.DEFINE_integer("n_segments", 100, "SLIC number of segments")
flags.DEFINE_float("compactness", 0.9, "SLIC compactness")
flags.DEFINE_float("slic_sigma", 0.8, "SLIC pre-smoothing (the paper prints 80; likely 0.8)")
flags.DEFINE_string("img_ext", "", "image extension (default: detected)")
flags.DEFINE_integer("num_workers", 0, "worker processes (0 = one per CPU)")
flags.DEFINE_bool("progress", True, "show a progress bar")
flags.mark_flag_as_required("data_path")
FLAGS = flags.FLAGS


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    if bool(FLAGS.split) == bool(FLAGS.split_file):
        raise app.UsageError("give exactly one of --split or --split_file")
    # bad input (DataError, OSError, ValueError, RuntimeError): one line, exit 2, via cli.run
    settings = sp.SuperpixelSettings(
        method=FLAGS.method, scale=FLAGS.scale, sigma=FLAGS.sigma, min_size=FLAGS.min_size,
        n_segments=FLAGS.n_segments, compactness=FLAGS.compactness,
        slic_sigma=FLAGS.slic_sigma)
    files = FLAGS.split_file or sp.resolve_split_files(FLAGS.data_path, FLAGS.split)
    paths = sp.split_image_paths(FLAGS.data_path, files, FLAGS.img_ext or None)
    counts = sp.precompute(paths, settings, num_workers=FLAGS.num_workers,
                           progress=FLAGS.progress)
    print(f"{counts['total']} images: {counts['computed']} computed, {counts['skipped']} "
          f"already cached ({settings.method} {settings.params()})")


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError, RuntimeError))
