"""Pose evaluation (Monodepth2's evaluate_pose.py): ATE over 5-frame snippets with the
reference's scale alignment, and the absolute scale of models trained with velocity or GPS.

Protocol. Every consecutive pair [I_t, I_t+1] goes through the pose network in temporal order,
without inversion, giving T_t (4, 4): frame-t camera -> frame-(t+1) camera; the ground truth is
the same transform from the dataset's poses (KITTI odometry: poses/NN.txt moved to the image's
camera; KITTI raw and the synthetic data: the exact oxts poses). For every start index i of a
sequence the transforms T_i .. T_i+3 are chained from the identity, M_0 = I, M_k = M_k-1 T_i+k-1,
the same way for prediction and ground truth, and the translations of M_0..M_4 are the snippet's
positions. The first positions are aligned, the scale s = sum(gt . pred) / sum(pred^2) is fitted
in closed form and ATE = sqrt(sum_k ||s pred_k - gt_k||^2) / N with N = 5 positions (the root of
the sum over N, SfMLearner's and Monodepth2's convention, not an RMSE); mean and std over
snippets. As in the reference, the last three start indices of a sequence give shorter snippets
(the slice of 4 transforms runs past the end).

Absolute scale: the same ATE with s = 1 ("metric ATE"), the fitted s and the per-pair ratio
||t_pred|| / ||t_gt||. A metric model (velocity / GPS supervision) has s and the ratio near 1
and a metric ATE close to the scaled one; a monocular model has an arbitrary ratio.
"""
from __future__ import annotations

import json
import os
from typing import Dict, List, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from jaxdepth import geometry
from jaxdepth.data.splits import splits_dir
from jaxdepth.evaluation.loader import eval_dataset, ordered_batches
from jaxdepth.evaluation.model import load_checkpoint

TRACK_LENGTH = 5
# Pairs whose true motion is below this (metres) are left out of the translation ratio: a
# stationary car would divide by ~0.
MIN_GT_TRANSLATION = 1e-2


# ----------------------------------------------------------------------------- metrics (numpy)

def chain_positions(relative: np.ndarray) -> np.ndarray:
    """(n, 4, 4) consecutive transforms -> (n + 1, 3) translations of I, T_0, T_0 T_1, ..."""
    M = np.eye(4)
    out = [M[:3, 3].copy()]
    for T in np.asarray(relative, np.float64):
        M = M @ T
        out.append(M[:3, 3].copy())
    return np.stack(out)


def snippet_ate(gt_xyz: np.ndarray, pred_xyz: np.ndarray, scale=None):
    """ATE of one snippet: (N, 3) positions each -> (ate, s).

    The prediction is shifted onto the first GT position, then scaled by `scale`, or by the
    least-squares s = sum(gt . pred) / sum(pred^2) when scale is None (s = 0 for an all-zero
    prediction, which would divide 0 by 0). ATE = sqrt(sum ||s pred - gt||^2) / N.
    """
    gt = np.asarray(gt_xyz, np.float64)
    pred = np.asarray(pred_xyz, np.float64)
    pred = pred + (gt[0] - pred[0])
    if scale is None:
        denom = np.sum(pred * pred)
        scale = float(np.sum(gt * pred) / denom) if denom > 0 else 0.0
    err = scale * pred - gt
    return float(np.sqrt(np.sum(err * err)) / gt.shape[0]), float(scale)


def pose_errors(gt_relative: np.ndarray, pred_relative: np.ndarray,
                track_length: int = TRACK_LENGTH) -> Dict[str, np.ndarray]:
    """Per-snippet errors of one sequence of n consecutive pairs.

    gt_relative, pred_relative: (n, 4, 4) frame t -> frame t + 1 transforms.
    Returns dict of arrays: 'ate' (n,) scale-aligned, 'ate_metric' (n,) with s = 1,
    'scale' (n,) the fitted s, and 'ratio' (m,) ||t_pred|| / ||t_gt|| over the pairs that move
    more than MIN_GT_TRANSLATION.
    """
    gt = np.asarray(gt_relative, np.float64)
    pred = np.asarray(pred_relative, np.float64)
    if gt.shape != pred.shape or gt.ndim != 3 or gt.shape[1:] != (4, 4):
        raise ValueError(f"pose_errors: gt {gt.shape} and pred {pred.shape} must both be "
                         "(n, 4, 4)")
    ate, ate_metric, scale = [], [], []
    for i in range(gt.shape[0]):
        g = chain_positions(gt[i:i + track_length - 1])
        p = chain_positions(pred[i:i + track_length - 1])
        a, s = snippet_ate(g, p)
        ate.append(a)
        scale.append(s)
        ate_metric.append(snippet_ate(g, p, scale=1.0)[0])
    gt_norm = np.linalg.norm(gt[:, :3, 3], axis=-1)
    moving = gt_norm > MIN_GT_TRANSLATION
    ratio = np.linalg.norm(pred[moving, :3, 3], axis=-1) / gt_norm[moving]
    return {"ate": np.array(ate), "ate_metric": np.array(ate_metric), "scale": np.array(scale),
            "ratio": ratio}


def summarize(errors: Dict[str, np.ndarray]) -> Dict[str, float]:
    """Mean and std of every array of `pose_errors` (pooled if given several sequences'
    errors concatenated), plus the counts."""
    out = {}
    for k, v in errors.items():
        out[f"{k}_mean"] = float(np.mean(v)) if v.size else float("nan")
        out[f"{k}_std"] = float(np.std(v)) if v.size else float("nan")
    out["num_snippets"] = int(errors["ate"].size)
    return out


# ----------------------------------------------------------------------------- data and model

def _pair_dataset(data_path: str, split_file: str, height: int, width: int, img_ext: str,
                  odometry: bool):
    """A dataset of [I_t, I_t+1] with GT poses for the split's lines whose next frame exists,
    sorted by (drive, camera, frame)."""
    opts = dict(frame_ids=(0, 1), img_ext=img_ext, odometry=odometry)
    probe = eval_dataset(data_path, (height, width), split_file, check_files=False, **opts)
    lines = sorted((ln for ln in probe.lines if os.path.isfile(probe.image_path(ln, 1))),
                   key=lambda ln: (ln.folder, ln.side, ln.frame_index))
    if not lines:
        raise ValueError(f"{split_file}: no line has its next frame under {data_path}")
    return eval_dataset(data_path, (height, width), split_lines=lines, load_poses=True, **opts)


def tracks(lines) -> List[tuple]:
    """Runs of consecutive frames of one drive and camera: [(name, start, stop)] into lines."""
    out, start = [], 0
    for i in range(1, len(lines) + 1):
        if (i == len(lines) or lines[i].folder != lines[i - 1].folder
                or lines[i].side != lines[i - 1].side
                or lines[i].frame_index != lines[i - 1].frame_index + 1):
            name = os.path.basename(lines[start].folder.rstrip("/"))
            name = f"{int(name):02d}" if name.isdigit() else name
            out.append((name, start, i))
            start = i
    names = [n for n, _, _ in out]
    return [(f"{n}#{names[:k].count(n) + 1}" if names.count(n) > 1 else n, a, b)
            for k, (n, a, b) in enumerate(out)]


def make_pose_fn(method):
    """Jitted (variables, images (B, 2, H, W, 3)) -> (B, 4, 4) frame 0 -> frame 1 transform
    from the method's pose network (`model.pose`, the pair in temporal order, no inversion)."""
    def pose(variables, images):
        pair = jnp.concatenate([images[:, 0], images[:, 1]], axis=-1)
        a, t = method.model.apply(variables, pair, method=lambda m, x: m.pose(x, train=False))
        return geometry.pose_to_matrix(a, t)

    return jax.jit(pose)


def predict_pairs(method, variables, dataset, batch_size: int = 8, progress: bool = True):
    """-> (pred (n, 4, 4), gt (n, 4, 4)) for every sample of a `_pair_dataset`."""
    fn = make_pose_fn(method)
    loader = ordered_batches(dataset, batch_size)
    preds, gts = [], []
    for batch in tqdm(loader.epoch(0), total=len(loader), disable=not progress, desc="pose",
                      unit="batch"):
        n = batch.images.shape[0]
        images = batch.images
        if n < batch_size:  # pad the last batch: one compiled shape
            images = np.concatenate([images, np.repeat(images[-1:], batch_size - n, 0)])
        preds.append(np.asarray(fn(variables, images))[:n])
        gts.append(batch.poses_gt[:, 1])
    return np.concatenate(preds).astype(np.float64), np.concatenate(gts).astype(np.float64)


# ----------------------------------------------------------------------------- entry point

def odometry_split_file(sequence: int) -> str:
    """The shipped test split of a KITTI odometry sequence (Monodepth2's splits/odom)."""
    return os.path.join(str(splits_dir()), "odom", f"test_files_{int(sequence):02d}.txt")


def format_pose_table(rows: Dict[str, Dict[str, float]], title: str = "") -> str:
    """Sequence name -> `summarize` dict as a fixed-width table of mean ± std."""
    cols = (("ate", "ATE (scaled)"), ("ate_metric", "ATE (s = 1)"), ("scale", "fitted s"),
            ("ratio", "|t_pred|/|t_gt|"))
    w = max([len("sequence")] + [len(n) for n in rows]) + 2
    head = f"{'sequence':{w}s}{'snippets':>9s}" + "".join(f"{c:>20s}" for _, c in cols)
    lines = [title, head] if title else [head]
    for name, r in rows.items():
        lines.append(f"{name:{w}s}{r['num_snippets']:9d}" + "".join(
            f"{r[k + '_mean']:11.4f} ± {r[k + '_std']:<6.4f}" for k, _ in cols))
    return "\n".join(lines)


def evaluate_pose_checkpoint(checkpoint: str, data_path: str, *,
                             sequences: Sequence[int] = (9, 10), split_file: str = "",
                             batch_size: int = 8, img_ext: str = "", progress: bool = True,
                             output: str = "") -> Dict:
    """ATE of a checkpoint's pose network.

    Without split_file: KITTI odometry `sequences` (the shipped splits/odom/test_files_NN.txt,
    data_path = the odometry root). With split_file: a KITTI raw layout split (e.g. the
    synthetic test_files.txt), one sequence per run of consecutive frames of a drive.
    Returns {'rows': {sequence: summary}, 'table': str}; rows gain 'all' (pooled snippets)
    when there are several sequences.
    """
    cfg, method, variables = load_checkpoint(checkpoint)
    jobs = ([(split_file, False)] if split_file
            else [(odometry_split_file(s), True) for s in sequences])
    rows, pooled = {}, []
    for path, odometry in jobs:
        ds = _pair_dataset(data_path, path, cfg.data.height, cfg.data.width, img_ext, odometry)
        pred, gt = predict_pairs(method, variables, ds, batch_size, progress)
        for name, a, b in tracks(ds.lines):
            err = pose_errors(gt[a:b], pred[a:b])
            pooled.append(err)
            rows[name] = summarize(err)
    if len(rows) > 1:
        rows["all"] = summarize({k: np.concatenate([e[k] for e in pooled]) for k in pooled[0]})
    title = (f"pose: {TRACK_LENGTH}-frame snippets, ATE with the least-squares scale and "
             f"with s = 1 (m); {os.path.basename(checkpoint.rstrip('/'))}")
    result = {"rows": rows, "table": format_pose_table(rows, title)}
    if output:
        with open(output, "w") as f:
            json.dump(rows, f, indent=2)
    return result
