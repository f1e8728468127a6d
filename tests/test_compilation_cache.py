"""The persistent compilation cache of bin/train.py: where --compilation_cache puts it, and a
rerun of the same config compiling nothing new."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from jaxdepth.training.loop import compilation_cache_dir
from training_fixtures import (BATCH, HEIGHT, POSE_FLAG, REPO, WIDTH, make_dataset,
                               subprocess_env)


def test_cache_folder_follows_the_flag_jax_and_xdg():
    home = os.path.expanduser("~")
    assert compilation_cache_dir("auto", environ={}) == f"{home}/.cache/jaxdepth/xla"
    assert compilation_cache_dir("auto", environ={"XDG_CACHE_HOME": "/c"}) == "/c/jaxdepth/xla"
    # a folder jax already has (JAX_COMPILATION_CACHE_DIR, or set by the caller) wins over auto
    assert compilation_cache_dir("auto", "/jax", environ={"XDG_CACHE_HOME": "/c"}) == "/jax"
    assert compilation_cache_dir("~/x", "/jax") == f"{home}/x"
    for off in ("off", "", "false", "none"):
        assert compilation_cache_dir(off, "/jax") == ""


@pytest.mark.slow
def test_rerun_of_the_same_config_adds_nothing_to_the_cache(tmp_path):
    data = make_dataset(tmp_path / "data")
    cache = tmp_path / "xla"

    def train(run_dir, *extra):
        args = [sys.executable, "bin/train.py", "--dataset=synthetic", f"--data_path={data}",
                "--img_ext=.png", f"--height={HEIGHT}", f"--width={WIDTH}",
                f"--batch_size={BATCH}", "--num_threads=1", POSE_FLAG, "--max_steps=1",
                "--val_every=0",
                "--image_every=0", "--progress=false", f"--run_dir={tmp_path / run_dir}", *extra]
        res = subprocess.run(args, capture_output=True, text=True, cwd=REPO,
                             env=subprocess_env(), timeout=600)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
        return res.stdout

    out = train("a", f"--compilation_cache={cache}")
    assert f"seconds when {cache} holds it" in out
    first = sorted(os.listdir(cache))
    assert first                                   # the train step (and more) were stored
    train("b", f"--compilation_cache={cache}")
    assert sorted(os.listdir(cache)) == first      # every compile of the rerun was a hit
    off = train("c", "--compilation_cache=off")
    assert "holds it" not in off
