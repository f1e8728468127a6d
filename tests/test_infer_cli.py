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


def test_point_estimate_location_writes_one_over_the_posterior_location(vdn_run, tmp_path):
    """--point_estimate=location: the depth file is 1 / the posterior's location (the
    network's sigmoid mapped to depth, as Monodepth2's disp_to_depth does), not the
    checkpoint's own mode, which lies nearer; the uncertainty maps do not change."""
    import jax.numpy as jnp

    from jaxdepth import geometry
    from jaxdepth.evaluation.infer import infer as infer_images
    from jaxdepth.evaluation.model import load_checkpoint

    root, run = vdn_run
    src = sorted(root.glob("*/*_sync/image_02/data/*.png"))[0]
    rgb = cv2.resize(cv2.imread(str(src)), (WIDTH, HEIGHT), cv2.INTER_AREA)
    cv2.imwrite(str(tmp_path / "b.png"), rgb)
    out = {}
    for estimate in ("", "location"):
        folder = tmp_path / (estimate or "mode")
        infer_images([str(tmp_path / "b.png")], str(run), str(folder), progress=False,
                     log=lambda s: None, point_estimate=estimate)
        out[estimate] = {k: np.load(folder / f"b_{k}.npy") for k in ("depth", "depth_var")}
    cfg, method, variables = load_checkpoint(str(run))
    x = jnp.asarray(rgb[..., ::-1].astype(np.float32)[None] / 255.0)
    sig, _ = method.model.apply(variables, x, train=False, method="predict_posterior")
    _, loc_depth = geometry.disp_to_depth(sig, cfg.model.min_depth, cfg.model.max_depth)
    np.testing.assert_allclose(out["location"]["depth"], np.asarray(loc_depth)[0, ..., 0],
                               rtol=2e-6)
    # the untrained posterior is narrow: its mode is nearer by ~3e-5 (relative), > the rtol
    assert np.all(out[""]["depth"] < out["location"]["depth"])
    np.testing.assert_allclose(out["location"]["depth_var"], out[""]["depth_var"], rtol=1e-6)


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
    # the mode over 1 / loc against the argmax of the depth density on a grid (float64)
    from jaxdepth import truncnorm

    d = np.geomspace(1 / high, 1 / low, 200001)
    ratio = []
    for m, sd in zip(loc.ravel(), scale.ravel()):
        log_pd = -((1 / d - m) ** 2) / (2 * sd**2) - 2 * np.log(d)
        ratio.append(d[np.argmax(log_pd)] * m)
    np.testing.assert_allclose(stats["mode_over_location_quantiles"],
                               np.quantile(ratio, posterior.QUANTILES), rtol=2e-4)
    jax_mode = np.asarray(truncnorm.depth_mode(loc, scale, 1 / high, 1 / low), np.float64)
    np.testing.assert_allclose(np.quantile(jax_mode * loc, posterior.QUANTILES),
                               stats["mode_over_location_quantiles"], rtol=1e-4)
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
    r = probe["split"]["mode_over_location_quantiles"]
    assert "mode_over_location" in res.stdout and 0 < r[0] <= r[-1] <= 1 + 1e-6
    # an untrained network: mu spread inside the range, not pinned at a bound
    assert probe["split"]["loc_at_far"] < 0.5 and probe["split"]["loc_at_near"] < 0.5
    bad = subprocess.run([PY, "bin/probe_posterior.py", f"--checkpoint={run}",
                          f"--data_path={root}", "--split_file=/nonexistent.txt"],
                         capture_output=True, text=True, cwd=REPO, env=subprocess_env(),
                         timeout=300)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr


@pytest.mark.slow          # ~45 s of compiles (two Jacobians, one forward) for a diagnostic
def test_gradient_probe_norms_are_directional_derivatives_and_zero_where_a_term_cannot_reach(
        vdn_run):
    """The per-group norms of the gradient probe against central finite differences of the two
    terms along each group's own gradient (d/de f(theta + e g / |g|) = |g|), and the exact
    zeros: no KL gradient reaches the pose network, no photometric gradient the
    pseudo-images. The fixture's checkpoint is the seed's initial state, so both columns of
    the probe agree."""
    import jax
    import jax.numpy as jnp

    from jaxdepth.evaluation import posterior
    from jaxdepth.evaluation.model import load_checkpoint

    root, run = vdn_run
    cfg, method, variables = load_checkpoint(str(run))
    split = str(root / "splits" / "train_files.txt")     # lines with their source frames
    probe = posterior.gradient_probe(cfg, method, variables, str(root), split, batch_size=2)
    assert probe["images"] == 2
    split_at = probe["checkpoint"]
    assert set(split_at) == {"depth/encoder", "depth/decoder", "depth/scale_decoder", "pose",
                             "pseudo_inputs"}
    for group, g in split_at.items():
        for part in ("photometric", "kl"):
            np.testing.assert_allclose(probe["initialisation"][group][part], g[part],
                                       rtol=1e-5, atol=1e-12)
    assert split_at["pose"]["kl"] == 0.0 and split_at["pose"]["photometric"] > 0
    assert split_at["pseudo_inputs"]["photometric"] == 0.0 and split_at["pseudo_inputs"]["kl"] > 0

    batch = posterior.first_batch(cfg, method, str(root), split, batch_size=2)
    key = jax.random.key(cfg.run.seed + 1)
    jac = posterior.term_jacobian(method, batch, key)(variables)
    params = variables["params"]
    terms = posterior.loss_terms(method, batch, key)
    values_at = jax.jit(lambda e, d: terms(jax.tree.map(lambda p, g: p + e * g, params, d),
                                           variables["batch_stats"]))
    values = np.asarray(values_at(0.0, jax.tree.map(jnp.zeros_like, params)))
    # Not the encoder nor the pseudo-images: freshly initialised, the pseudo-images are flat
    # colours, so every max-pool window of their encoder pass holds ties, where the network
    # has one-sided derivatives only (a central difference along the pseudo-images' gradient
    # gives 13 for a norm of 57, along the encoder's KL gradient 59 for 63).
    for row, which, group in ((0, "photometric", "depth/decoder"), (1, "kl", "depth/decoder"),
                              (1, "kl", "depth/scale_decoder")):
        # the term's gradient restricted to the group: its norm is the probe's, its unit
        # vector the finite-difference direction
        direction = jax.tree_util.tree_map_with_path(
            lambda p, g: g[row] if posterior.parameter_group(p) == group
            else jnp.zeros_like(g[row]), jac)
        norm = float(jnp.sqrt(sum(jnp.sum(g * g) for g in jax.tree.leaves(direction))))
        np.testing.assert_allclose(norm, split_at[group][which], rtol=1e-4)
        unit = jax.tree.map(lambda g: g / norm, direction)
        eps = 3e-4 * abs(values[row]) / norm      # a 0.03 % change of the term
        fd = (float(values_at(eps, unit)[row]) - float(values_at(-eps, unit)[row])) / (2 * eps)
        np.testing.assert_allclose(fd, norm, rtol=0.05)


def test_probe_table_lists_the_gradient_norms_and_their_ratio():
    from jaxdepth.evaluation import posterior

    grads = {"images": 8,
             "checkpoint": {"depth/decoder": {"photometric": 0.5, "kl": 2.0},
                            "pseudo_inputs": {"photometric": 0.0, "kl": 1e-5}},
             "initialisation": {"depth/decoder": {"photometric": 0.01, "kl": 2.15},
                                "pseudo_inputs": {"photometric": 0.0, "kl": 0.01}}}
    text = posterior.format_probe({"checkpoint": "run", "prior": "vamp", "low": 0.01,
                                   "high": 10.0, "gradients": grads})
    rows = {line.split()[0]: line.split()[1:] for line in text.splitlines()[2:]}
    assert "gradient norms on 8 images" in text
    assert [float(v) for v in rows["depth/decoder"]] == [0.5, 2.0, 4.0, 0.01, 2.15, 215.0]
    assert rows["pseudo_inputs"][2] == "inf" and rows["pseudo_inputs"][5] == "inf"
