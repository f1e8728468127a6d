"""Evaluation: depth tables on the Eigen protocol, uncertainty (sparsification), pose,
moving objects, multi-frame, TSDF reconstruction and inference on image folders."""
