"""Faults around checkpoints, driven through bin/ as a user runs them on tiny synthetic data:
a diverged run names a checkpoint that really is good, damaged checkpoints are named and
skipped (--resume) or refused (evaluate / infer), and a run directory changes only once the new
run has validated its flags, built its data and compiled its first step.

One base run (steps 2 and 4 saved) is trained once per module; every test works on a copy.
"""
from __future__ import annotations

import glob
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from training_fixtures import (BATCH, HEIGHT, POSE_FLAG, REPO, WIDTH, make_dataset,
                               subprocess_env)

PY = sys.executable


def run(args, timeout=600):
    return subprocess.run([PY] + [str(a) for a in args], capture_output=True, text=True,
                          cwd=REPO, env=subprocess_env(), timeout=timeout)


def train_args(data_root, run_dir, max_steps, *extra):
    # the shapes and schedule of tests/training_fixtures.tiny_config (a shared compiled step);
    # a flag given again in `extra` overrides these (absl keeps the last value)
    return ["bin/train.py", "--dataset=synthetic", f"--data_path={data_root}", "--img_ext=.png",
            f"--height={HEIGHT}", f"--width={WIDTH}", f"--batch_size={BATCH}", "--num_threads=1",
            POSE_FLAG, "--num_epochs=50", "--scheduler_step_size=40", f"--max_steps={max_steps}",
            f"--run_dir={run_dir}", "--log_every=1", "--image_every=0", "--val_every=0",
            "--checkpoint_every=2", "--keep_checkpoints=3", "--progress=false", *extra]


def error_line(res, script="train.py"):
    """The one line a refused command prints: the last of stderr, with no traceback."""
    assert res.returncode == 2, res.stdout[-2000:] + res.stderr[-3000:]
    assert "Traceback" not in res.stderr, res.stderr[-3000:]
    line = res.stderr.strip().splitlines()[-1]
    assert line.startswith(f"{script}: "), res.stderr[-3000:]
    return line


def only_line(res, script="train.py"):
    """`error_line`, and nothing else on stderr (refused before any work)."""
    line = error_line(res, script)
    assert res.stderr.strip() == line, res.stderr[-3000:]
    return line


def steps_in(run_dir, sub="checkpoints"):
    d = os.path.join(run_dir, sub)
    return sorted(int(n) for n in os.listdir(d) if n.isdigit()) if os.path.isdir(d) else []


def snapshot(run_dir):
    """{relative path: sha256} of every file under run_dir: what 'unchanged' means."""
    out = {}
    for path in glob.glob(os.path.join(run_dir, "**"), recursive=True):
        if os.path.isfile(path):
            with open(path, "rb") as f:
                out[os.path.relpath(path, run_dir)] = hashlib.sha256(f.read()).hexdigest()
    return out


def largest_file(folder):
    files = [p for p in glob.glob(os.path.join(folder, "**"), recursive=True) if os.path.isfile(p)]
    return max(files, key=os.path.getsize)


def flip_bytes(path):
    data = bytearray(open(path, "rb").read())
    for i in range(len(data) // 3, min(len(data), len(data) // 3 + 256)):
        data[i] ^= 0xFF
    open(path, "wb").write(bytes(data))


def truncate(path):
    data = open(path, "rb").read()
    open(path, "wb").write(data[: len(data) // 2])


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("synthetic_faults"))


@pytest.fixture(scope="module")
def base_run(data_root, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("faults") / "base"
    res = run(train_args(data_root, run_dir, 4))
    assert res.returncode == 0, res.stderr[-3000:]
    assert steps_in(run_dir) == [2, 4]
    return run_dir


@pytest.fixture
def run_copy(base_run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(base_run, dst)
    return dst


@pytest.fixture
def images(data_root, tmp_path):
    folder = tmp_path / "images"
    folder.mkdir()
    for p in sorted(data_root.glob("*/*_sync/image_02/data/*.png"))[:1]:
        shutil.copy(p, folder / p.name)
    return folder


# ----------------------------------------------------------------------------- 1: divergence

def test_divergence_sets_the_poisoned_state_aside_and_resumes_from_a_good_one(
        data_root, run_copy, tmp_path):
    # learning rate 1e3 from step 4: step 5's update is computed from finite numbers, so its
    # state is finite (and saved), but blown up: step 6, computed on it, is NaN
    res = run(train_args(data_root, run_copy, 10, "--resume", "--learning_rate=1000",
                         "--checkpoint_every=1"))
    line = error_line(res)
    assert "non-finite loss" in line and "at step 6" in line, line
    assert "last good checkpoint is step 4" in line and "--resume" in line, line
    assert steps_in(run_copy) == [2, 4]
    assert (run_copy / "checkpoints" / "5.nonfinite").is_dir()

    # the state set aside is the poisoned one: resumed from, it diverges at once at any rate
    poisoned = tmp_path / "poisoned"
    shutil.copytree(run_copy, poisoned)
    os.rename(poisoned / "checkpoints" / "5.nonfinite", poisoned / "checkpoints" / "5")
    res = run(train_args(data_root, poisoned, 6, "--resume"))
    assert "at step 6" in error_line(res)

    # the one named good resumes with a lower rate (the default 1e-4) and trains on
    res = run(train_args(data_root, run_copy, 5, "--resume"))
    assert res.returncode == 0, res.stderr[-3000:]
    assert "resumed from step 4" in res.stdout and "finished at step 5" in res.stdout
    assert steps_in(run_copy) == [2, 4, 5]


def test_divergence_before_any_good_checkpoint_says_so_and_resume_is_refused(data_root,
                                                                            tmp_path):
    run_dir = tmp_path / "fresh"
    res = run(train_args(data_root, run_dir, 6, "--learning_rate=1000", "--checkpoint_every=1"))
    line = error_line(res)
    # step 1's state (the only one saved) gave the NaN of step 2
    assert "at step 2" in line and "no good checkpoint" in line, line
    assert "step None" not in line and "Resume with --resume" not in line, line
    assert steps_in(run_dir) == [] and (run_dir / "checkpoints" / "1.nonfinite").is_dir()

    res = run(train_args(data_root, run_dir, 6, "--resume"))
    line = only_line(res)
    assert "--resume" in line and "no checkpoint" in line, line
    assert steps_in(run_dir) == []


# ----------------------------------------------------------------------------- 5: damaged files

CORRUPTIONS = {
    # the largest file under the step folder: an array chunk of the train state
    "flipped_bytes": lambda step: flip_bytes(largest_file(step / "state")),
    "truncated_array_file": lambda step: truncate(largest_file(step / "state")),
    "truncated_metadata_json": lambda step: truncate(step / "meta" / "metadata"),
}


@pytest.mark.parametrize("kind", sorted(CORRUPTIONS))
def test_damaged_checkpoint_is_refused_by_infer_and_evaluate_and_skipped_by_resume(
        kind, data_root, run_copy, images, tmp_path):
    CORRUPTIONS[kind](run_copy / "checkpoints" / "4")

    if kind != "truncated_metadata_json":
        out = tmp_path / "depth"
        line = only_line(run(["bin/infer.py", images, f"--checkpoint={run_copy}",
                              f"--output_dir={out}"]), "infer.py")
        assert "checkpoint step 4" in line and str(run_copy / "checkpoints" / "4") in line, line
        assert not glob.glob(str(out / "*_depth.npy"))
    if kind != "truncated_array_file":
        line = only_line(run(["bin/evaluate.py", f"--checkpoint={run_copy}",
                              f"--data_path={data_root}",
                              f"--split_file={data_root / 'splits' / 'test_files.txt'}"]),
                         "evaluate.py")
        assert "checkpoint step 4" in line, line

    # --resume: a warning naming step 4 and its file, then on from step 2 (no step to run)
    res = run(train_args(data_root, run_copy, 2, "--resume"))
    assert res.returncode == 0, res.stderr[-3000:]
    warnings = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and "checkpoint step 4" in warnings[0], res.stderr[-3000:]
    expect_file = "meta/metadata" if kind == "truncated_metadata_json" else "state/"
    assert f"checkpoints/4/{expect_file}" in warnings[0], warnings[0]
    assert "resumed from step 2" in res.stdout and "finished at step 2" in res.stdout
    assert steps_in(run_copy) == [2] and (run_copy / "checkpoints" / "4.corrupt").is_dir()


def test_checkpoint_without_integrity_record_restores_with_a_warning(run_copy, images,
                                                                      tmp_path):
    for record in glob.glob(str(run_copy / "checkpoints" / "*" / "integrity.json")):
        os.remove(record)
    res = run(["bin/infer.py", images, f"--checkpoint={run_copy}",
               f"--output_dir={tmp_path / 'depth'}"])
    assert res.returncode == 0, res.stderr[-3000:]
    assert "no integrity record" in res.stderr and "checkpoints/4" in res.stderr
    assert len(glob.glob(str(tmp_path / "depth" / "*_depth.npy"))) == 1


@pytest.mark.slow
def test_records_are_written_atomically_and_only_for_completed_saves(data_root, run_copy):
    """SIGKILL at some point of a run that saves every step: every step folder with a record
    verifies against it (a record never describes a partial save), the newest has one, and
    --resume continues from it. (A folder without one can be an old step orbax was deleting.)"""
    from jaxdepth.training import checkpoint as ckpt_lib

    proc = subprocess.Popen([PY] + train_args(data_root, run_copy, 200, "--resume",
                                              "--checkpoint_every=1"),
                            cwd=REPO, env=subprocess_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None and max(steps_in(run_copy)) < 7:
        time.sleep(0.05)
    assert proc.poll() is None
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    folders = [n for n in os.listdir(run_copy / "checkpoints")]
    assert not [n for n in folders if ".integrity.json" in n]
    for step in steps_in(run_copy):
        ckpt_lib.verify_integrity(str(run_copy / "checkpoints" / str(step)))  # raises if not
    done = max(steps_in(run_copy))
    assert (run_copy / "checkpoints" / str(done) / "integrity.json").is_file()
    res = run(train_args(data_root, run_copy, done, "--resume"))
    assert res.returncode == 0 and f"resumed from step {done}" in res.stdout, res.stderr[-3000:]


# ----------------------------------------------------------------------------- 6: run directory

@pytest.fixture
def bad_data_flags(data_root, tmp_path):
    """Data flags that fail: in flag validation (no such folder) and only once the loaders are
    built (the split files are there, the drives are not)."""
    half = tmp_path / "splits_only"
    shutil.copytree(data_root / "splits", half / "splits")
    return [("--dataset=kitti", f"--data_path={tmp_path / 'no_such_data'}"),
            (f"--data_path={half}",)]


def test_overwrite_with_bad_data_flags_keeps_the_old_run(data_root, run_copy, bad_data_flags):
    before = snapshot(run_copy)
    for bad in bad_data_flags:
        res = run(train_args(data_root, run_copy, 1, "--overwrite", *bad))
        only_line(res)
        assert snapshot(run_copy) == before, bad


def test_failed_start_writes_nothing(data_root, tmp_path, bad_data_flags):
    for bad in [("--method=nope",)] + bad_data_flags:
        run_dir = tmp_path / "new"
        res = run(train_args(data_root, run_dir, 1, *bad))
        only_line(res)
        assert not run_dir.exists() or not any(run_dir.iterdir()), bad


def test_resume_with_another_method_is_refused_before_anything_is_written(data_root, run_copy):
    before = snapshot(run_copy)
    res = run(train_args(data_root, run_copy, 6, "--resume", "--method=vdn", "--num_layers=34",
                         "--pose_num_layers=34"))
    line = only_line(res)
    assert "--method=vdn" in line and "monodepth2" in line and "--num_layers=34" in line, line
    assert "--pose_num_layers=34" in line, line
    assert "--height" not in line  # only the settings that differ
    assert snapshot(run_copy) == before
    assert json.loads((run_copy / "config.json").read_text())["loss"]["method"] == "monodepth2"
