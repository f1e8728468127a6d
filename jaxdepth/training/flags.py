"""All absl flags of jaxdepth, defined once and read once into a frozen `Config`.

Every field of the `Config` sections is a flag of the same name (so ``--batch_size`` sets
``cfg.optim.batch_size``); flagfiles in ``configs/`` are lists of such flags. Tuple fields take
comma-separated values (``--frame_ids=0,-1,1``). Only `config_from_flags` reads ``FLAGS``.
"""
from __future__ import annotations

import dataclasses

from absl import flags

from jaxdepth.training import config as cfg_lib

FLAGS = flags.FLAGS

_HELP = {
    "dataset": "kitti | kitti_odom | synthetic",
    "data_path": "root of the KITTI raw tree (or where synthetic data is generated)",
    "split": "split name: a folder with train_files.txt / val_files.txt under splits/ or "
             "<data_path>/splits",
    "train_split_file": "explicit training split file (overrides --split)",
    "val_split_file": "explicit validation split file (overrides --split)",
    "height": "training image height (multiple of 32)",
    "width": "training image width (multiple of 32)",
    "frame_ids": "frames of a sample relative to the target, target first",
    "img_ext": "image extension of the dataset (.jpg or .png)",
    "num_threads": "loader threads",
    "skip_bad_samples": "skip (and count) unreadable samples instead of stopping",
    "color_jitter": "Monodepth2's colour jitter (p = 0.5, one draw per sample)",
    "flip": "horizontal flip augmentation (p = 0.5)",
    "zoom_prob": "probability of the zoom (centre-crop) augmentation",
    "synthetic_sequences": "synthetic data: number of sequences generated when absent",
    "synthetic_frames": "synthetic data: frames per sequence",
    "synthetic_width": "synthetic data: rendered width",
    "synthetic_height": "synthetic data: rendered height",
    "num_layers": "depth encoder ResNet depth (18, 34, 50)",
    "pose_num_layers": "pose encoder ResNet depth (18, 34, 50)",
    "weights_init": "ImageNet ResNet weights converted by bin/convert_weights.py; empty = scratch",
    "scales": "decoder scales used in the loss",
    "min_depth": "minimum depth of the disparity range (m)",
    "max_depth": "maximum depth of the disparity range (m)",
    "method": "training objective: monodepth2",
    "ssim_alpha": "SSIM weight in the photometric error (0 = L1 only)",
    "disparity_smoothness": "edge-aware smoothness weight",
    "automask": "Monodepth2 auto-masking of static pixels",
    "identity_noise": "std of the tie-breaking noise added to the identity errors",
    "batch_size": "global batch size (split over all devices and processes)",
    "learning_rate": "Adam learning rate",
    "num_epochs": "training epochs",
    "scheduler_step_size": "epochs before the learning rate is multiplied by --lr_decay",
    "lr_decay": "learning-rate decay factor",
    "max_steps": "stop after this many steps (0 = full schedule)",
    "run_dir": "run directory: checkpoints, logs, effective flags",
    "seed": "random seed (initialisation, data order, augmentation, noise)",
    "resume": "resume from the latest checkpoint in --run_dir",
    "log_every": "steps between scalar logs",
    "image_every": "steps between image logs",
    "val_every": "steps between validation passes (0 = never)",
    "val_batches": "validation batches per pass (0 = all)",
    "checkpoint_every": "steps between checkpoints",
    "keep_checkpoints": "number of latest checkpoints kept (plus the best)",
    "progress": "show progress bars",
    "coordinator_address": "multi-host: host:port of process 0",
    "num_processes": "multi-host: number of processes",
    "process_id": "multi-host: index of this process",
    "evaluate_after": "evaluate on the test split after training and print a table",
}

_SECTIONS = (("data", cfg_lib.DataConfig), ("model", cfg_lib.ModelConfig),
             ("loss", cfg_lib.LossConfig), ("optim", cfg_lib.OptimConfig),
             ("run", cfg_lib.RunConfig))


def _define(name, default, help_):
    if isinstance(default, bool):
        flags.DEFINE_bool(name, default, help_)
    elif isinstance(default, int):
        flags.DEFINE_integer(name, default, help_)
    elif isinstance(default, float):
        flags.DEFINE_float(name, default, help_)
    elif isinstance(default, tuple):
        flags.DEFINE_list(name, [str(v) for v in default], help_)
    else:
        flags.DEFINE_string(name, default, help_)


def define_train_flags():
    """Defines one flag per `Config` field (idempotent)."""
    for _, cls in _SECTIONS:
        for f in dataclasses.fields(cls):
            if f.name not in FLAGS:
                _define(f.name, f.default, _HELP.get(f.name, f.name))


def _int_tuple(name, values):
    try:
        return tuple(int(v) for v in values)
    except ValueError:
        raise cfg_lib.ConfigError(f"--{name}={','.join(values)}: expected integers") from None


def config_from_flags(fl=FLAGS) -> cfg_lib.Config:
    """Reads the parsed flags into a validated `Config`."""
    sections = {}
    for section, cls in _SECTIONS:
        kwargs = {}
        for f in dataclasses.fields(cls):
            value = fl[f.name].value
            if isinstance(f.default, tuple):
                value = _int_tuple(f.name, value)
            kwargs[f.name] = value
        sections[section] = cls(**kwargs)
    return cfg_lib.validate(cfg_lib.Config(**sections))


def effective_flags(fl=FLAGS) -> str:
    """The flags of jaxdepth's `Config` as a flagfile (written into the run directory)."""
    lines = []
    for _, cls in _SECTIONS:
        for f in dataclasses.fields(cls):
            v = fl[f.name].value
            if isinstance(v, list):
                v = ",".join(v)
            lines.append(f"--{f.name}={v}")
    return "\n".join(lines) + "\n"


def quiet_library_logs(fl=FLAGS):
    """Orbax logs every save / restore at INFO through absl; show warnings only unless the
    user asked for more with --verbosity."""
    from absl import logging

    if "verbosity" not in fl or not fl["verbosity"].present:
        logging.set_verbosity(logging.WARNING)
