"""Every bin/ entry on tiny synthetic data, as a user runs them: flags and flagfiles, a run
killed with SIGKILL and resumed, evaluation with baselines, inference, GT export."""
from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from training_fixtures import (BATCH, HEIGHT, POSE_FLAG, REPO, WIDTH, make_dataset,
                               subprocess_env)

PY = sys.executable


def run(args, timeout=600, **kw):
    return subprocess.run([PY] + [str(a) for a in args], capture_output=True, text=True,
                          cwd=REPO, env=subprocess_env(), timeout=timeout, **kw)


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("synthetic_cli"))


def tiny_flags(data_root, run_dir, max_steps):
    # the same shapes and schedule as tests/training_fixtures.tiny_config (shared compiles)
    return ["bin/train.py", "--dataset=synthetic", f"--data_path={data_root}", "--img_ext=.png",
            f"--height={HEIGHT}", f"--width={WIDTH}", f"--batch_size={BATCH}", "--num_threads=1",
            POSE_FLAG, "--num_epochs=50", "--scheduler_step_size=40", f"--max_steps={max_steps}",
            f"--run_dir={run_dir}", "--log_every=1", "--image_every=2", "--val_every=0",
            "--checkpoint_every=2", "--keep_checkpoints=2", "--progress=false"]


def test_bad_flags_name_the_flag(data_root, tmp_path):
    res = run(tiny_flags(data_root, tmp_path / "r", 1) + ["--height=100"])
    assert res.returncode != 0 and "--height=100" in res.stderr and "32" in res.stderr
    res = run(tiny_flags(data_root, tmp_path / "r", 1) + ["--batchsize=3"])
    assert res.returncode != 0 and "batchsize" in res.stderr
    res = run(tiny_flags(data_root, tmp_path / "r", 1) + ["--method=nope"])
    assert res.returncode != 0 and "--method=nope" in res.stderr


def test_flagfile_values_and_overrides():
    code = ("from jaxdepth.config import flags as F; F.define_train_flags(); "
            "F.FLAGS(['t', '--flagfile', 'configs/kitti.flags', '--batch_size', '4']); "
            "c = F.config_from_flags(); "
            "print(c.optim.batch_size, c.data.height, c.data.width, c.data.split, "
            "c.optim.num_epochs, c.optim.scheduler_step_size, c.data.frame_ids)")
    res = run(["-c", code])
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["4", "192", "640", "eigen_zhou", "20", "15", "(0,", "-1,", "1)"]


def test_training_and_evaluation_commands_start_without_the_mesh_libraries():
    # trimesh and scipy.stats (~1.3 s of a command's start) are for the mesh commands only
    code = ("import sys; heavy = ('trimesh', 'scipy.stats'); "
            "from jaxdepth.evaluation import commands; "
            "print([m for m in heavy if m in sys.modules]); "
            "from jaxdepth.evaluation import recon_commands; "
            "print([m for m in heavy if m in sys.modules])")
    res = run(["-c", code])
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.split("\n")[:2] == ["[]", "['trimesh', 'scipy.stats']"], res.stdout


def test_killed_run_resumes_then_evaluate_and_infer(data_root, tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([PY] + tiny_flags(data_root, run_dir, 200), cwd=REPO,
                            env=subprocess_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    ckpts = run_dir / "checkpoints"
    deadline = time.time() + 600
    while time.time() < deadline and proc.poll() is None:
        steps = [int(d) for d in os.listdir(ckpts) if d.isdigit()] if ckpts.is_dir() else []
        if steps and max(steps) >= 4:
            break
        time.sleep(0.5)
    assert proc.poll() is None, proc.stdout.read()[-3000:]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = max(int(d) for d in os.listdir(ckpts) if d.isdigit())
    assert done >= 4
    res = run(tiny_flags(data_root, run_dir, done + 2) + ["--resume"])
    assert res.returncode == 0, res.stderr[-3000:]
    out = res.stdout + res.stderr
    assert f"resumed from step {done}" in out and f"finished at step {done + 2}" in out
    assert (run_dir / "flags.txt").read_text().count("--resume=True") == 1

    test_split = data_root / "splits" / "test_files.txt"
    res = run(["bin/evaluate.py", f"--checkpoint={run_dir}", f"--data_path={data_root}",
               f"--split_file={test_split}", "--scaling=both", "--baselines",
               f"--train_split_file={data_root / 'splits' / 'train_files.txt'}",
               f"--output={tmp_path / 'eval.json'}", "--moving_objects"])
    assert res.returncode == 0, res.stderr[-3000:]
    for row in ("model (median scaling)", "model (none scaling)", "constant depth (median)",
                "mean training depth (median)", "moving objects", "static scene",
                "frames with moving objects (median)"):
        assert row in res.stdout
    import json

    rows = json.loads((tmp_path / "eval.json").read_text())
    n_test = len(test_split.read_text().split("\n")) - 1
    assert rows["model (median scaling)"]["num_images"] == n_test

    images = sorted((data_root).glob("*/*_sync/image_02/data/*.png"))[:2]
    img_dir = tmp_path / "imgs"
    img_dir.mkdir()
    for p in images:
        (img_dir / p.name).write_bytes(p.read_bytes())
    res = run(["bin/infer.py", img_dir, f"--checkpoint={run_dir}",
               f"--output_dir={tmp_path / 'out'}"])
    assert res.returncode == 0, res.stderr[-3000:]
    import cv2

    for p in images:
        depth = np.load(tmp_path / "out" / (p.stem + "_depth.npy"))
        assert depth.shape == cv2.imread(str(p)).shape[:2]
        assert np.all(np.isfinite(depth)) and depth.min() > 0
        assert (tmp_path / "out" / (p.stem + "_disp.png")).is_file()


def test_infer_and_evaluate_fail_clearly_on_missing_inputs(tmp_path):
    res = run(["bin/infer.py", tmp_path / "nothing", f"--checkpoint={tmp_path}"])
    assert res.returncode != 0 and "nothing" in res.stderr
    res = run(["bin/evaluate.py", f"--checkpoint={tmp_path / 'norun'}", "--data_path=x",
               "--split=eigen"])
    assert res.returncode != 0 and "norun" in res.stderr


# A flag each script defines itself (--help lists it; absl's own, e.g. --undefok, only
# --helpfull).
OWN_FLAG = {"train.py": "--batch_size", "evaluate.py": "--ext_disp_to_eval",
            "evaluate_pose.py": "--checkpoint", "infer.py": "--output_dir",
            "export_gt_depth.py": "--split_file", "make_synthetic.py": "--kind",
            "convert_weights.py": "--input", "reconstruct.py": "--scene",
            "precompute_superpixels.py": "--data_path", "demo_core.py": "--downsample",
            "probe_posterior.py": "--max_images", "plane_sweep.py": "--strides",
            "compare_reconstructions.py": "--inputs"}


@pytest.mark.parametrize("script", sorted(p.name for p in (REPO / "bin").glob("*.py")))
def test_help_lists_the_scripts_own_flags_and_exits_0(script):
    assert script in OWN_FLAG, f"bin/{script}: add it to OWN_FLAG"
    res = run([f"bin/{script}", "--help"], timeout=120)
    assert res.returncode == 0, res.stderr
    assert OWN_FLAG[script] in res.stdout and "--verbose" in res.stdout
    assert "--undefok" not in res.stdout          # absl's flags only under --helpfull
    full = run([f"bin/{script}", "--helpfull"], timeout=120)
    assert full.returncode == 0 and "--undefok" in full.stdout
