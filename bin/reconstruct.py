r"""Reconstruct a ScanNet scene from a checkpoint, with and without uncertainty masking:

    python bin/reconstruct.py --checkpoint runs/synthetic_scannet_vdn \
        --scene data/synthetic_scannet/scene0004_00 [--output_dir DIR] \
        [--voxel_size 0.05 --truncation 0.20 --frame_stride 10 --keep 100,90,...,30]

Writes the meshes (PLY), a precision / recall / F-score table per threshold (printed, and
as CSV / markdown / JSON) and the curves of VDN Fig. 4 (PNG) into --output_dir (default
<run_dir>/reconstruction/<scene>). See jaxdepth.evaluation.reconstruct.
"""
from absl import app, flags

from jaxdepth import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("checkpoint", None, "Run directory or checkpoint folder.", required=True)
flags.DEFINE_string("scene", None, "Scene folder in the ScanNet export layout.", required=True)
flags.DEFINE_string("output_dir", "", "Output folder (default <run_dir>/reconstruction/<scene>).")
flags.DEFINE_float("voxel_size", 0.05, "TSDF voxel size (m).")
flags.DEFINE_float("truncation", 0.20, "TSDF truncation distance (m).")
flags.DEFINE_integer("frame_stride", 10, "Fuse every n-th frame.")
flags.DEFINE_list("keep", ["100", "90", "80", "70", "60", "50", "40", "30"],
                  "Percent of pixels kept, least uncertain first (models with uncertainty).")
flags.DEFINE_enum("scaling", "auto", ["auto", "median", "none"],
                  "Per-image median scaling: auto = median for pose-network (monocular) "
                  "checkpoints, none for ground-truth-pose ones.")
flags.DEFINE_float("eps", 0.05, "Distance threshold of precision / recall (m).")
flags.DEFINE_float("max_fuse_depth", 8.0, "Pixels deeper than this are not fused (0 = all).")
flags.DEFINE_integer("batch_size", 4, "Prediction batch size.")
flags.DEFINE_bool("progress", True, "Show progress bars.")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    from jaxdepth.config.flags import quiet_library_logs
    from jaxdepth.evaluation.reconstruct import reconstruct_scene

    quiet_library_logs()
    try:
        keep = [float(k) for k in FLAGS.keep]
    except ValueError:
        raise app.UsageError(f"--keep={','.join(FLAGS.keep)}: expected numbers") from None
    cli.check_writable(FLAGS.output_dir, "output_dir", is_dir=True)   # before the long work
    # bad input (ConfigError, DataError, OSError, ValueError): one line, exit 2, via cli.run
    res = reconstruct_scene(
        FLAGS.checkpoint, FLAGS.scene, FLAGS.output_dir, voxel_size=FLAGS.voxel_size,
        truncation=FLAGS.truncation, frame_stride=FLAGS.frame_stride, keep_percents=keep,
        scaling=FLAGS.scaling, eps=FLAGS.eps, max_fuse_depth=FLAGS.max_fuse_depth,
        batch_size=FLAGS.batch_size, progress=FLAGS.progress)
    print(res["table"])
    print(f"wrote {len(res['files'])} files to {res['output_dir']}")


if __name__ == "__main__":
    cli.run(main, extra_errors=(ValueError,))
