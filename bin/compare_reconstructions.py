r"""Several models' reconstructions of one scene side by side (VDN's Table 1 and Fig. 4):

    python bin/compare_reconstructions.py --output_dir runs/compare/scene0004_00 \
        --inputs monodepth2=runs/synthetic_scannet/reconstruction/scene0004_00,\
vdn=runs/synthetic_scannet_vdn/reconstruction/scene0004_00 [--keep 70]

Reads the reconstruction.json that bin/reconstruct.py wrote for each model and writes the
table (depth metrics, AUSE / AURG, precision / recall / F unmasked and at --keep percent
kept), the per-material Spearman check (comparison.md, comparison.csv) and the curves of
precision, recall and F-score against the fraction kept (comparison_curves.png). See
jaxdepth.evaluation.compare_reconstruct.
"""
from absl import app

from jaxdepth import cli
from jaxdepth.config import flags
from jaxdepth.config.evaluation import CompareReconstructionsFlags

flags.define_flags(CompareReconstructionsFlags)


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    flags.quiet_library_logs()
    from jaxdepth.evaluation import recon_commands

    # bad input (a missing or foreign JSON, scenes that differ): one line, exit 2
    recon_commands.compare_reconstructions(flags.from_flags(CompareReconstructionsFlags))


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError,))
