"""Two-frame prediction of a split with a multi-frame method (ManyDepth's `predict_multi`),
and the rows that score its cost volume.

Every test frame whose previous frame exists is predicted by the multi-frame network with
that frame as the cost volume's lookup; a frame at the start of a sequence (frame index 0,
or no file for index - 1) falls back to the single-frame teacher. The fallbacks are counted
and named, so the protocol of a reported number is explicit.

`gt_pose_plane_sweep` is the ceiling of any such cost volume on a dataset: the same plane
sweep on the RGB images themselves with the ground-truth poses (bin/plane_sweep.py).
"""
from __future__ import annotations

import os
from typing import Dict, List, Optional

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from jaxdepth import cost_volume
from jaxdepth.config import Config
from jaxdepth.data.augment import resize_image
from jaxdepth.data.calib import scale_intrinsics
from jaxdepth.data.splits import read_split_file
from jaxdepth.evaluation.loader import eval_dataset, ordered_batches
from jaxdepth.evaluation.protocol import evaluate_predictions


def _has_previous(ds, line) -> bool:
    return line.frame_index >= 1 and os.path.isfile(ds.image_path(line, -1))


def predict_split_multiframe(method, variables, cfg: Config, data_path: str, split_file: str,
                             batch_size: int = 4, img_ext: str = "", progress: bool = True):
    """Scaled disparity (H, W) at the training size for every line of a split, and a record.

    method: a multi-frame method, with `predict_multi(variables, target, lookup, K)` beside
    the single-frame `predict`. Returns (disps, info): disps in split order; info =
    {'multi_frame': n, 'single_frame': m, 'fallback_lines': [split lines predicted by the
    teacher], 'cost_volume': per line (argmin depth, fully-observed mask), both (H/4, W/4), or
    None for a fallback line}.
    """
    lines, _ = read_split_file(split_file)
    size = (cfg.data.height, cfg.data.width)
    probe = eval_dataset(data_path, size, split_lines=lines, img_ext=img_ext, check_files=False)
    pair_idx = [i for i, ln in enumerate(lines) if _has_previous(probe, ln)]
    single_idx = [i for i in range(len(lines)) if i not in set(pair_idx)]
    disps: List = [None] * len(lines)
    volumes: List = [None] * len(lines)
    for idx, frame_ids in ((pair_idx, (0, -1)), (single_idx, (0,))):
        if not idx:
            continue
        loader = ordered_batches(eval_dataset(data_path, size, split_lines=[lines[i] for i in idx],
                                              frame_ids=frame_ids, img_ext=img_ext),
                                 batch_size)
        out, vols = [], []
        desc = "predict (2 frames)" if len(frame_ids) == 2 else "predict (1 frame)"
        for batch in tqdm(loader.epoch(0), total=len(loader), disable=not progress, desc=desc,
                          unit="batch"):
            if len(frame_ids) == 2:
                pred = method.predict_multi(variables, batch.images[:, 0], batch.images[:, 1],
                                            batch.K)
                vols.extend(zip(pred["argmin_depth"][..., 0], pred["observed"][..., 0] > 0.5))
            else:
                pred = method.predict(variables, batch.images[:, 0])
            out.extend(pred["disp"][..., 0])
        for n, (i, d) in enumerate(zip(idx, out)):
            disps[i] = d
            volumes[i] = vols[n] if vols else None
    info = {"multi_frame": len(pair_idx), "single_frame": len(single_idx),
            "fallback_lines": [str(lines[i]) for i in single_idx], "cost_volume": volumes}
    return disps, info


def cost_volume_ground_truth(gts, volumes):
    """The ground truth of the frames with a cost volume, kept only at the pixels that were
    fully observed, and their argmin depths at the ground truth's size (nearest).

    gts: per split line (H, W) depth; volumes: `predict_split_multiframe`'s 'cost_volume'.
    Returns (indices, masked gts, argmin depths, fraction of fully observed pixels)."""
    idx, masked, argmins, fractions = [], [], [], []
    for i, (g, vol) in enumerate(zip(gts, volumes)):
        if vol is None:
            continue
        argmin, observed = vol
        size = (g.shape[1], g.shape[0])
        obs = cv2.resize(observed.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
        idx.append(i)
        masked.append(np.where(obs, g, 0.0).astype(g.dtype))
        argmins.append(cv2.resize(np.asarray(argmin, np.float32), size,
                                  interpolation=cv2.INTER_NEAREST))
        fractions.append(float(observed.mean()))
    return idx, masked, argmins, float(np.mean(fractions)) if fractions else 0.0


def cost_volume_rows(gts, pred_depths, info: dict, crop: Optional[str], scaling: str):
    """The two rows that score the cost volume on the two-frame images' fully observed pixels
    (`cost_volume_ground_truth`): its argmin depth, and the model's depth on the same pixels.

    info: `predict_split_multiframe`'s record. Returns (rows, the record without its
    'cost_volume' maps, with 'observed_fraction' when there are rows)."""
    info = dict(info)
    idx, masked, argmins, frac = cost_volume_ground_truth(gts, info.pop("cost_volume"))
    rows: Dict[str, dict] = {}
    if idx:
        rows[f"cost-volume argmin, observed pixels ({scaling})"] = evaluate_predictions(
            masked, argmins, crop, scaling)
        rows[f"model, same pixels ({scaling})"] = evaluate_predictions(
            masked, [pred_depths[i] for i in idx], crop, scaling)
        info["observed_fraction"] = frac
    return rows, info


def describe(info: dict) -> str:
    """One line for the evaluation table."""
    line = (f"multi-frame: {info['multi_frame']} images with their previous frame, "
            f"{info['single_frame']} at a sequence start predicted by the single-frame teacher")
    if "observed_fraction" in info:
        line += (f"; cost-volume rows: those {info['multi_frame']} images, on the "
                 f"{100 * info['observed_fraction']:.1f} % of pixels whose every depth "
                 "hypothesis was observed (1/4 resolution)")
    return line


def gt_pose_plane_sweep(data_path: str, split_file: str, size, *, stride: int = 4,
                        num_bins: int = cost_volume.DEFAULT_NUM_BINS, min_depth: float = 1.0,
                        max_depth: float = 80.0, batch_size: int = 4, img_ext: str = "",
                        progress: bool = True):
    """The plane sweep of ManyDepth's cost volume (`cost_volume.build_cost_volume`: L1
    matching, linear depth hypotheses, 2-pixel borders) run on the RGB images of every split
    line with its previous frame, with the ground-truth pose (target -> frame -1) in place of
    the pose network's, at size = (H, W) divided by `stride` (4: the cost volume's feature
    resolution; the images area-resized, K for that resize). Its argmin depth is what the
    best possible features and poses could read off two frames at that resolution.

    Returns per split line (argmin depth (h, w), fully observed (h, w) bool), or None for a
    line without its previous frame: `predict_split_multiframe`'s 'cost_volume' layout, for
    `cost_volume_ground_truth` / `cost_volume_rows`.
    """
    lines, _ = read_split_file(split_file)
    height, width = size
    h, w = height // stride, width // stride
    if h < 8 or w < 8:
        raise ValueError(f"plane sweep: {height}x{width} / {stride} = {h}x{w} is too small")
    probe = eval_dataset(data_path, size, split_lines=lines, img_ext=img_ext, check_files=False)
    idx = [i for i, ln in enumerate(lines) if _has_previous(probe, ln)]
    volumes: List = [None] * len(lines)
    if not idx:
        return volumes
    loader = ordered_batches(eval_dataset(data_path, size, split_lines=[lines[i] for i in idx],
                                          frame_ids=(0, -1), img_ext=img_ext, load_poses=True),
                             batch_size)

    @jax.jit
    def sweep(target, lookup, K, T):
        depths = jnp.broadcast_to(cost_volume.depth_hypotheses(min_depth, max_depth, num_bins),
                                  (target.shape[0], num_bins))
        cv = cost_volume.build_cost_volume(target, lookup, K, T, depths)
        return cost_volume.argmin_depth(cv.cost, depths)[..., 0], cv.observed[..., 0]

    out = []
    for batch in tqdm(loader.epoch(0), total=len(loader), disable=not progress,
                      desc=f"plane sweep 1/{stride}", unit="batch"):
        frames = [[resize_image(f, w, h) for f in sample] for sample in batch.images]
        target = np.stack([f[0] for f in frames]).astype(np.float32)
        lookup = np.stack([f[1] for f in frames]).astype(np.float32)
        K = scale_intrinsics(batch.K, (width, height), (w, h)).astype(np.float32)
        depth, observed = jax.device_get(sweep(target, lookup, K, batch.poses_gt[:, 1]))
        out.extend(zip(depth, observed))
    for i, vol in zip(idx, out):
        volumes[i] = vol
    return volumes
