"""Two-frame prediction for evaluation and inference with a multi-frame method (ManyDepth).

Every test frame whose previous frame exists is predicted by the multi-frame network with
that frame as the cost volume's lookup; a frame at the start of a sequence (frame index 0,
or no file for index - 1) falls back to the single-frame teacher. The fallbacks are counted
and named, so the protocol of a reported number is explicit.
"""
from __future__ import annotations

import os
from typing import List

import cv2
import numpy as np

from jaxdepth.data import io
from jaxdepth.data.calib import normalised_intrinsics
from jaxdepth.data.kitti import KITTIRawDataset
from jaxdepth.data.loader import BatchLoader
from jaxdepth.data.splits import read_split_file
from jaxdepth.config import Config
from jaxdepth.evaluation.infer import say_resize, write_prediction


def _has_previous(ds: KITTIRawDataset, line) -> bool:
    return line.frame_index >= 1 and os.path.isfile(ds.image_path(line, -1))


def predict_split_multiframe(method, variables, cfg: Config, data_path: str, split_file: str,
                             batch_size: int = 4, img_ext: str = "", progress: bool = True):
    """Scaled disparity (H, W) at the training size for every line of a split, and a record.

    Returns (disps, info): disps in split order; info = {'multi_frame': n, 'single_frame': m,
    'fallback_lines': [split lines predicted by the teacher], 'cost_volume': per line
    (argmin depth, fully-observed mask), both (H/4, W/4), or None for a fallback line}.
    """
    from tqdm.auto import tqdm

    lines, _ = read_split_file(split_file)
    common = dict(height=cfg.data.height, width=cfg.data.width, img_ext=img_ext or None,
                  is_train=False)
    probe = KITTIRawDataset(data_path, split_lines=lines, frame_ids=(0,), check_files=False,
                            **common)
    pair_idx = [i for i, ln in enumerate(lines) if _has_previous(probe, ln)]
    single_idx = [i for i in range(len(lines)) if i not in set(pair_idx)]
    disps: List = [None] * len(lines)
    volumes: List = [None] * len(lines)
    for idx, frame_ids in ((pair_idx, (0, -1)), (single_idx, (0,))):
        if not idx:
            continue
        ds = KITTIRawDataset(data_path, split_lines=[lines[i] for i in idx], frame_ids=frame_ids,
                             **common)
        loader = BatchLoader(ds, batch_size, shuffle=False, drop_last=False, num_threads=2)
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


def describe(info: dict) -> str:
    """One line for the evaluation table."""
    line = (f"multi-frame: {info['multi_frame']} images with their previous frame, "
            f"{info['single_frame']} at a sequence start predicted by the single-frame teacher")
    if "observed_fraction" in info:
        line += (f"; cost-volume rows: those {info['multi_frame']} images, on the "
                 f"{100 * info['observed_fraction']:.1f} % of pixels whose every depth "
                 "hypothesis was observed (1/4 resolution)")
    return line


def _resize(rgb, width, height):
    x = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
    return (x.astype(np.float32) / 255.0)[None]


def infer_sequence(paths: List[str], method, variables, cfg: Config, output_dir: str,
                   intrinsics=None, progress: bool = True, stems=None) -> List[str]:
    """Depth for consecutive frames (a video folder, or a (previous, target) pair): frame i
    uses frame i - 1 as its lookup; the first frame gets the single-frame teacher.

    intrinsics: normalised (fx, fy, cx, cy) as Monodepth2's KITTI K (the default), i.e.
    multiplied by the image width / height. Writes `<name>_disp.png` and `<name>_depth.npy`
    per frame at its own size, as `infer.infer` (named by `stems`, one per path, when given).
    Returns the written paths.
    """
    from tqdm.auto import tqdm

    w, h = cfg.data.width, cfg.data.height
    fx, fy, cx, cy = intrinsics or (0.58, 1.92, 0.5, 0.5)
    K = normalised_intrinsics(w, h, fx, fy, cx, cy).astype(np.float32)[None]
    os.makedirs(output_dir, exist_ok=True)
    written, prev, sizes = [], None, set()
    for i, path in enumerate(tqdm(paths, disable=not progress, desc="infer", unit="frame")):
        rgb = io.read_rgb(path)
        h0, w0 = rgb.shape[:2]
        say_resize((h0, w0), cfg, sizes, tqdm.write)
        x = _resize(rgb, w, h)
        if prev is None:
            disp = method.predict(variables, x)["disp"]
        else:
            disp = method.predict_multi(variables, x, prev, K)["disp"]
        prev = x
        written += write_prediction(path, disp, (h0, w0), output_dir,
                                    stem=stems[i] if stems else None)
    return written
