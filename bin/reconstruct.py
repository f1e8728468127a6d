r"""Reconstruct a ScanNet scene from a checkpoint, with and without uncertainty masking:

    python bin/reconstruct.py --checkpoint runs/synthetic_scannet_vdn \
        --scene data/synthetic_scannet/scene0004_00 [--output_dir DIR] \
        [--voxel_size 0.05 --truncation 0.20 --frame_stride 10 --keep 100,90,...,30]

Writes the meshes (PLY), a precision / recall / F-score table per threshold (printed, and
as CSV / markdown / JSON) and the curves of VDN Fig. 4 (PNG) into --output_dir (default
<run_dir>/reconstruction/<scene>). See jaxdepth.evaluation.reconstruct.
"""
from absl import app

from jaxdepth import cli
from jaxdepth.config import flags
from jaxdepth.config.evaluation import ReconstructFlags

flags.define_flags(ReconstructFlags)


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    flags.quiet_library_logs()
    opts = flags.from_flags(ReconstructFlags)
    # jax and orbax after parsing: --help stays quick and lists this tool's flags only
    from jaxdepth.evaluation import recon_commands

    # bad input (ConfigError, DataError, OSError, ValueError): one line, exit 2, via cli.run
    recon_commands.reconstruct(opts)


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError,))
