"""Putting converted weights into a train state: ImageNet ResNets into both encoders
(`--weights_init FILE.npz`) or a whole converted Monodepth2 model folder (`--weights_init DIR`
with encoder.npz, depth.npz, pose_encoder.npz, pose.npz from `bin/convert_weights.py`).

Nothing is downloaded: the file is the user's.
"""
from __future__ import annotations

import json
import os
from typing import Mapping

import jax
import numpy as np

from jaxdepth.data.errors import DataError
from jaxdepth.models import convert
from jaxdepth.models.resnet import RESNET_LAYOUTS


def graft(target: Mapping, source: Mapping, where: str):
    """A copy of `target` with every leaf of `source` put in; shapes must agree."""
    out = dict(target)
    for k, v in source.items():
        if k not in target:
            raise ValueError(f"{where}/{k}: not a parameter of the model (architecture "
                             "mismatch: check --num_layers)")
        if isinstance(v, Mapping):
            out[k] = graft(target[k], v, f"{where}/{k}")
        else:
            t = target[k]
            if tuple(t.shape) != tuple(np.shape(v)):
                raise ValueError(f"{where}/{k}: shape {np.shape(v)} in the file, "
                                 f"{tuple(t.shape)} in the model")
            out[k] = jax.device_put(np.asarray(v, t.dtype), t.sharding)
    return out


def tile_first_conv(variables: Mapping, num_input_images: int) -> dict:
    """ImageNet conv1 (7, 7, 3, 64) -> (7, 7, 3 * n, 64): tiled over the stacked frames and
    divided by n, so identical frames give the single-image response (Monodepth2's pose
    encoder rule: averaged, not doubled)."""
    params = dict(variables["params"])
    conv1 = dict(params["conv1"])
    k = np.asarray(conv1["kernel"])
    conv1["kernel"] = np.concatenate([k] * num_input_images, axis=2) / num_input_images
    params["conv1"] = conv1
    return {**variables, "params": params}


def apply_imagenet_weights(state: dict, path: str, num_layers: int = 18,
                           pose_num_layers: int = 18) -> dict:
    """Returns `state` with converted weights grafted into its params / batch_stats.

    path: an .npz of `ResnetEncoder` variables (converted torchvision ResNet): goes into the
    depth encoder and, conv1 tiled for the frame pair, into the pose encoder; or a folder of a
    converted Monodepth2 model (all four networks). The Adam state is unchanged (zeros).
    """
    del num_layers, pose_num_layers  # the shapes are checked leaf by leaf instead
    if not os.path.exists(path):
        raise FileNotFoundError(
            f"--weights_init={path}: no such file. Convert ImageNet weights you have with "
            "`python bin/convert_weights.py --input resnet18-f37072fd.pth --output "
            f"{path}` (nothing is downloaded), or pass --weights_init= to train from scratch.")
    if os.path.isdir(path):
        parts = {"encoder": ("depth", "encoder"), "depth": ("depth", "decoder"),
                 "pose_encoder": ("pose", "encoder"), "pose": ("pose", "decoder")}
        pieces = {}
        for name, loc in parts.items():
            f = os.path.join(path, f"{name}.npz")
            if not os.path.isfile(f):
                raise FileNotFoundError(f"--weights_init={path}: missing {name}.npz")
            pieces[loc] = convert.load_variables(f)
    else:
        enc = convert.load_variables(path)
        pieces = {("depth", "encoder"): enc, ("pose", "encoder"): tile_first_conv(enc, 2)}
    params, stats = dict(state["params"]), dict(state["batch_stats"])
    for (net, part), var in pieces.items():
        if net not in params or part not in params[net]:
            continue   # no pose network (ground-truth poses) or the PoseCNN: nothing to put there
        where = f"{path}:{net}/{part}"
        params[net] = dict(params[net])
        params[net][part] = graft(params[net][part], var["params"], where)
        if var.get("batch_stats"):
            stats[net] = dict(stats[net])
            stats[net][part] = graft(stats[net][part], var["batch_stats"], where)
    return {**state, "params": params, "batch_stats": stats}


# ----------------------------------------------------------------- Monodepth2 weights folders

# The files of a Monodepth2 weights folder (models/weights_N), in the order they are read;
# each as .pth / .pt (PyTorch, read with weights_only=True) or .npz (a numpy state dict, or
# bin/convert_weights.py's converted variables).
MONODEPTH2_DEPTH_PARTS = ("encoder", "depth")
MONODEPTH2_POSE_PARTS = ("pose_encoder", "pose")
MONODEPTH2_META_FILE = "monodepth2.json"   # training size, beside converted .npz files
_WEIGHT_EXTS = (".pth", ".pt", ".npz")


def monodepth2_part(folder, name: str):
    """Path of `<folder>/<name>.pth|.pt|.npz` (the first that exists), or None."""
    for ext in _WEIGHT_EXTS:
        path = os.path.join(folder, name + ext)
        if os.path.isfile(path):
            return path
    return None


def is_monodepth2_folder(path) -> bool:
    """True for a folder holding a Monodepth2 depth model (encoder and depth weights)."""
    return os.path.isdir(path) and all(monodepth2_part(path, n) for n in MONODEPTH2_DEPTH_PARTS)


def _read_part(path: str):
    """(state dict or None, converted variables or None, metadata) of one weights file."""
    if path.endswith(".npz"):
        with np.load(path, allow_pickle=False) as data:
            keys = list(data.files)
        if keys and all(k.split("/")[0] in ("params", "batch_stats") for k in keys):
            return None, convert.load_variables(path), {}
    try:
        sd = convert.load_state_dict(path)
    except ImportError as err:
        # torch is an optional extra; its absence is the user's setup, said in one line.
        raise DataError(str(err).split(f"{path} ", 1)[-1], path) from None
    meta = {k: sd.pop(k) for k in ("height", "width", "use_stereo") if k in sd}
    return sd, None, meta


def _depth_heads(state_dict) -> int:
    """Number of disparity heads (scales) of a Monodepth2 depth.pth state dict."""
    return sum(1 for k in state_dict if k.endswith(".conv.weight") and
               k.startswith("decoder.") and int(k.split(".")[1]) >= 10)


def load_monodepth2_folder(path) -> dict:
    """A Monodepth2 weights folder as jaxdepth `Monodepth2Net` variables.

    Returns dict: 'variables' ({'params', 'batch_stats'} with 'depth' / 'encoder', 'decoder'
    and, when pose_encoder and pose are present, 'pose'), 'height', 'width' (the training
    size stored in encoder.pth, or in monodepth2.json beside converted .npz files),
    'use_stereo', 'num_layers', 'pose_num_layers' (None without pose weights), 'scales'
    and 'files' (what was read)."""
    path = os.fspath(path)
    files = {n: monodepth2_part(path, n) for n in MONODEPTH2_DEPTH_PARTS + MONODEPTH2_POSE_PARTS}
    missing = [n for n in MONODEPTH2_DEPTH_PARTS if files[n] is None]
    if missing:
        raise FileNotFoundError(f"{path}: no {' / '.join(m + '.pth' for m in missing)} (a "
                                "Monodepth2 weights folder holds encoder.pth and depth.pth)")
    has_pose = files["pose_encoder"] is not None and files["pose"] is not None
    params, stats, meta, out = {"depth": {}}, {"depth": {}}, {}, {}
    try:
        sd, var, meta = _read_part(files["encoder"])
        if var is None:
            out["num_layers"], _ = convert.infer_resnet_config(sd)
            var = convert.resnet_from_torch(sd, out["num_layers"])
        else:
            out["num_layers"] = _resnet_depth(var)
        params["depth"]["encoder"], stats["depth"]["encoder"] = var["params"], var["batch_stats"]
        sd, var, _ = _read_part(files["depth"])
        if var is None:
            scales = tuple(range(_depth_heads(sd)))
            var = convert.depth_decoder_from_torch(sd, scales)
        else:
            scales = tuple(sorted(int(k[len("head_"):]) for k in var["params"]
                                  if k.startswith("head_")))
        params["depth"]["decoder"] = var["params"]
        if has_pose:
            sd, var, _ = _read_part(files["pose_encoder"])
            if var is None:
                out["pose_num_layers"], _ = convert.infer_resnet_config(sd)
                var = convert.resnet_from_torch(sd, out["pose_num_layers"], num_input_images=2)
            else:
                out["pose_num_layers"] = _resnet_depth(var)
            params["pose"] = {"encoder": var["params"]}
            stats["pose"] = {"encoder": var["batch_stats"]}
            sd, var, _ = _read_part(files["pose"])
            params["pose"]["decoder"] = (convert.pose_decoder_from_torch(sd) if var is None
                                         else var)["params"]
    except DataError:
        raise
    except ValueError as err:
        raise ValueError(f"{path}: not a Monodepth2 model jaxdepth can load: {err}") from None
    if not meta:
        meta_file = os.path.join(path, MONODEPTH2_META_FILE)
        if os.path.isfile(meta_file):
            with open(meta_file) as f:
                meta = json.load(f)
    if "height" not in meta or "width" not in meta:
        raise ValueError(f"{files['encoder']}: no training size (height / width); Monodepth2's "
                         f"encoder.pth stores it: convert the .pth folder again with "
                         f"bin/convert_weights.py, which writes {MONODEPTH2_META_FILE}")
    out.update(variables={"params": params, "batch_stats": stats},
               height=int(np.asarray(meta["height"])), width=int(np.asarray(meta["width"])),
               use_stereo=bool(np.asarray(meta.get("use_stereo", False))),
               pose_num_layers=out.get("pose_num_layers"), scales=scales,
               files=[f for f in files.values() if f])
    return out


def _resnet_depth(variables) -> int:
    """ResNet depth of converted `ResnetEncoder` variables, from its block names / layout."""
    names = variables["params"]
    blocks = tuple(len({k for k in names if k.startswith(f"layer{s}_")}) for s in range(1, 5))
    bottleneck = any("conv3" in v for k, v in names.items() if k.startswith("layer"))
    for n, (layout, is_bottleneck) in RESNET_LAYOUTS.items():
        if tuple(layout) == blocks and bottleneck == is_bottleneck:
            return n
    raise ValueError(f"encoder with blocks per stage {blocks} matches no ResNet")
