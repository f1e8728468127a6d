"""Shared tiny synthetic dataset and training config for the training-system tests.

One dataset per test session (3 short sequences at 192x64); every training test uses the same
64x96, batch-2 configuration so the compiled step is shared through the persistent
compilation cache. Its pose network is the demo's PoseCNN (configs/synthetic.flags,
--pose_num_layers=0): the train step compiles in about 2/3 of the time it takes with the
ResNet-18 pose encoder (20 s against 29 s, and 34 s against 47 s to a first step).
"""
from __future__ import annotations

import os
import pathlib

from jaxdepth.config import Config, replace

REPO = pathlib.Path(__file__).resolve().parents[1]
HEIGHT, WIDTH, BATCH = 64, 96, 2
POSE_FLAG = "--pose_num_layers=0"     # the CLI tests' spelling of tiny_config's pose network


def make_dataset(root: pathlib.Path) -> pathlib.Path:
    from jaxdepth.data.synthetic import driving as synthetic

    if not (root / "splits" / "train_files.txt").is_file():
        synthetic.write_driving_dataset(str(root), num_sequences=3, frames_per_sequence=8,
                                        width=192, height=64, seed=0, jpg=False,
                                        val_sequences=1, test_sequences=1, progress=False)
    return root


def tiny_config(data_root, run_dir, **overrides) -> Config:
    cfg = replace(
        Config(),
        data=dict(dataset="synthetic", data_path=str(data_root), img_ext=".png",
                  height=HEIGHT, width=WIDTH, num_threads=1),
        model=dict(pose_num_layers=0),
        optim=dict(batch_size=BATCH, num_epochs=50, scheduler_step_size=40),
        run=dict(run_dir=str(run_dir), log_every=1, image_every=0, val_every=0,
                 checkpoint_every=1000, keep_checkpoints=2, progress=False),
    )
    return replace(cfg, **overrides) if overrides else cfg


def subprocess_env(**extra) -> dict:
    env = dict(os.environ)
    env.setdefault("JAX_PLATFORMS", "cpu")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(REPO / ".jax_cache"))
    env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
    env.update(extra)
    return env
