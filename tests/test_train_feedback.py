"""What `bin/train.py` tells its user: the block before the first step, the compile
announcements (first step and phase switch), images/s without compile time, and the one
warning when the predicted depth collapses (`jaxdepth.training.collapse`)."""
from __future__ import annotations

import re
import struct
import subprocess
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdepth.training import collapse
from training_fixtures import (BATCH, HEIGHT, POSE_FLAG, REPO, WIDTH, make_dataset,
                               subprocess_env)

MIN_DEPTH, MAX_DEPTH = 0.1, 100.0


def _sigmoid_of_depth(depth):
    """The sigmoid value whose scaled disparity is 1 / depth (Monodepth2's disp_to_depth,
    solved for the sigmoid), in float64 numpy."""
    lo, hi = 1.0 / MAX_DEPTH, 1.0 / MIN_DEPTH
    return (1.0 / np.asarray(depth, np.float64) - lo) / (hi - lo)


def _stats(sig):
    sig = jnp.asarray(np.asarray(sig, np.float32)[..., None])
    return {k: float(v) for k, v in
            collapse.disparity_stats(sig, MIN_DEPTH, MAX_DEPTH).items()}


def test_constant_map_is_collapsed():
    stats = _stats(np.full((2, 16, 24), 0.37))
    assert stats["disp_at_min"] == 0.0 and stats["disp_at_max"] == 0.0
    assert stats["disp_log_std"] < 1e-5  # float32 rounding of the mean, not spread
    assert "constant depth" in collapse.collapse_reason(stats)


def test_map_at_a_bound_is_collapsed():
    at_far = np.zeros((2, 16, 24))          # sigmoid 0: disparity 1/max_depth everywhere
    stats = _stats(at_far)
    assert stats["disp_at_min"] == 1.0 and stats["disp_at_max"] == 0.0
    assert "maximum depth" in collapse.collapse_reason(stats)
    at_near = np.ones((2, 16, 24))
    at_near[:, :1, :1] = 0.5                 # 1 pixel of 384 off the bound: still collapsed
    stats = _stats(at_near)
    assert stats["disp_at_max"] == pytest.approx(383 / 384)
    assert "minimum depth" in collapse.collapse_reason(stats)


def test_watch_warns_once_says_when_the_depth_comes_back_and_warns_again_after():
    """A run that collapses, stays there, leaves it (as seed 1 of the README's 504-step
    Monodepth2 with the learning-rate warm-up did, steps 60-80) and collapses again."""
    alive = _stats(np.linspace(0.2, 0.8, 2 * 16 * 24).reshape(2, 16, 24))
    near = _stats(np.ones((2, 16, 24)))
    assert collapse.collapse_reason(alive) is None
    watch = collapse.CollapseWatch(hint="HINT")
    said = [watch.update(step, stats) for step, stats in
            [(10, alive), (20, near), (30, near), (40, alive), (50, alive), (60, near), (70, {})]]
    assert said[0] is None and said[2] is None and said[4] is None and said[6] is None
    assert said[1] == collapse.collapse_warning(20, collapse.collapse_reason(near), "HINT")
    assert said[1].startswith("WARNING: depth collapse at step 20: 100% of pixels at the "
                              "minimum depth") and said[1].endswith(" HINT")
    assert said[3].startswith("step 40: the depth left the collapse warned about at step 20")
    assert f"{alive['disp_log_std']:.2g}" in said[3] and "0% / 0%" in said[3]
    assert said[5].startswith("WARNING: depth collapse at step 60")
    assert watch.collapsed   # stats without the statistics (70) change nothing


def test_healthy_map_statistics_match_numpy():
    rng = np.random.default_rng(0)
    # A road scene: depth grows towards the horizon, noise on top, the top 25 % rows sky
    # (pinned at the far bound, as a trained KITTI model predicts it).
    rows = np.linspace(60.0, 2.0, 16)[:, None] * np.exp(rng.normal(0, 0.1, (3, 16, 24)))
    depth = np.where(np.arange(16)[:, None] < 4, MAX_DEPTH, rows)
    sig = _sigmoid_of_depth(depth)
    stats = _stats(sig)
    # independent expectations: log-disparity is -log(depth), so its spread is log depth's
    expected_std = np.mean([np.std(np.log(d)) for d in depth])
    assert stats["disp_log_std"] == pytest.approx(expected_std, rel=1e-4)
    assert stats["disp_at_min"] == pytest.approx(0.25)
    assert stats["disp_at_max"] == 0.0
    assert collapse.collapse_reason(stats) is None


def test_bound_tolerance_edges():
    tol = collapse.BOUND_TOL   # relative to the bound's disparity
    depth = np.full((1, 4, 4), 5.0)
    depth[0, 0, :2] = MAX_DEPTH / (1 + 0.5 * tol), MAX_DEPTH / (1 + 2 * tol)  # in / out (far)
    depth[0, 1, :2] = MIN_DEPTH / (1 - 0.5 * tol), MIN_DEPTH / (1 - 2 * tol)  # in / out (near)
    depth[0, 2, 0] = 0.6 * MAX_DEPTH   # far, but not at the bound (60 m of 100 m)
    stats = _stats(_sigmoid_of_depth(depth))
    assert stats["disp_at_min"] == pytest.approx(1 / 16)
    assert stats["disp_at_max"] == pytest.approx(1 / 16)


class _Outputs(NamedTuple):
    disps: tuple


def test_statistics_do_not_touch_the_loss_or_its_gradient():
    def objective(outputs, batch, key):
        d = outputs.disps[0]
        return jnp.mean((d - batch) ** 2) + jnp.mean(jnp.abs(jnp.diff(d, axis=2))), {"n": 1.0}

    wrapped = collapse.with_disparity_stats(objective, MIN_DEPTH, MAX_DEPTH)
    d = jax.random.uniform(jax.random.key(0), (2, 8, 12, 1))
    target = jax.random.uniform(jax.random.key(1), (2, 8, 12, 1))

    def loss(fn, x):
        return fn(_Outputs((x,)), target, None)[0]

    g_plain = jax.grad(lambda x: loss(objective, x))(d)
    g_wrapped = jax.grad(lambda x: loss(wrapped, x))(d)
    np.testing.assert_array_equal(np.asarray(g_plain), np.asarray(g_wrapped))
    l_wrapped, aux = wrapped(_Outputs((d,)), target, None)
    assert float(l_wrapped) == float(objective(_Outputs((d,)), target, None)[0])
    assert set(collapse.STAT_NAMES) <= set(aux) and aux["n"] == 1.0


def _scalars(tb_dir):
    """{tag: {step: value}} from tensorboardX event files (TFRecord: length, crc, Event)."""
    from tensorboardX.proto import event_pb2

    out = {}
    for path in sorted(tb_dir.glob("events.out.tfevents.*")):
        data = path.read_bytes()
        pos = 0
        while pos < len(data):
            (n,) = struct.unpack("<Q", data[pos:pos + 8])
            event = event_pb2.Event.FromString(data[pos + 12:pos + 12 + n])
            pos += 12 + n + 4
            for v in event.summary.value:
                out.setdefault(v.tag, {})[event.step] = v.simple_value
    return out


def test_cli_reports_data_devices_compiles_and_one_collapse_warning(tmp_path):
    """A run that starts collapsed: --init_depth next to --max_depth pins the sigmoid at ~1e-6
    (every pixel at the far bound, where its gradient vanishes), with the automask warm-up
    for one epoch (3 steps), so the 4 steps cross a phase switch."""
    data = make_dataset(tmp_path / "data")
    run_dir = tmp_path / "run"
    args = [sys.executable, "bin/train.py", "--dataset=synthetic", f"--data_path={data}",
            "--img_ext=.png", f"--height={HEIGHT}", f"--width={WIDTH}", f"--batch_size={BATCH}",
            "--num_threads=1", POSE_FLAG, "--num_epochs=50", "--scheduler_step_size=40",
            "--max_steps=4",
            f"--run_dir={run_dir}", "--log_every=1", "--image_every=0", "--val_every=0",
            "--checkpoint_every=1000", "--automask_warmup_epochs=1", "--init_depth=99.9",
            "--progress=true"]
    res = subprocess.run(args, capture_output=True, text=True, cwd=REPO, env=subprocess_env(),
                         timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    out = res.stdout
    header = out[:out.index("compiling the train step")]
    assert "--method=monodepth2" in header and f"{HEIGHT}x{WIDTH}" in header
    assert re.search(r"data: .*train_files\.txt: 6 samples, 3 steps per epoch at "
                     rf"--batch_size={BATCH}", header), header
    assert re.search(r"devices: 1 x cpu, 1 process", header), header
    assert "from step 1: automask warm-up" in header and "from step 4: automask on" in header
    assert re.search(r"step 1: compiled and ran in [\d.]+ s", out), out
    assert "step 4: automask on: compiling its train step" in out
    assert re.search(r"step 4: compiled and ran in [\d.]+ s \(automask on\)", out), out
    warnings = [line for line in out.splitlines() if "depth collapse" in line]
    assert len(warnings) == 1, out
    assert warnings[0].startswith("WARNING: depth collapse at step 1: 100% of pixels at the "
                                  "maximum depth"), warnings[0]
    assert "--learning_rate" in warnings[0] and "--automask_warmup_epochs" in warnings[0]
    assert "--disp_restoring_bound=12" in warnings[0]   # Monodepth2's own hint
    # the progress bar (stderr) said "compiling" and, after the warning, "depth collapsed"
    assert "train: compiling (automask warm-up, no automask)" in res.stderr
    assert "train: compiling (automask on)" in res.stderr
    assert "train [depth collapsed]" in res.stderr
    scalars = _scalars(run_dir / "tb")
    # images/s only for steps that ran a compiled step: not 1 and 4, which compiled
    assert sorted(scalars["train/images_per_s"]) == [2, 3]
    assert sorted(scalars["train/disp_at_min"]) == [1, 2, 3, 4]
    assert min(scalars["train/disp_at_min"].values()) > 0.95


def test_phase_labels_name_the_switch():
    from jaxdepth import methods
    from jaxdepth.config import Config, replace

    cfg = replace(Config(), loss=dict(method="manydepth", automask_warmup_epochs=1),
                  multiframe=dict(freeze_teacher_epoch=2), optim=dict(num_epochs=5))
    assert methods.get(cfg).phase_labels([0, 10, 20], 10) == [
        "automask warm-up, no automask", "automask on", "teacher and pose network frozen"]
    assert methods.get(Config()).phase_labels([0], 10) == ["training"]
