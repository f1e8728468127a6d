"""bin/infer.py as a user runs it on a folder of images: a VDN checkpoint's uncertainty maps,
distinct outputs for a.jpg and a.png, the resize it announces, and a second run over the same
folder that does not read the first run's outputs back."""
from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from training_fixtures import HEIGHT, REPO, WIDTH, make_dataset, subprocess_env, tiny_config

PY = sys.executable
SUFFIXES = ("_disp.png", "_depth.npy", "_depth_var.npy", "_depth_var.png", "_scale.npy")


def infer(*args):
    return subprocess.run([PY, "bin/infer.py"] + [str(a) for a in args], capture_output=True,
                          text=True, cwd=REPO, env=subprocess_env(), timeout=300)


@pytest.fixture(scope="module")
def vdn_run(tmp_path_factory):
    """A VDN run directory holding its initial (untrained) state: what inference writes does
    not depend on training, and no train step is compiled."""
    import jax

    from jaxdepth.training import checkpoint as ckpt_lib, step as step_lib
    from jaxdepth import methods
    from jaxdepth.training.datasets import build_loaders

    root = make_dataset(tmp_path_factory.mktemp("synthetic_vdn"))
    run = tmp_path_factory.mktemp("vdn_run")
    cfg = tiny_config(root, run, loss=dict(method="vdn"),
                      vdn=dict(num_samples=2, num_pseudo_inputs=2, num_test_samples=16))
    loaders = build_loaders(cfg)
    method = methods.get(cfg)
    optimizer, _ = method.make_optimizer(cfg, loaders.steps_per_epoch)
    state = step_lib.init_state(method.model, optimizer, jax.random.key(0),
                                next(iter(loaders.train.epoch(0))))
    checkpointer = ckpt_lib.Checkpointer(str(run), keep=1, async_save=False)
    checkpointer.save(0, state, {"step": 0, "epoch": 0, "config": json.loads(cfg.to_json()),
                                 "metrics": {}})
    checkpointer.close()
    return root, run


def test_vdn_inference_writes_uncertainty_distinct_names_and_skips_own_outputs(vdn_run,
                                                                                tmp_path):
    root, run = vdn_run
    src = sorted(root.glob("*/*_sync/image_02/data/*.png"))[0]
    rgb = cv2.imread(str(src))                                     # 192x64, network 96x64
    folder = tmp_path / "images"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), rgb)
    cv2.imwrite(str(folder / "a.jpg"), cv2.resize(rgb, (150, 50)))
    cv2.imwrite(str(folder / "b.png"), cv2.resize(rgb, (WIDTH, HEIGHT), cv2.INTER_AREA))
    res = infer(folder, f"--checkpoint={run}")
    assert res.returncode == 0, res.stderr[-3000:]
    out = res.stdout + res.stderr
    assert f"resizing 192x64 inputs to the network's {WIDTH}x{HEIGHT}" in out
    assert f"resizing 150x50 inputs to the network's {WIDTH}x{HEIGHT}" in out
    assert "resizing 96x64" not in out
    sizes = {"a_png": (64, 192), "a_jpg": (50, 150), "b": (HEIGHT, WIDTH)}
    want = {f"{stem}{suffix}" for stem in sizes for suffix in SUFFIXES}
    first = {p.name for p in folder.iterdir()} - {"a.png", "a.jpg", "b.png"}
    assert first == want
    for stem, shape in sizes.items():
        var = np.load(folder / f"{stem}_depth_var.npy")
        scale = np.load(folder / f"{stem}_scale.npy")
        depth = np.load(folder / f"{stem}_depth.npy")
        assert var.shape == scale.shape == depth.shape == shape
        assert np.all(np.isfinite(var)) and var.min() >= 0 and var.max() > 0
        assert np.all(scale > 0)
        png = cv2.imread(str(folder / f"{stem}_depth_var.png"))
        assert png.shape == shape + (3,) and png.reshape(-1, 3).std(0).max() > 0

    # at the network's size nothing is resized: the files hold the posterior's own maps
    from jaxdepth.evaluation.model import load_checkpoint

    _, method, variables = load_checkpoint(str(run))
    x = cv2.imread(str(folder / "b.png"))[..., ::-1].astype(np.float32)[None] / 255.0
    pred = method.predict(variables, x)
    np.testing.assert_allclose(np.load(folder / "b_depth_var.npy"), pred["uncertainty"][0, ..., 0],
                               rtol=1e-6)
    np.testing.assert_allclose(np.load(folder / "b_scale.npy"), pred["scale"][0, ..., 0],
                               rtol=1e-6)

    # a second run over the folder: the first run's PNGs are not inputs
    before = {p.name: p.stat().st_size for p in folder.iterdir()}
    res = infer(folder, f"--checkpoint={run}")
    assert res.returncode == 0, res.stderr[-3000:]
    assert "skipping 6 earlier outputs" in res.stdout
    assert {p.name for p in folder.iterdir()} == set(before)


def test_an_output_that_would_overwrite_an_input_is_refused(vdn_run, tmp_path):
    root, run = vdn_run
    src = sorted(root.glob("*/*_sync/image_02/data/*.png"))[0]
    for name in ("m.png", "m_disp.png"):
        (tmp_path / name).write_bytes(src.read_bytes())
    res = infer(tmp_path / "m.png", tmp_path / "m_disp.png", f"--checkpoint={run}")
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "m_disp.png" in res.stderr and "--output_dir" in res.stderr
    assert (tmp_path / "m_disp.png").read_bytes() == src.read_bytes()


def test_evaluate_names_the_checkpoint_step_beside_external_disparities(vdn_run, tmp_path):
    """A jaxdepth run and a disparity file through one protocol, side by side: the run's own
    saved disparities score exactly as the run."""
    root, run = vdn_run
    split = root / "splits" / "test_files.txt"
    res = subprocess.run([PY, "bin/evaluate.py", f"--checkpoint={run}", f"--data_path={root}",
                          f"--split_file={split}", "--save_pred_disps",
                          f"--eval_out_dir={tmp_path}"], capture_output=True, text=True,
                         cwd=REPO, env=subprocess_env(), timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    disps = np.load(tmp_path / "disps_test_files_split.npy")
    n = len(split.read_text().split()) // 3
    assert disps.shape == (n, HEIGHT, WIDTH) and disps.dtype == np.float32
    saved = tmp_path / "disps_test_files_split.npy"
    res = subprocess.run([PY, "bin/evaluate.py", f"--checkpoint={run}", f"--data_path={root}",
                          f"--split_file={split}", f"--ext_disp_to_eval={saved}",
                          f"--output={tmp_path / 'both.json'}"], capture_output=True,
                         text=True, cwd=REPO, env=subprocess_env(), timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"evaluated: checkpoint {run}: vdn, step 0" in res.stdout
    assert f"evaluated: disparities {saved}" in res.stdout
    rows = json.loads((tmp_path / "both.json").read_text())
    assert rows["model (median scaling)"] == rows["ext_disp (median scaling)"]


def test_posterior_stats_against_a_brute_force_count():
    from jaxdepth.evaluation import posterior

    low, high = 0.01, 10.0
    rng = np.random.default_rng(0)
    loc = rng.uniform(low, high, (3, 4, 5))
    loc[0] = low                      # image 0: every pixel at the far bound (std 0)
    loc[1, 0, :2] = high              # two pixels at the near bound
    scale = rng.uniform(0.01, 1.0, (3, 4, 5))
    scale[2, 1, 1] = 3.0              # one pixel at the scale's ceiling
    stats = posterior.posterior_stats(loc, scale, low, high)
    n = loc.size
    assert stats["loc_at_far"] == sum(v <= low * 1.01 for v in loc.ravel()) / n
    near = sum(v >= high * 0.99 for v in loc.ravel())
    assert near >= 2 and stats["loc_at_near"] == near / n
    assert stats["scale_at_ceiling"] == 1 / n
    assert stats["scale_at_floor"] == 0.0
    stds = [float(np.std(loc[i])) for i in range(3)]   # image 0 has no spread
    assert min(stds) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(stats["loc_std_per_image"],
                               np.quantile(stds, posterior.QUANTILES), atol=1e-12)
    assert stats["loc_quantiles"][3] == pytest.approx(float(np.median(loc)))
    # the logit inverts the sigmoid of the scaled disparity; saturated values clip at ~16
    logit = posterior.location_logits(loc[2], low, high)
    np.testing.assert_allclose(low + (high - low) / (1 + np.exp(-logit)), loc[2], rtol=1e-9)
    assert abs(posterior.location_logits(np.array([low]), low, high)[0]) > 15


def test_probe_posterior_cli_reports_the_split_and_the_pseudo_images(vdn_run, tmp_path):
    root, run = vdn_run
    out = tmp_path / "probe.json"
    res = subprocess.run([PY, "bin/probe_posterior.py", f"--checkpoint={run}",
                          f"--data_path={root}", f"--split_file={root}/splits/test_files.txt",
                          "--max_images=3", f"--output={out}"], capture_output=True, text=True,
                         cwd=REPO, env=subprocess_env(), timeout=300)
    assert res.returncode == 0, res.stderr
    assert "split (3 images)" in res.stdout and "pseudo_inputs (2 images)" in res.stdout
    probe = json.loads(out.read_text())
    assert probe["prior"] == "vamp" and probe["split"]["images"] == 3
    q = probe["split"]["loc_quantiles"]
    assert probe["low"] <= q[0] <= q[-1] <= probe["high"] and q == sorted(q)
    # an untrained network: mu spread inside the range, not pinned at a bound
    assert probe["split"]["loc_at_far"] < 0.5 and probe["split"]["loc_at_near"] < 0.5
    bad = subprocess.run([PY, "bin/probe_posterior.py", f"--checkpoint={run}",
                          f"--data_path={root}", "--split_file=/nonexistent.txt"],
                         capture_output=True, text=True, cwd=REPO, env=subprocess_env(),
                         timeout=300)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
