"""Putting converted weights into a train state: ImageNet ResNets into both encoders
(`--weights_init FILE.npz`) or a whole converted Monodepth2 model folder (`--weights_init DIR`
with encoder.npz, depth.npz, pose_encoder.npz, pose.npz from `bin/convert_weights.py`).

Nothing is downloaded: the file is the user's.
"""
from __future__ import annotations

import os
from typing import Mapping

import jax
import numpy as np

from jaxdepth.models.convert import load_variables


def _graft(target: Mapping, source: Mapping, where: str):
    """A copy of `target` with every leaf of `source` put in; shapes must agree."""
    out = dict(target)
    for k, v in source.items():
        if k not in target:
            raise ValueError(f"{where}/{k}: not a parameter of the model (architecture "
                             "mismatch: check --num_layers)")
        if isinstance(v, Mapping):
            out[k] = _graft(target[k], v, f"{where}/{k}")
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
            pieces[loc] = load_variables(f)
    else:
        enc = load_variables(path)
        pieces = {("depth", "encoder"): enc, ("pose", "encoder"): tile_first_conv(enc, 2)}
    params, stats = dict(state["params"]), dict(state["batch_stats"])
    for (net, part), var in pieces.items():
        if net not in params or part not in params[net]:
            continue   # no pose network (ground-truth poses) or the PoseCNN: nothing to put there
        where = f"{path}:{net}/{part}"
        params[net] = dict(params[net])
        params[net][part] = _graft(params[net][part], var["params"], where)
        if var.get("batch_stats"):
            stats[net] = dict(stats[net])
            stats[net][part] = _graft(stats[net][part], var["batch_stats"], where)
    return {**state, "params": params, "batch_stats": stats}
