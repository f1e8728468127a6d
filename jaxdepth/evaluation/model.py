"""The one model loader of every evaluation and inference entry point: a jaxdepth run
directory or checkpoint folder (restored by `training.checkpoint.load_for_inference`, verified
against its integrity record), or a Monodepth2 weights folder (encoder.pth, depth.pth and
optionally pose_encoder.pth, pose.pth; or their .npz conversions)."""
from __future__ import annotations

import os

from jaxdepth import methods
from jaxdepth.config import Config, ConfigError, replace
from jaxdepth.methods.monodepth2 import weights_folder_config
from jaxdepth.models import pretrained
from jaxdepth.training import checkpoint as ckpt_lib


def load_model(path: str):
    """-> (config, method, variables, description) of a run directory / checkpoint folder or
    of a Monodepth2 weights folder. `description` says what was loaded (the run and its step,
    or the Monodepth2 files and their training size)."""
    if pretrained.is_monodepth2_folder(path):
        return _load_monodepth2(path)
    # verified against its integrity record: a damaged checkpoint is a CheckpointError
    state, record = ckpt_lib.load_for_inference(path)
    cfg = Config.from_dict(record["config"])
    method = methods.get(cfg)
    directory, step = ckpt_lib.find_checkpoint(path)
    step = record.get("step", step)
    which = "best" if os.path.basename(directory) == "best" else "step"
    desc = (f"checkpoint {os.path.abspath(path)}: {cfg.loss.method}, {which} {step} "
            f"({directory}), {cfg.data.width}x{cfg.data.height}")
    return cfg, method, {"params": state["params"], "batch_stats": state["batch_stats"]}, desc


def load_checkpoint(path: str):
    """-> (config, method, variables): `load_model` without the description."""
    return load_model(path)[:3]


def _load_monodepth2(path: str):
    """`load_model` for a Monodepth2 weights folder: Monodepth2's network (ResNet encoder,
    depth decoder, the separate-ResNet pose network when its weights are there) at the
    training size stored in encoder.pth (`methods.monodepth2.weights_folder_config`)."""
    info = pretrained.load_monodepth2_folder(path)
    cfg = weights_folder_config(info)
    names = ", ".join(os.path.basename(f) for f in info["files"])
    desc = (f"Monodepth2 weights {os.path.abspath(path)} ({names}): ResNet-"
            f"{info['num_layers']}, {info['width']}x{info['height']}"
            f"{', trained with stereo' if info['use_stereo'] else ''}")
    return cfg, methods.get(cfg), info["variables"], desc


def with_point_estimate(cfg: Config, point_estimate: str, method=None):
    """-> (config, method) predicting with VDN's --point_estimate (mode, median, location)
    instead of the checkpoint's; "" keeps it (and `method`, the checkpoint's, when given).
    ConfigError naming the flag for a checkpoint without a disparity posterior."""
    if not point_estimate:
        return cfg, method or methods.get(cfg)
    if cfg.loss.method != "vdn":
        raise ConfigError(f"--point_estimate={point_estimate}: only for VDN checkpoints (this "
                          f"one is --method={cfg.loss.method}, with no disparity posterior)")
    cfg = replace(cfg, vdn=dict(point_estimate=point_estimate))
    return cfg, methods.get(cfg)
