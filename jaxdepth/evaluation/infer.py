"""Depth for images on disk: colour-mapped disparity PNGs and metric-up-to-scale `.npy` depth,
plus the uncertainty of the methods that predict one (VDN: the depth variance and the
posterior scale). A multi-frame method (ManyDepth) reads its inputs as consecutive frames."""
from __future__ import annotations

import collections
import os
from typing import Callable, Dict, List, Optional, Sequence

import cv2
import numpy as np
from tqdm.auto import tqdm

from jaxdepth.config import Config
from jaxdepth.data import io
from jaxdepth.data.calib import normalised_intrinsics
from jaxdepth.evaluation.model import load_checkpoint, with_point_estimate
from jaxdepth.methods.pictures import colormap

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp")
# What `write_prediction` writes after an image's stem; a folder listing skips these, so a
# second run over a folder holding the first run's outputs does not read them as images.
OUTPUT_SUFFIXES = ("_disp.png", "_depth.npy", "_depth_var.npy", "_depth_var.png",
                   "_scale.npy", "_uncertainty.npy", "_uncertainty.png")


def is_output(name: str) -> bool:
    """True for a file name that `write_prediction` produces (`OUTPUT_SUFFIXES`)."""
    return name.lower().endswith(OUTPUT_SUFFIXES)


def list_images(path: str, log: Optional[Callable[[str], None]] = None) -> List[str]:
    """The image itself, or the images of a folder (not its subfolders), sorted, without the
    files inference writes (`is_output`)."""
    if os.path.isfile(path):
        return [path]
    if not os.path.isdir(path):
        raise FileNotFoundError(f"{path}: no such image or folder")
    names = sorted(f for f in os.listdir(path) if f.lower().endswith(IMAGE_EXTS)
                   and os.path.isfile(os.path.join(path, f)))
    files = [os.path.join(path, f) for f in names if not is_output(f)]
    if log and len(files) < len(names):
        log(f"{path}: skipping {len(names) - len(files)} earlier outputs of bin/infer.py "
            f"(*{', *'.join(s for s in OUTPUT_SUFFIXES if s.endswith('.png'))})")
    if not files:
        raise FileNotFoundError(f"{path}: no images ({', '.join(IMAGE_EXTS)})")
    return files


def output_stems(paths: Sequence[str]) -> List[str]:
    """One distinct output name per input: the file's stem ('a' for a.jpg), its extension
    added where stems collide ('a_jpg', 'a_png'), then its folder's name, then a counter, so
    no two inputs write the same files."""
    def stem(p):
        return os.path.splitext(os.path.basename(p))[0]

    def with_ext(p):
        return f"{stem(p)}_{os.path.splitext(p)[1].lstrip('.').lower()}"

    def with_dir(p):
        return f"{os.path.basename(os.path.dirname(os.path.abspath(p)))}_{with_ext(p)}"

    out = [stem(p) for p in paths]
    for rename in (with_ext, with_dir):
        counts = collections.Counter(out)
        out = [rename(p) if counts[s] > 1 else s for p, s in zip(paths, out)]
    counts, seen = collections.Counter(out), collections.Counter()
    final = []
    for s in out:
        seen[s] += 1
        final.append(f"{s}_{seen[s]}" if counts[s] > 1 else s)
    return final


def check_inputs_and_outputs(paths: Sequence[str], stems: Sequence[str], output_dir: str):
    """Refuses an output file that is also an input (it would be overwritten, then read)."""
    inputs = {os.path.realpath(p) for p in paths}
    for s in stems:
        for suffix in OUTPUT_SUFFIXES:
            target = os.path.realpath(os.path.join(output_dir, s + suffix))
            if target in inputs:
                raise ValueError(f"{target}: is an input and would be overwritten by an "
                                 "output; give another --output_dir")


def say_resize(size, cfg: Config, said: set, log) -> None:
    """Says once per input size (H, W) that it differs from the training size and what the
    network and the outputs get instead; `said` collects the sizes already said."""
    h0, w0 = size
    if (h0, w0) != (cfg.data.height, cfg.data.width) and (h0, w0) not in said:
        said.add((h0, w0))
        log(f"resizing {w0}x{h0} inputs to the network's {cfg.data.width}x{cfg.data.height}; "
            f"outputs are resized back to {w0}x{h0}")


def infer(paths: List[str], checkpoint: str, output_dir: str, progress: bool = True,
          log: Optional[Callable[[str], None]] = None, point_estimate: str = "") -> List[str]:
    """Predicts each image at the training resolution, resizes back to the image size and
    writes `<name>_disp.png` (magma colour map) and `<name>_depth.npy` (float32 metres up to
    the model's scale), and for a method with uncertainty its maps (`write_prediction`), one
    distinct <name> per input (`output_stems`). Says (through `log`, default tqdm.write)
    once per input size what it resizes to. Returns the written paths. A multi-frame checkpoint
    (ManyDepth) reads `paths` as consecutive frames: each uses the one before it
    (`infer_sequence`). point_estimate: VDN's depth (mode, median, location; "" = the
    checkpoint's, `model.with_point_estimate`)."""
    stems = output_stems(paths)
    check_inputs_and_outputs(paths, stems, output_dir)
    cfg, method, variables = load_checkpoint(checkpoint)
    cfg, method = with_point_estimate(cfg, point_estimate, method)
    if hasattr(method, "predict_multi"):
        return infer_sequence(paths, method, variables, cfg, output_dir, progress=progress,
                              stems=stems)
    os.makedirs(output_dir, exist_ok=True)
    written, sizes = [], set()
    names = uncertainty_names(method.name)
    for path, stem in tqdm(list(zip(paths, stems)), disable=not progress, desc="infer",
                           unit="img"):
        rgb = io.read_rgb(path)
        h0, w0 = rgb.shape[:2]
        say_resize((h0, w0), cfg, sizes, log or tqdm.write)
        pred = method.predict(variables, _network_input(rgb, cfg.data.width, cfg.data.height))
        extras = {names[k]: pred[k] for k in names if k in pred}
        written += write_prediction(path, pred["disp"], (h0, w0), output_dir, stem=stem,
                                    extras=extras)
    return written


def _network_input(rgb, width: int, height: int) -> np.ndarray:
    """(1, height, width, 3) float32 in [0, 1]: an image resized as the training loader does
    (INTER_AREA)."""
    x = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
    return (x.astype(np.float32) / 255.0)[None]


def infer_sequence(paths: List[str], method, variables, cfg: Config, output_dir: str,
                   intrinsics=None, progress: bool = True, stems=None) -> List[str]:
    """Depth for consecutive frames (a video folder, or a (previous, target) pair) with a
    multi-frame method (`predict_multi`): frame i uses frame i - 1 as its lookup; the first
    frame gets the single-frame teacher.

    intrinsics: normalised (fx, fy, cx, cy) as Monodepth2's KITTI K (the default), i.e.
    multiplied by the image width / height. Writes `<name>_disp.png` and `<name>_depth.npy`
    per frame at its own size, as `infer` (named by `stems`, one per path, when given).
    Returns the written paths.
    """
    w, h = cfg.data.width, cfg.data.height
    fx, fy, cx, cy = intrinsics or (0.58, 1.92, 0.5, 0.5)
    K = normalised_intrinsics(w, h, fx, fy, cx, cy).astype(np.float32)[None]
    os.makedirs(output_dir, exist_ok=True)
    written, prev, sizes = [], None, set()
    for i, path in enumerate(tqdm(paths, disable=not progress, desc="infer", unit="frame")):
        rgb = io.read_rgb(path)
        h0, w0 = rgb.shape[:2]
        say_resize((h0, w0), cfg, sizes, tqdm.write)
        x = _network_input(rgb, w, h)
        if prev is None:
            disp = method.predict(variables, x)["disp"]
        else:
            disp = method.predict_multi(variables, x, prev, K)["disp"]
        prev = x
        written += write_prediction(path, disp, (h0, w0), output_dir,
                                    stem=stems[i] if stems else None)
    return written


def uncertainty_names(method_name: str) -> Dict[str, str]:
    """Prediction key -> output name of the uncertainty maps a method's `predict` returns:
    VDN's 'uncertainty' is the depth variance of its posterior and 'scale' the posterior's
    scale (in scaled-disparity units); other methods' 'uncertainty' keeps its name."""
    if method_name == "vdn":
        return {"uncertainty": "depth_var", "scale": "scale"}
    return {"uncertainty": "uncertainty"}


def write_prediction(path: str, disp, size, output_dir: str, stem: Optional[str] = None,
                     extras: Optional[Dict[str, np.ndarray]] = None) -> list:
    """Writes <stem>_disp.png (colour-mapped) and <stem>_depth.npy for the image at `path`,
    and per extras entry <stem>_<name>.npy; 'depth_var' / 'uncertainty' also as a
    colour-mapped <stem>_<name>.png (viridis, 5th-95th percentile range) beside the disparity.

    disp: (1, h, w, 1) scaled disparity at the network's size; extras: name -> (1, h, w, 1)
    maps at the same size; size: (H, W) of the image, to which every map is resized
    bilinearly. stem: the output name (default: the image's stem). Returns the paths."""
    def to_image_size(m):
        return cv2.resize(np.asarray(m, np.float32)[0, ..., 0], (size[1], size[0]),
                          interpolation=cv2.INTER_LINEAR)

    disp = to_image_size(disp)
    depth = (1.0 / np.maximum(disp, 1e-8)).astype(np.float32)
    stem = os.path.join(output_dir, stem or os.path.splitext(os.path.basename(path))[0])
    cv2.imwrite(stem + "_disp.png", colormap(disp)[..., ::-1])
    np.save(stem + "_depth.npy", depth)
    written = [stem + "_disp.png", stem + "_depth.npy"]
    for name, m in (extras or {}).items():
        m = to_image_size(m)
        np.save(f"{stem}_{name}.npy", m)
        written.append(f"{stem}_{name}.npy")
        if name in ("depth_var", "uncertainty"):
            cv2.imwrite(f"{stem}_{name}.png", colormap(m, name="viridis")[..., ::-1])
            written.append(f"{stem}_{name}.png")
    return written
