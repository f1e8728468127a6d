"""Pose evaluation: snippet chaining against a second formulation, ATE and its scale against
analytic cases and a scalar minimiser, the synthetic ground truth against the generator's own
trajectory, and bin/evaluate_pose.py end to end on a tiny checkpoint trained with the scale
terms (one short training run shared by this file)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from jaxdepth.data.synthetic import driving as synthetic
from jaxdepth.data.splits import SplitLine
from jaxdepth.evaluation import pose as ep
from jaxdepth.training import loop

from training_fixtures import REPO, make_dataset, subprocess_env, tiny_config


def _poses(rotvecs, translations):
    out = np.tile(np.eye(4), (len(translations), 1, 1))
    out[:, :3, :3] = Rotation.from_rotvec(np.asarray(rotvecs, float)).as_matrix()
    out[:, :3, 3] = translations
    return out


def _random_relative(rng, n):
    return _poses(rng.normal(scale=0.05, size=(n, 3)),
                  rng.normal(scale=0.2, size=(n, 3)) + [0, 0, 1.0])


def test_chain_positions_second_formulation():
    """p_k = p_k-1 + R_0..k-1 t_k-1: the recursion on (rotation, position) instead of 4x4
    products."""
    T = _random_relative(np.random.default_rng(0), 4)
    R, p, want = np.eye(3), np.zeros(3), [np.zeros(3)]
    for k in range(4):
        p = p + R @ T[k, :3, 3]
        R = R @ T[k, :3, :3]
        want.append(p)
    np.testing.assert_allclose(ep.chain_positions(T), np.array(want), atol=1e-12)


def test_perfect_prediction_up_to_scale_gives_zero_ate():
    gt = _random_relative(np.random.default_rng(1), 7)
    c = 0.3
    pred = gt.copy()
    pred[:, :3, 3] *= c
    err = ep.pose_errors(gt, pred)
    assert err["ate"].shape == (7,)
    np.testing.assert_allclose(err["ate"], 0.0, atol=1e-12)
    np.testing.assert_allclose(err["scale"], 1 / c, rtol=1e-12)
    np.testing.assert_allclose(err["ratio"], c, rtol=1e-12)
    # without the scale: the prediction is c * gt, so the error is (1 - c) |gt| over N
    for i in range(7):
        g = ep.chain_positions(gt[i:i + 4])
        assert err["ate_metric"][i] == pytest.approx(
            (1 - c) * np.sqrt(np.sum(g ** 2)) / len(g), rel=1e-12)


def test_known_perturbation_analytic_value():
    """Straight 1 m steps; the prediction steps 1 m sideways in its last transform."""
    gt = _poses(np.zeros((4, 3)), [[0, 0, 1.0]] * 4)
    pred = _poses(np.zeros((4, 3)), [[0, 0, 1.0]] * 3 + [[1.0, 0, 1.0]])
    ate, s = ep.snippet_ate(ep.chain_positions(gt), ep.chain_positions(pred))
    # gt z = 0..4; pred adds x = 1 at the last point: s = 30 / 31, residual 930 / 961
    assert s == pytest.approx(30 / 31, rel=1e-12)
    assert ate == pytest.approx(np.sqrt(930 / 961) / 5, rel=1e-12)
    err = ep.pose_errors(gt, pred)
    assert err["ate"][0] == pytest.approx(ate, rel=1e-12)
    assert err["ate_metric"][0] == pytest.approx(1.0 / 5, rel=1e-12)


def test_scale_is_the_least_squares_minimiser():
    rng = np.random.default_rng(2)
    for _ in range(5):
        g, p = rng.normal(size=(5, 3)), rng.normal(size=(5, 3)) * 3 + 1

        def ate(s):
            q = p - p[0] + g[0]
            return np.sqrt(np.sum((s * q - g) ** 2)) / 5

        best = minimize_scalar(ate, bounds=(-10, 10), method="bounded",
                               options={"xatol": 1e-10})
        got, s = ep.snippet_ate(g, p)
        assert s == pytest.approx(best.x, abs=1e-6)
        assert got == pytest.approx(best.fun, rel=1e-9)
        assert ep.snippet_ate(g, p, scale=1.0)[0] == pytest.approx(ate(1.0), rel=1e-12)


def test_last_snippets_are_shorter_as_in_the_reference():
    gt = _poses(np.zeros((6, 3)), [[0, 0, 1.0]] * 6)
    pred = gt.copy()
    pred[5, :3, 3] = [0, 1.0, 1.0]
    err = ep.pose_errors(gt, pred)
    assert err["ate"].shape == (6,)
    np.testing.assert_allclose(err["ate"][:2], 0.0, atol=1e-12)   # snippets without pair 5
    assert np.all(err["ate"][2:] > 0.01)
    # snippet 5 has 2 positions: gt (0, 0, 1), pred (0, 1, 1) -> s = 1/2, error (0, .5, -.5)
    assert err["ate"][5] == pytest.approx(np.sqrt(0.5) / 2, rel=1e-12)
    assert err["scale"][5] == pytest.approx(0.5, rel=1e-12)


def test_translation_ratio_skips_stationary_pairs():
    gt = _poses(np.zeros((3, 3)), [[0, 0, 1.0], [0, 0, 0.0], [0, 0, 2.0]])
    pred = _poses(np.zeros((3, 3)), [[0, 0, 1.5], [0, 0, 0.3], [0, 0, 1.0]])
    np.testing.assert_allclose(ep.pose_errors(gt, pred)["ratio"], [1.5, 0.5])
    with pytest.raises(ValueError, match="pose_errors"):
        ep.pose_errors(gt, pred[:2])


def test_tracks_split_on_drive_camera_and_gaps():
    lines = [SplitLine("d/a", i, "l") for i in (0, 1, 2, 5, 6)] + [
        SplitLine("d/b", i, "l") for i in (3, 4)] + [SplitLine("9", 0, "l")]
    assert ep.tracks(lines) == [("a#1", 0, 3), ("a#2", 3, 5), ("b", 5, 7), ("09", 7, 8)]


# ----------------------------------------------------------------------------- end to end

@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("synthetic_pose"))


@pytest.fixture(scope="module")
def trained(data_root, tmp_path_factory):
    """A tiny checkpoint trained 2 steps with both scale terms on (the only compiled train
    step of this file)."""
    run = tmp_path_factory.mktemp("pose_run")
    cfg = tiny_config(data_root, run, optim=dict(max_steps=2, batch_size=2, num_epochs=50,
                                                 scheduler_step_size=40),
                      scale=dict(velocity_weight=0.1, gps_weight=0.01))
    return run, loop.train(cfg)


def test_ground_truth_pairs_match_the_generator(data_root):
    test = data_root / "splits" / "test_files.txt"
    ds = ep._pair_dataset(str(data_root), str(test), 64, 96, "", odometry=False)
    assert len(ds) == 7          # 8 test frames, the last has no successor
    assert ep.tracks(ds.lines) == [(ds.lines[0].folder.split("/")[-1], 0, 7)]
    cam = synthetic.make_driving_sequence(0, 8, 192, 64, index=2).cam_to_world(2)
    for i in range(7):
        want = np.linalg.inv(cam[i + 1]) @ cam[i]     # frame t camera -> frame t + 1 camera
        np.testing.assert_allclose(ds.load(i).poses_gt[1], want, atol=2e-4)


def test_scale_terms_run_in_the_train_step(trained):
    _, summary = trained
    m = summary["metrics"]
    assert summary["step"] == 2
    assert 0.5 < m["velocity_loss"] < 1.5       # |0 - ~1 m|: the pose head starts near zero
    assert m["gps_scale"] > 10 and np.isfinite(m["loss"])


def test_evaluate_pose_end_to_end(data_root, trained, tmp_path):
    run, _ = trained
    test = data_root / "splits" / "test_files.txt"
    out = tmp_path / "pose.json"
    res = ep.evaluate_pose_checkpoint(str(run), str(data_root), split_file=str(test),
                                      batch_size=4, progress=False, output=str(out))
    (name, row), = res["rows"].items()
    assert row["num_snippets"] == 7
    for k in ("ate", "ate_metric", "scale", "ratio"):
        assert np.isfinite(row[f"{k}_mean"]) and np.isfinite(row[f"{k}_std"])
    assert row["ratio_mean"] > 0 and row["ate_mean"] <= row["ate_metric_mean"] + 1e-12
    assert name in res["table"] and "ATE (s = 1)" in res["table"]
    assert json.loads(out.read_text())[name]["num_snippets"] == 7
    # the command line entry point prints the same table
    proc = subprocess.run([sys.executable, str(REPO / "bin" / "evaluate_pose.py"),
                           f"--checkpoint={run}", f"--data_path={data_root}",
                           f"--split_file={test}", "--batch_size=4"],
                          capture_output=True, text=True, env=subprocess_env(), timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"{row['ate_mean']:.4f}" in proc.stdout
    bad = subprocess.run([sys.executable, str(REPO / "bin" / "evaluate_pose.py"),
                          f"--checkpoint={run}", f"--data_path={tmp_path}", "--sequences=9"],
                         capture_output=True, text=True, env=subprocess_env(), timeout=300)
    assert bad.returncode != 0 and "evaluate_pose.py:" in bad.stderr
