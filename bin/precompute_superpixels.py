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
from absl import app

from jaxdepth import cli
from jaxdepth.config import flags
from jaxdepth.config.tools import PrecomputeSuperpixelsFlags
from jaxdepth.data import superpixel_cache

flags.define_flags(PrecomputeSuperpixelsFlags)


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    opts = flags.from_flags(PrecomputeSuperpixelsFlags).validate()
    # bad input (DataError, OSError, ValueError, RuntimeError): one line, exit 2, via cli.run
    settings = opts.superpixel_settings()
    files = opts.split_file or superpixel_cache.resolve_split_files(opts.data_path, opts.split)
    paths = superpixel_cache.split_image_paths(opts.data_path, files, opts.img_ext or None)
    counts = superpixel_cache.precompute(paths, settings, num_workers=opts.num_workers,
                                         progress=opts.progress)
    print(f"{counts['total']} images: {counts['computed']} computed, {counts['skipped']} "
          f"already cached ({settings.method} {settings.params()})")


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError, RuntimeError))
