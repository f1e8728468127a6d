"""Depth for images on disk: colour-mapped disparity PNGs and metric-up-to-scale `.npy` depth."""
from __future__ import annotations

import os
from typing import List

import cv2
import numpy as np

from jaxdepth.data import io
from jaxdepth.training.evaluate import load_checkpoint
from jaxdepth.training.logging import colormap

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp")


def list_images(path: str) -> List[str]:
    if os.path.isfile(path):
        return [path]
    if not os.path.isdir(path):
        raise FileNotFoundError(f"{path}: no such image or folder")
    files = sorted(os.path.join(path, f) for f in os.listdir(path)
                   if f.lower().endswith(IMAGE_EXTS))
    if not files:
        raise FileNotFoundError(f"{path}: no images ({', '.join(IMAGE_EXTS)})")
    return files


def infer(paths: List[str], checkpoint: str, output_dir: str, progress: bool = True) -> List[str]:
    """Predicts each image at the training resolution, resizes back to the image size and
    writes `<name>_disp.png` (magma colour map) and `<name>_depth.npy` (float32 metres up to
    the model's scale). Returns the written paths. A multi-frame checkpoint (ManyDepth) reads
    `paths` as consecutive frames: each uses the one before it (`infer_sequence`)."""
    from tqdm.auto import tqdm

    cfg, method, variables = load_checkpoint(checkpoint)
    if getattr(method, "multiframe", False):
        from jaxdepth.training.multiframe_eval import infer_sequence

        return infer_sequence(paths, method, variables, cfg, output_dir, progress=progress)
    os.makedirs(output_dir, exist_ok=True)
    written = []
    for path in tqdm(paths, disable=not progress, desc="infer", unit="img"):
        rgb = io.read_rgb(path)
        h0, w0 = rgb.shape[:2]
        x = cv2.resize(rgb, (cfg.data.width, cfg.data.height), interpolation=cv2.INTER_AREA)
        disp = method.predict(variables, (x.astype(np.float32) / 255.0)[None])["disp"]
        written += write_prediction(path, disp, (h0, w0), output_dir)
    return written


def write_prediction(path: str, disp, size, output_dir: str) -> list:
    """Writes <stem>_disp.png (colour-mapped) and <stem>_depth.npy for the image at `path`.

    disp: (1, h, w, 1) scaled disparity at the network's size; size: (H, W) of the image,
    to which it is resized bilinearly. Returns the two paths."""
    disp = cv2.resize(disp[0, ..., 0], (size[1], size[0]), interpolation=cv2.INTER_LINEAR)
    depth = (1.0 / np.maximum(disp, 1e-8)).astype(np.float32)
    stem = os.path.join(output_dir, os.path.splitext(os.path.basename(path))[0])
    cv2.imwrite(stem + "_disp.png", colormap(disp)[..., ::-1])
    np.save(stem + "_depth.npy", depth)
    return [stem + "_disp.png", stem + "_depth.npy"]
