"""The mesh command lines, bin/reconstruct.py and bin/compare_reconstructions.py: as in
`commands`, each parses its flags and calls one function here. They sit apart from `commands`
so that the other command lines do not import trimesh, scipy.stats and the TSDF."""
from __future__ import annotations

from jaxdepth.config import require_writable
from jaxdepth.config.evaluation import CompareReconstructionsFlags, ReconstructFlags
from jaxdepth.evaluation import compare_reconstruct
from jaxdepth.evaluation.reconstruct import reconstruct_scene


def reconstruct(opts: ReconstructFlags) -> None:
    """bin/reconstruct.py: the meshes, the precision / recall table and its files."""
    keep = opts.keep_percents
    require_writable("output_dir", opts.output_dir, is_dir=True)   # before the long work
    res = reconstruct_scene(
        opts.checkpoint, opts.scene, opts.output_dir, voxel_size=opts.voxel_size,
        truncation=opts.truncation, frame_stride=opts.frame_stride, keep_percents=keep,
        scaling=opts.scaling, eps=opts.eps, max_fuse_depth=opts.max_fuse_depth,
        batch_size=opts.batch_size, progress=opts.progress, point_estimate=opts.point_estimate)
    print(res["table"])
    print(f"wrote {len(res['files'])} files to {res['output_dir']}")


def compare_reconstructions(opts: CompareReconstructionsFlags) -> None:
    """bin/compare_reconstructions.py: the models' table, per-pixel check and curves."""
    require_writable("output_dir", opts.output_dir, is_dir=True)
    res = compare_reconstruct.compare(opts.inputs, opts.output_dir, opts.keep)
    print(res["markdown"])
    print(f"wrote {', '.join(res['files'])}")
