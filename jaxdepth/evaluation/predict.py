"""The one prediction path of the split evaluations: a method run over every line of a split
at its training resolution, returning the maps its `predict_batch` gives (scaled 'disp',
'depth', and 'uncertainty' / VDN's 'scale' where the method has them), optionally with
Monodepth2's flip post-processing, the zoom of the test images, and the material / dense
ground-truth maps of the loader."""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np
from tqdm.auto import tqdm

from jaxdepth import methods
from jaxdepth.config import Config
from jaxdepth.data import augment
from jaxdepth.evaluation.loader import eval_loader


def post_process_disparity(disp: np.ndarray, disp_flipped: np.ndarray) -> np.ndarray:
    """Monodepth(v1)'s flip post-processing, as Monodepth2's `batch_post_process_disparity`.

    disp: (N, H, W) prediction on the images; disp_flipped: (N, H, W) prediction on the
    mirrored images, mirrored back. The left 5 % of columns take `disp_flipped`, the right
    5 % `disp`, with linear ramps over the next 5 % to the mean of the two, which fills the
    middle: each side's border is where that view's prediction sees no left-camera context."""
    w = disp.shape[-1]
    x = np.linspace(0.0, 1.0, w)
    left = 1.0 - np.clip(20.0 * (x - 0.05), 0.0, 1.0)    # weight of disp_flipped at the left
    right = left[::-1]                                     # weight of disp at the right
    mean = 0.5 * (disp + disp_flipped)
    return right * disp + left * disp_flipped + (1.0 - left - right) * mean


def supports_post_process(method) -> bool:
    """Flip post-processing needs a prediction from the image alone (a method that reads
    K or superpixels from the batch would need them mirrored too)."""
    return type(method).predict_batch is methods.Method.predict_batch


def _predict_post_processed(method, variables, batch) -> Dict[str, np.ndarray]:
    """{'disp': (B, H, W, 1)} of `post_process_disparity` over the batch and its mirror image
    (one forward pass of both)."""
    images = np.asarray(batch.images[:, 0])
    both = method.predict(variables, np.concatenate([images, images[:, :, ::-1]]))
    d = both["disp"][..., 0]
    n = len(images)
    return {"disp": post_process_disparity(d[:n], d[n:, :, ::-1]).astype(np.float32)[..., None]}


def zoomed_batch(batch, frac: float):
    """`batch` with every sample's frames centre-cropped to `frac` of each axis and resized
    back, K updated and the label maps (superpixels, material, depth_gt) cropped with them:
    the training's zoom augmentation (`augment.zoom_crop`) at a fixed fraction, for testing
    whether a model reads its scale off the image content. The smoothness pyramid is
    dropped (prediction does not read it)."""
    labels = [name for name in ("superpixels", "material", "depth_gt")
              if getattr(batch, name) is not None]
    out = {name: [] for name in ("images", "images_aug", "K", *labels)}
    for b in range(len(batch.images)):
        maps = [getattr(batch, name)[b] for name in labels]
        images, K, maps = augment.zoom_crop(batch.images[b], batch.K[b], frac, frac, maps)
        out["images"].append(images)
        out["images_aug"].append(augment.zoom_crop(batch.images_aug[b], batch.K[b], frac,
                                                   frac)[0])
        out["K"].append(K)
        for name, m in zip(labels, maps):
            out[name].append(m)
    arrays = {name: np.stack(v).astype(getattr(batch, name).dtype) for name, v in out.items()}
    return batch._replace(pyramid=(), **arrays)


def predict_maps(method, variables, cfg: Config, data_path: str, split_file: str, *,
                 required: Sequence[str] = ("disp",), keys: Optional[Sequence[str]] = None,
                 batch_size: int = 4, img_ext: str = "", progress: bool = True,
                 post_process: bool = False, num_threads: int = 2, load_material=False,
                 load_depth_gt=False, zoom: float = 1.0) -> Dict[str, list]:
    """Maps (H, W) at the training resolution for every line of a split, in split order.

    Returns the maps `method.predict_batch` gives (only `keys` of them when given; the names
    in `required` must be among them), plus 'material' / 'depth_gt' when asked (the ground
    truth as the loader gives it, nearest-neighbour resized to the training size).
    post_process: the disparity is Monodepth2's flip-and-average (`post_process_disparity`),
    for methods that predict from the image alone (`supports_post_process`).
    zoom < 1: every batch goes through `zoomed_batch` first (maps of the zoomed images)."""
    if post_process and not supports_post_process(method):
        raise ValueError(f"--post_process: not available for --method={cfg.loss.method} (its "
                         "prediction reads more of the batch than the image)")
    loader = eval_loader(data_path, (cfg.data.height, cfg.data.width), split_file,
                         method=method, img_ext=img_ext, batch_size=batch_size,
                         num_threads=num_threads, load_material=load_material,
                         load_depth_gt=load_depth_gt)
    out: Dict[str, list] = {}
    for batch in tqdm(loader.epoch(0), total=len(loader), disable=not progress, desc="predict",
                      unit="batch"):
        if zoom != 1.0:
            batch = zoomed_batch(batch, zoom)
        if post_process:
            pred = _predict_post_processed(method, variables, batch)
        else:
            pred = method.predict_batch(variables, batch)
        missing = [k for k in required if k not in pred]
        if missing:
            raise ValueError(f"--method={cfg.loss.method} predicts no {', '.join(missing)} "
                             f"(it gives {', '.join(sorted(pred))})")
        for k, v in pred.items():
            if keys is None or k in keys:
                out.setdefault(k, []).extend(v[..., 0])
        if load_material:
            out.setdefault("material", []).extend(batch.material)
        if load_depth_gt:
            out.setdefault("depth_gt", []).extend(batch.depth_gt)
    return out


def predict_split(method, variables, cfg: Config, data_path: str, split_file: str,
                  batch_size: int = 4, img_ext: str = "", progress: bool = True,
                  post_process: bool = False, num_threads: int = 2, zoom: float = 1.0) -> list:
    """Scaled disparity (H, W) at the training resolution for every line of a split
    (`predict_maps`' 'disp'); post_process: Monodepth2's flip-and-average; zoom: of the
    images (`zoomed_batch`)."""
    return predict_maps(method, variables, cfg, data_path, split_file, keys=("disp",),
                        batch_size=batch_size, img_ext=img_ext, progress=progress,
                        post_process=post_process, num_threads=num_threads, zoom=zoom)["disp"]
