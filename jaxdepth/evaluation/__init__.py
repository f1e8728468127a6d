"""Evaluation: depth tables on the Eigen protocol, uncertainty (sparsification), pose,
moving objects, multi-frame, TSDF reconstruction and inference on image folders.

Modules, each importing only those above it in this list:
`model` (the one model loader: run directory, checkpoint folder, Monodepth2 weights),
`loader` (the one evaluation loader), `protocol` (the Eigen protocol's shared pieces and
table), `predict` (the one prediction path over a split), `uncertainty`, `moving`,
`multiframe`, `infer`, `pose`, `reconstruct`, `depth` (`evaluate_checkpoint`, composed of
the tables above), `commands` (what each bin/ evaluation tool runs).
"""
