"""The files and folders that flags name, checked before any work starts: `check_files` for a
training `Config`, `require_writable` for any output path a CLI flag names.
"""
from __future__ import annotations

import os
import tempfile

from jaxdepth.config.errors import ConfigError
from jaxdepth.config.sections import SYNTHETIC_DATASETS, Config


def check_files(cfg: Config) -> Config:
    """Checks every file and folder a flag names, before any work (no data read, no state
    built); each error names the flag. Kept apart from `validate`, which is pure and also
    checks the saved config of a run whose data have moved since.

    --data_path must be a folder (synthetic datasets: absent is fine, it is generated);
    --train_split_file / --val_split_file readable non-empty files; --weights_init a file or
    a converted model folder (not needed by --resume); --teacher_checkpoint a run or
    checkpoint folder (--method=self_teaching); --run_dir writable.
    """
    d = cfg.data
    if d.dataset in SYNTHETIC_DATASETS:
        if os.path.exists(d.data_path) and not os.path.isdir(d.data_path):
            raise ConfigError(f"--data_path={d.data_path}: is a file; --dataset={d.dataset} "
                              "generates its data into a folder")
    elif not os.path.isdir(d.data_path):
        hint = (" (--dataset=synthetic_scannet generates indoor scenes in this layout)"
                if d.dataset == "scannet" else "")
        raise ConfigError(f"--data_path={d.data_path}: no such directory{hint}")
    for name in ("train_split_file", "val_split_file"):
        _require_text_file(name, getattr(d, name))
    init = cfg.model.weights_init
    if init and not cfg.run.resume and not os.path.exists(init):
        raise ConfigError(
            f"--weights_init={init}: no such file. Convert ImageNet weights you have with "
            "`python bin/convert_weights.py --input resnet18-f37072fd.pth --output "
            f"{init}` (nothing is downloaded), or pass --weights_init= to train from scratch")
    if init and not cfg.run.resume and os.path.isfile(init) and not os.access(init, os.R_OK):
        raise ConfigError(f"--weights_init={init}: not readable")
    teacher = cfg.vdn.teacher_checkpoint
    if cfg.loss.method == "self_teaching" and not os.path.isdir(teacher):
        raise ConfigError(f"--teacher_checkpoint={teacher}: no such folder; --method="
                          "self_teaching needs a trained Monodepth2 run directory or "
                          "checkpoint folder")
    require_writable("run_dir", cfg.run.run_dir, is_dir=True)
    return cfg


def _require_text_file(flag: str, path: str) -> None:
    if not path:
        return
    if not os.path.isfile(path):
        raise ConfigError(f"--{flag}={path}: no such file")
    try:
        with open(path, "rb") as fh:
            empty = not fh.read(1)
    except OSError as err:
        raise ConfigError(f"--{flag}={path}: cannot read ({err.strerror})") from None
    if empty:
        raise ConfigError(f"--{flag}={path}: the file is empty (one '<folder> <frame> <l|r>' "
                          "line per sample expected)")


def require_writable(flag: str, path: str, is_dir: bool = False) -> None:
    """ConfigError naming --flag when `path` (a file, or with is_dir a folder) could not be
    written. Probes with a temporary file in the nearest existing folder, which leaves
    nothing behind (os.access is unreliable for root and on network file systems)."""
    if not path:
        return
    if not is_dir and os.path.isdir(path):
        raise ConfigError(f"--{flag}={path}: is a folder, expected a file name")
    folder = os.path.abspath(path if is_dir else os.path.dirname(os.path.abspath(path)))
    probe = folder
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise ConfigError(f"--{flag}={path}: {probe} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as err:
        raise ConfigError(f"--{flag}={path}: cannot write in {probe} "
                          f"({err.strerror or err})") from None
