"""VDN: the ELBO objective against independent references (a Python loop over the samples
through Monodepth2's own loss, scipy's truncated-normal densities in float64), the sample axis
vectorised (S only changes shapes), and one tiny end-to-end run: training steps, the
test-time depth mode and depth variance against scipy, `bin/evaluate.py --uncertainty`."""
from __future__ import annotations

import functools
import json
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.special
import scipy.stats

from jaxdepth.models import outputs
from jaxdepth import photometric
from jaxdepth.data.batch import Batch
from jaxdepth.objectives import monodepth2 as md2, vdn

from training_fixtures import REPO, make_dataset, subprocess_env, tiny_config

B, F, H, W = 1, 3, 16, 32
S, NUM_PSEUDO = 3, 2
SCALES = (0, 1)
MIN_D, MAX_D = 0.1, 100.0
LO, HI = 1.0 / MAX_D, 1.0 / MIN_D
FRAMES = (0, -1, 1)


def _problem(seed=0):
    """A small batch and network outputs with posteriors of moderate width."""
    rng = np.random.default_rng(seed)
    images = rng.random((B, F, H, W, 3)).astype(np.float32)
    K = np.array([[[0.58 * W, 0, W / 2 - 0.5], [0, 1.92 * H, H / 2 - 0.5], [0, 0, 1]]],
                 np.float32)
    pyramid = tuple(rng.random((B, H >> s, W >> s, 3)).astype(np.float32) for s in (1, 2, 3))
    batch = Batch(images=images, images_aug=images, K=K, pyramid=pyramid)

    def maps(n, lo, hi):
        return tuple(jnp.asarray(rng.uniform(lo, hi, (n, H >> s, W >> s, 1)), jnp.float32)
                     for s in SCALES)

    outputs = vdn.VDNOutputs(
        disps=maps(B, 0.02, 0.3), scales=maps(B, 0.05, 0.8),
        axisangle=jnp.asarray(rng.normal(0, 0.02, (B, F - 1, 3)), jnp.float32),
        translation=jnp.asarray(rng.normal(0, 0.3, (B, F - 1, 3)), jnp.float32),
        pseudo_disps=maps(NUM_PSEUDO, 0.02, 0.3), pseudo_scales=maps(NUM_PSEUDO, 0.05, 0.8))
    return batch, outputs


def _vdn(outputs, batch, key, kl_weight, smoothness, num_samples=S, sample_batch=0):
    return vdn.vdn_loss(outputs, batch, key, frame_ids=FRAMES, scales=SCALES,
                        prior=vdn.VAMP_PRIOR, min_depth=MIN_D, max_depth=MAX_D,
                        identity_noise=0.0, num_samples=num_samples, kl_weight=kl_weight,
                        disparity_smoothness=smoothness, sample_batch=sample_batch)


@pytest.fixture(scope="module")
def objective_case():
    """One compiled loss + gradient, evaluated at two (kl_weight, smoothness) settings
    (traced arguments: no second compile)."""
    batch, outputs = _problem()
    key = jax.random.key(3)
    fn = jax.jit(jax.value_and_grad(_vdn, has_aux=True))
    res = {w: fn(outputs, batch, key, *w) for w in ((0.0, 0.0), (0.3, 0.01))}
    loc, scale, samples = jax.jit(vdn.posterior_samples, static_argnums=range(2, 7))(
        outputs, jax.random.split(key)[0], H, W, MIN_D, MAX_D, S)
    return batch, outputs, res, np.asarray(loc), np.asarray(scale), np.asarray(samples)


def _reference_photometric(batch, outputs, samples):
    """(n_scales,) mean over samples of Monodepth2's photometric term, sample by sample in a
    Python loop, each sample fed to `monodepth2_loss` as a one-scale sigmoid disparity."""
    single = jax.jit(functools.partial(md2.monodepth2_loss, frame_ids=FRAMES, scales=(0,),
                                       min_depth=MIN_D, max_depth=MAX_D,
                                       disparity_smoothness=0.0, identity_noise=0.0))
    out = np.zeros((samples.shape[1], samples.shape[0]))
    for j in range(samples.shape[1]):
        for i in range(samples.shape[0]):
            sig = jnp.asarray((samples[i, j] - LO) / (HI - LO), jnp.float32)
            o = md2.DepthPoseOutputs((sig,), outputs.axisangle, outputs.translation)
            out[j, i] = float(single(o, batch, jax.random.key(0))[1]["photometric"])
    return out.mean(axis=1)


def _tn_logpdf(x, loc, scale):
    return scipy.stats.truncnorm.logpdf(x, (LO - loc) / scale, (HI - loc) / scale, loc=loc,
                                        scale=scale)


def _reference_kl(outputs, loc, scale, samples, fixed_weight=0.0):
    """(n_scales,) Monte-Carlo KL to the VampPrior in float64 with scipy densities; the pseudo
    posteriors upsampled here with jax.image.resize (Monodepth2's bilinear upsampling). With
    fixed_weight w the prior is (1 - w) VampPrior + w TN(0.5, 2.0)."""
    kls = []
    for j, s in enumerate(SCALES):
        x = samples[:, j].astype(np.float64)                       # (S, B, H, W, 1)
        log_q = _tn_logpdf(x, loc[j].astype(np.float64), scale[j].astype(np.float64))
        pd, ps = outputs.pseudo_disps[j], outputs.pseudo_scales[j]
        if s:
            pd = jax.image.resize(pd, (NUM_PSEUDO, H, W, 1), "bilinear")
            ps = jax.image.resize(ps, (NUM_PSEUDO, H, W, 1), "bilinear")
        p_loc = LO + (HI - LO) * np.asarray(pd, np.float64)
        p_scale = np.asarray(ps, np.float64)
        log_k = np.stack([_tn_logpdf(x, p_loc[k], p_scale[k]) for k in range(NUM_PSEUDO)])
        log_p = scipy.special.logsumexp(log_k, axis=0) - np.log(NUM_PSEUDO)
        if fixed_weight:
            log_fixed = _tn_logpdf(x, 0.5, 2.0)
            log_p = (np.logaddexp(np.log1p(-fixed_weight) + log_p,
                                  np.log(fixed_weight) + log_fixed)
                     if fixed_weight < 1 else log_fixed)
        kls.append(np.mean(log_q - log_p))
    return np.array(kls)


def test_kl_weight_zero_gives_the_mean_photometric_term_of_a_loop_over_samples(objective_case):
    batch, outputs, res, loc, scale, samples = objective_case
    assert samples.shape == (S, len(SCALES), B, H, W, 1)
    # the stacked posterior is the upsampled location mapped to scaled disparity
    up = np.asarray(jax.image.resize(outputs.disps[1], (B, H, W, 1), "bilinear"))
    np.testing.assert_allclose(loc[1], LO + (HI - LO) * up, rtol=1e-6)
    assert np.all((samples >= LO) & (samples <= HI))
    ref = _reference_photometric(batch, outputs, samples)
    (loss, aux), _ = res[(0.0, 0.0)]
    np.testing.assert_allclose(float(loss), ref.mean(), rtol=2e-5)
    np.testing.assert_allclose(float(aux["photometric"]), ref.mean(), rtol=2e-5)


def test_full_loss_matches_photometric_kl_and_smoothness_references(objective_case):
    batch, outputs, res, loc, scale, samples = objective_case
    photo = _reference_photometric(batch, outputs, samples)
    kl = _reference_kl(outputs, loc, scale, samples)
    smooth = np.array([float(photometric.smoothness(photometric.normalize_disparity(d),
                                                    md2.scale_image(batch, s)))
                       for s, d in zip(SCALES, outputs.disps)])
    (loss, aux), _ = res[(0.3, 0.01)]
    np.testing.assert_allclose(float(aux["kl"]), kl.mean(), rtol=1e-4, atol=1e-5)
    expected = np.mean(photo + 0.3 * kl + 0.01 * smooth / 2.0 ** np.array(SCALES))
    np.testing.assert_allclose(float(loss), expected, rtol=2e-5)


def test_gradients_are_finite_and_the_prior_learns_only_through_the_kl(objective_case):
    _, _, res, _, _, _ = objective_case
    for weights, ((loss, _), grads) in res.items():
        assert np.isfinite(float(loss))
        for g in jax.tree.leaves(grads):
            assert np.all(np.isfinite(np.asarray(g))), weights
    g0, g1 = res[(0.0, 0.0)][1], res[(0.3, 0.01)][1]
    assert all(float(jnp.abs(g).max()) == 0.0 for g in g0.pseudo_disps + g0.pseudo_scales)
    assert all(float(jnp.abs(g).max()) > 0.0 for g in g1.pseudo_disps + g1.pseudo_scales)
    # the photometric term alone already trains both heads (pathwise gradient of samples)
    assert all(float(jnp.abs(g).max()) > 0.0 for g in g0.disps + g0.scales)


def test_kl_warmup_scales_the_kl_weight_by_the_epochs_done(objective_case):
    """--kl_warmup_epochs=N: the loss at progress p is the constant-weight loss at weight
    kl_weight * min(1, p / N). The loss is linear in the weight, so the full-weight loss is
    the fixture's loss at 0.3 plus (w - 0.3) * its KL."""
    batch, outputs, res, _, _, _ = objective_case
    (loss_03, aux_03), _ = res[(0.3, 0.01)]
    ramp = jax.jit(lambda p: vdn.vdn_loss(
        outputs, batch, jax.random.key(3), frame_ids=FRAMES, scales=SCALES,
        prior=vdn.VAMP_PRIOR, min_depth=MIN_D, max_depth=MAX_D, identity_noise=0.0,
        num_samples=S, kl_weight=1.2, disparity_smoothness=0.01, kl_warmup_epochs=4,
        progress=p))
    loss, aux = ramp(1.0)                     # a quarter of the way: 1.2 / 4 = 0.3
    np.testing.assert_allclose(float(aux["kl_weight"]), 0.3, rtol=1e-6)
    np.testing.assert_allclose(float(loss), float(loss_03), rtol=1e-6)
    full = float(loss_03) + 0.9 * float(aux_03["kl"])
    for p in (4.0, 9.5):                      # ramp done: the constant weight
        loss, aux = ramp(p)
        assert float(aux["kl_weight"]) == pytest.approx(1.2, rel=1e-6)
        np.testing.assert_allclose(float(loss), full, rtol=1e-5)


def test_prior_anneal_goes_from_the_fixed_prior_to_the_vamp_prior(objective_case):
    """--prior_fixed_anneal_epochs=N: at progress p the KL is the one to (1 - w) VampPrior +
    w TN(0.5, 2.0) with w = 1 - (1 - w_end) min(1, p / N) (scipy densities in float64); at
    w = 1 the pseudo-images get no gradient, after the anneal loss and gradients are the
    paper's VampPrior's (the fixture's static prior)."""
    batch, outputs, res, loc, scale, samples = objective_case
    annealed = jax.jit(jax.value_and_grad(lambda o, p, w_end: vdn.vdn_loss(
        o, batch, jax.random.key(3), frame_ids=FRAMES, scales=SCALES, prior=vdn.VAMP_PRIOR,
        min_depth=MIN_D, max_depth=MAX_D, identity_noise=0.0, num_samples=S, kl_weight=0.3,
        disparity_smoothness=0.01, prior_fixed_weight=w_end, prior_fixed_anneal_epochs=4,
        progress=p), has_aux=True))
    (loss_vamp, aux_vamp), grads_vamp = res[(0.3, 0.01)]
    for p, w_end, want_w in ((0.0, 0.0, 1.0), (1.0, 0.0, 0.75), (3.0, 0.1, 0.325),
                             (6.0, 0.0, 0.0)):
        (loss, aux), grads = annealed(outputs, p, w_end)
        np.testing.assert_allclose(float(aux["prior_fixed_weight"]), want_w, rtol=1e-6)
        kl = _reference_kl(outputs, loc, scale, samples, fixed_weight=want_w)
        np.testing.assert_allclose(float(aux["kl"]), kl.mean(), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(float(aux["photometric"]), float(aux_vamp["photometric"]),
                                   rtol=1e-6)
        if want_w == 1.0:
            assert all(float(jnp.abs(g).max()) == 0.0
                       for g in grads.pseudo_disps + grads.pseudo_scales)
            assert all(float(jnp.abs(g).max()) > 0.0 for g in grads.disps + grads.scales)
    np.testing.assert_allclose(float(loss), float(loss_vamp), rtol=1e-6)
    for g, want in zip(jax.tree.leaves(grads), jax.tree.leaves(grads_vamp)):
        np.testing.assert_allclose(np.asarray(g), np.asarray(want), rtol=1e-5, atol=1e-8)


def test_kl_warmup_flag_is_checked_and_asks_the_train_step_for_the_progress():
    """The VDN objective asks for the progress (tests/test_scale.py: make_train_step passes
    it) only with --kl_warmup_epochs or --prior_fixed_anneal_epochs."""
    from jaxdepth import config

    base = config.replace(config.Config(), loss=dict(method="vdn"))
    assert not vdn.make_objective(base).needs_progress
    for ramp in (dict(kl_warmup_epochs=3), dict(prior_fixed_anneal_epochs=3)):
        ramped = config.validate(config.replace(base, vdn=ramp))
        assert vdn.make_objective(ramped).needs_progress
    for cfg, message in ((config.replace(base, vdn=dict(kl_warmup_epochs=-1)), "must be >= 0"),
                         (config.replace(config.Config(), vdn=dict(kl_warmup_epochs=2)),
                          "only for --method=vdn"),
                         (config.replace(base, vdn=dict(prior_fixed_anneal_epochs=-1)),
                          "must be >= 0"),
                         (config.replace(base, vdn=dict(prior="fixed",
                                                        prior_fixed_anneal_epochs=2)),
                          "only for --method=vdn with --prior=vamp")):
        with pytest.raises(config.ConfigError, match=re.escape(message)):
            config.validate(cfg)


def _gathers(num_samples, sample_batch):
    batch, outputs = _problem()
    loss = lambda o: _vdn(o, batch, jax.random.key(0), 0.1, 1e-3, num_samples,  # noqa: E731
                          sample_batch)[0]
    text = jax.jit(loss).lower(outputs).as_text()
    return text.count("stablehlo.gather"), text


def test_the_sample_axis_is_vectorised_not_unrolled():
    """S only changes shapes: the lowered loss has the same number of gather ops
    (the bilinear warps) for S = 2 and S = 5, and a chunked lax.map is one loop whose trip
    count, not program size, grows with S."""
    n2, _ = _gathers(2, 0)
    n5, text5 = _gathers(5, 0)
    assert n2 == n5 > 0
    assert f"tensor<5x{len(SCALES)}x{B}x{H}x{W}x1xf32>" in text5
    m4, text4 = _gathers(4, 2)
    m8, _ = _gathers(8, 2)
    assert m4 == m8 > 0 and "stablehlo.while" in text4


def test_fixed_prior_is_the_paper_truncated_normal():
    x = np.linspace(1.01 * LO, 0.99 * HI, 7, dtype=np.float32)
    got = np.asarray(vdn.FIXED_PRIOR.log_prob(jnp.asarray(x), (), LO, HI))
    want = scipy.stats.truncnorm.logpdf(x.astype(np.float64), (LO - 0.5) / 2.0,
                                        (HI - 0.5) / 2.0, loc=0.5, scale=2.0)
    np.testing.assert_allclose(got, want, rtol=1e-5)
    assert vdn.FIXED_PRIOR.params(None, H, W, MIN_D, MAX_D) == ()


def test_scale_head_clip():
    raw = jnp.asarray([-10.0, -0.5, 0.0, 1.0, 10.0, 100.0])
    np.testing.assert_allclose(np.asarray(outputs.clip_scale(raw)),
                               np.clip(np.asarray(raw) + outputs.SCALE_OFFSET, 1e-6, 3.0))
    from jaxdepth.config import Config, replace

    cfg = replace(Config(), vdn=dict(scale_init=0.02, scale_gain=0.05))
    got = np.asarray(vdn.scale_head(cfg)(raw))
    np.testing.assert_allclose(got, [1e-6, 1e-6, 0.02, 0.07, 0.52, 3.0], rtol=1e-6)


# ---------------------------------------------------------------- one tiny end-to-end run

@pytest.fixture(scope="module")
def vdn_run(tmp_path_factory):
    from jaxdepth.training import loop

    root = make_dataset(tmp_path_factory.mktemp("synthetic_vdn"))
    run = tmp_path_factory.mktemp("vdn_run")
    cfg = tiny_config(root, run, loss=dict(method="vdn"),
                      optim=dict(max_steps=3, batch_size=2, num_epochs=50,
                                 scheduler_step_size=40),
                      vdn=dict(num_samples=2, num_pseudo_inputs=2, num_test_samples=2000))
    return root, run, loop.train(cfg)


def test_vdn_trains_with_finite_loss_and_learns_the_pseudo_inputs(vdn_run):
    from jaxdepth.evaluation.model import load_checkpoint

    _, run, summary = vdn_run
    losses = [loss for _, loss in summary["history"]]
    assert summary["step"] == 3 and np.all(np.isfinite(losses))
    for k in ("kl", "photometric", "grad_norm", "mean_scale"):
        assert np.isfinite(summary["metrics"][k]), k
    _, _, variables = load_checkpoint(str(run))
    pseudo = np.asarray(variables["params"]["pseudo_inputs"]["images"])
    assert pseudo.shape == (2, 64, 96, 3)
    # initialised flat; the KL's gradient reached them through the eval-mode BatchNorm pass
    assert pseudo.reshape(2, -1, 3).std(axis=1).max() > 0


def test_predicted_depth_is_the_mode_and_uncertainty_the_depth_variance(vdn_run):
    """Against scipy: the argmax of the density of D = 1 / X on a fine grid, and
    Var[1 / X] by numerical integration (the prediction uses 2000 samples)."""
    from jaxdepth.evaluation.model import load_checkpoint

    root, run, _ = vdn_run
    cfg, method, variables = load_checkpoint(str(run))
    image = np.random.default_rng(0).random((1, 64, 96, 3)).astype(np.float32)
    pred = method.predict(variables, image)
    assert set(pred) >= {"disp", "depth", "uncertainty", "scale", "loc"}
    np.testing.assert_allclose(pred["disp"], 1.0 / pred["depth"], rtol=1e-6)
    lo, hi = 1.0 / cfg.model.max_depth, 1.0 / cfg.model.min_depth
    for (v, u) in ((5, 7), (20, 40), (60, 90)):
        mu, sd = float(pred["loc"][0, v, u, 0]), float(pred["scale"][0, v, u, 0])
        a, b = (lo - mu) / sd, (hi - mu) / sd
        d = np.geomspace(cfg.model.min_depth, cfg.model.max_depth, 400001)
        log_fd = scipy.stats.truncnorm.logpdf(1.0 / d, a, b, loc=mu, scale=sd) - 2 * np.log(d)
        np.testing.assert_allclose(pred["depth"][0, v, u, 0], d[np.argmax(log_fd)], rtol=1e-4)
        dist = scipy.stats.truncnorm(a, b, loc=mu, scale=sd)
        m1 = dist.expect(lambda x: 1.0 / x)
        var = dist.expect(lambda x: 1.0 / x**2) - m1**2
        np.testing.assert_allclose(pred["uncertainty"][0, v, u, 0], var, rtol=0.15)


def test_point_estimate_override_gives_the_median_or_the_location_and_keeps_the_posterior(
        vdn_run):
    """--point_estimate at evaluation (`model.with_point_estimate`): the same posterior, its
    depth the scipy median of 1 / X or 1 / loc; refused for a checkpoint without one."""
    from jaxdepth.config import ConfigError, replace
    from jaxdepth.evaluation.model import load_checkpoint, with_point_estimate

    _, run, _ = vdn_run
    cfg, method, variables = load_checkpoint(str(run))
    # scale ~1 (a posterior as wide as the rooms' late in training), where the three differ
    cfg = replace(cfg, vdn=dict(num_test_samples=2, scale_init=1.0))
    image = np.random.default_rng(1).random((1, 64, 96, 3)).astype(np.float32)
    preds = {}
    for est in ("mode", "median", "location"):
        c, m = with_point_estimate(cfg, est)
        assert c.vdn.point_estimate == est
        preds[est] = m.predict(variables, image)
    for est in ("median", "location"):
        for k in ("loc", "scale", "uncertainty"):
            np.testing.assert_array_equal(preds[est][k], preds["mode"][k])
    lo, hi = 1.0 / cfg.model.max_depth, 1.0 / cfg.model.min_depth
    loc, sd = preds["mode"]["loc"].astype(np.float64), preds["mode"]["scale"].astype(np.float64)
    np.testing.assert_allclose(preds["location"]["depth"], 1.0 / loc, rtol=1e-6)
    med = scipy.stats.truncnorm.ppf(0.5, (lo - loc) / sd, (hi - loc) / sd, loc=loc, scale=sd)
    np.testing.assert_allclose(preds["median"]["depth"], 1.0 / med, rtol=2e-4)
    assert np.all(sd > 0.9)
    # the mode lies nearer than the median and 1 / loc at this width (tests/test_truncnorm.py)
    assert np.all(preds["mode"]["depth"] < 0.97 * preds["median"]["depth"])
    assert np.all(preds["median"]["depth"] < preds["location"]["depth"])
    from jaxdepth.config import validate

    with pytest.raises(ConfigError, match="--point_estimate=location: only for --method=vdn"):
        validate(replace(cfg, loss=dict(method="monodepth2"),
                         vdn=dict(point_estimate="location")))
    assert validate(replace(cfg, vdn=dict(point_estimate="median"))).vdn.point_estimate \
        == "median"
    mono = replace(cfg, loss=dict(method="monodepth2"))
    with pytest.raises(ConfigError, match="--point_estimate=median: only for VDN"):
        with_point_estimate(mono, "median")
    assert with_point_estimate(mono, "")[0] is mono


def test_validation_logs_the_location_abs_rel_beside_the_modes(vdn_run):
    """VDN's validation pass: 'abs_rel' of its point estimate and 'abs_rel_location' of
    1 / loc, each the median-scaled abs_rel of those maps computed here from `predict`."""
    from jaxdepth import metrics
    from jaxdepth.config import replace
    from jaxdepth.evaluation.model import load_checkpoint, with_point_estimate
    from jaxdepth.training import datasets

    _, run, _ = vdn_run
    cfg, _, variables = load_checkpoint(str(run))
    # a wide posterior (as on the rooms late in training), where mode and location part
    cfg, method = with_point_estimate(replace(cfg, vdn=dict(num_test_samples=2,
                                                            scale_init=1.0),
                                              run=dict(val_every=1)), "mode")
    loader = datasets.build_loaders(cfg).val
    val = method.validate(variables, loader, cfg)
    gts, modes, locs = [], [], []
    for batch in loader.epoch(0):
        pred = method.predict(variables, batch.images[:, 0])
        gts.extend(np.asarray(batch.depth_gt))
        modes.extend(pred["depth"][..., 0])
        locs.extend(1.0 / pred["loc"][..., 0])
    ref = {name: metrics.evaluate_depth(gts, d, crop=None, min_depth=1e-3, max_depth=80.0,
                                        scaling="median")["abs_rel"]
           for name, d in (("mode", modes), ("location", locs))}
    np.testing.assert_allclose([val["abs_rel"], val["abs_rel_location"]],
                               [ref["mode"], ref["location"]], rtol=1e-9)
    # median scaling absorbs most of the mode's near shift on this near-uniform posterior,
    # but not all of it: the two are told apart at the tolerance above
    assert abs(ref["mode"] - ref["location"]) > 1e-5 * ref["mode"]
    assert val["select"] == val["abs_rel"]
    # scored by its location, there is nothing to log beside it
    cfg_l, method_l = with_point_estimate(cfg, "location")
    assert "abs_rel_location" not in method_l.validate(variables, loader, cfg_l)


def test_evaluate_uncertainty_writes_table_json_and_plots(vdn_run, tmp_path):
    root, run, _ = vdn_run
    out = tmp_path / "vdn_eval.json"
    cmd = [sys.executable, str(REPO / "bin" / "evaluate.py"), f"--checkpoint={run}",
           f"--data_path={root}", f"--split_file={root / 'splits' / 'test_files.txt'}",
           "--uncertainty", "--num_test_samples=20", f"--output={out}", "--materials"]
    res = subprocess.run(cmd, capture_output=True, text=True, env=subprocess_env(),
                         timeout=600, cwd=str(REPO))
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "ause_abs_rel" in res.stdout and "uncertainty by material" in res.stdout
    rows = json.loads(out.read_text())
    row = rows["model (median scaling)"]
    for m in ("abs_rel", "rmse", "a1"):
        assert np.isfinite(row[f"ause_{m}"]) and np.isfinite(row[f"aurg_{m}"])
        png = tmp_path / f"vdn_eval_sparsification_{m}.png"
        assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    mats = json.loads((tmp_path / "vdn_eval_materials.json").read_text())
    assert "paired" in mats


# ------------------------------------------- the interior-location truncated normal path

def _interior_params():
    rng = np.random.default_rng(5)
    loc = np.concatenate([rng.uniform(LO, HI, 60), [LO, HI, LO, HI, 1.0, 5.0]])
    scale = np.concatenate([np.exp(rng.uniform(np.log(1e-6), np.log(3.0), 60)),
                            [1e-6, 1e-6, 3.0, 3.0, 1e-6, 3.0]])
    return loc.astype(np.float32), scale.astype(np.float32)


def test_interior_sampler_equals_truncnorm_and_is_finite_at_the_extremes():
    from jaxdepth import truncnorm
    from jaxdepth.objectives import vdn_posterior as vp

    loc, scale = _interior_params()
    key = jax.random.key(7)
    a = np.asarray(vp.sample(key, loc, scale, LO, HI, 20))
    b = np.asarray(truncnorm.sample(key, loc, scale, LO, HI, 20))
    # same u: equal up to float32 rounding of x (absolute, ~ulp(10)) or 2e-5 sigma
    assert np.all(np.abs(a - b) <= np.maximum(2e-6, 2e-5 * scale))
    tiny = float(np.finfo(np.float32).tiny)
    # u = 0 (which jax.random.uniform can return) is treated as the smallest normal float
    np.testing.assert_array_equal(np.asarray(vp.quantile(0.0, loc, scale, LO, HI)),
                                  np.asarray(vp.quantile(tiny, loc, scale, LO, HI)))
    # below p = 1e-30 the inverse CDF is floored (a probability-1e-30 event), so compare
    # with truncnorm from 1e-20 on and only ask for finite values and gradients below
    for u in (0.0, tiny, 1e-20, 1.0 - 2.0**-24, 0.5):
        x = np.asarray(vp.quantile(u, loc, scale, LO, HI))
        assert np.all(np.isfinite(x) & (x >= np.float32(LO)) & (x <= np.float32(HI)))
        if u >= 1e-20:
            ref = np.asarray(truncnorm.ppf(u, loc, scale, LO, HI))
            assert np.all(np.abs(x - ref) <= np.maximum(2e-6, 2e-5 * scale)), u
        grads = jax.grad(lambda m, s: jnp.sum(vp.quantile(u, m, s, LO, HI)), argnums=(0, 1))(
            jnp.asarray(loc), jnp.asarray(scale))
        assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)


def test_interior_densities_match_scipy_and_the_general_vamp_prior():
    from jaxdepth import priors
    from jaxdepth.objectives import vdn_posterior as vp

    loc, scale = _interior_params()
    x = np.asarray(vp.sample(jax.random.key(1), loc, scale, LO, HI, 4))
    got = np.asarray(vp.log_prob(x, loc, scale, LO, HI), np.float64)
    # the reference sees the float32 bounds the function computes with (a location on a
    # bound at sigma = 1e-6 is otherwise 2e-4 sd outside it)
    lo, hi = float(np.float32(LO)), float(np.float32(HI))
    x64, loc64, sc64 = (v.astype(np.float64) for v in (x, loc, scale))
    want = scipy.stats.truncnorm.logpdf(x64, (lo - loc64) / sc64, (hi - loc64) / sc64,
                                        loc=loc64, scale=sc64)
    np.testing.assert_allclose(got, want, rtol=2e-6, atol=2e-5)
    pl, ps = loc.reshape(6, 11, 1), scale.reshape(6, 11, 1)      # K = 6 components per pixel
    xs = x.reshape(4, 6, 11, 1)[:, :2]                          # (S, B = 2, 11, 1)
    mix = np.asarray(vp.mixture_log_prob(jnp.asarray(xs), pl, ps, LO, HI))
    ref = np.asarray(priors.vamp_prior_log_prob(jnp.asarray(xs), pl, ps, LO, HI))
    np.testing.assert_allclose(mix, ref, rtol=2e-6, atol=1e-4)



def test_vamp_prior_with_a_fixed_component_is_the_two_part_mixture_of_scipy_densities():
    """--prior_fixed_weight=w: p = (1 - w) mean_k TN_k + w TN(0.5, 2.0), in float64 with
    scipy; far from every pseudo component log p is log w + log TN(x; 0.5, 2.0), so the
    KL cannot exceed the fixed prior's by more than -log w."""
    loc, scale = _interior_params()
    pl, ps = loc.reshape(6, 11, 1), scale.reshape(6, 11, 1)
    xs = np.random.default_rng(2).uniform(LO, HI, (3, 2, 11, 1)).astype(np.float32)
    for w in (0.1, 0.01):
        got = np.asarray(vdn.vamp_with_fixed(w).log_prob(jnp.asarray(xs), (pl, ps), LO, HI))
        x64, pl64, ps64 = (np.asarray(v, np.float64) for v in (xs, pl, ps))
        comps = np.stack([scipy.stats.truncnorm.pdf(x64, (LO - pl64[k]) / ps64[k],
                                                    (HI - pl64[k]) / ps64[k], loc=pl64[k],
                                                    scale=ps64[k]) for k in range(6)])
        fixed = scipy.stats.truncnorm.pdf(x64, (LO - 0.5) / 2.0, (HI - 0.5) / 2.0, loc=0.5,
                                          scale=2.0)
        want = np.log((1 - w) * comps.mean(axis=0) + w * fixed)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    # one narrow component far from the samples: the fixed part takes over
    far_loc = jnp.full((1, 11, 1), HI * 0.99)
    far_scale = jnp.full((1, 11, 1), 1e-3)
    x = jnp.full((1, 1, 11, 1), 0.3)
    got = np.asarray(vdn.vamp_with_fixed(0.1).log_prob(x, (far_loc, far_scale), LO, HI))
    fixed = scipy.stats.truncnorm.logpdf(0.3, (LO - 0.5) / 2.0, (HI - 0.5) / 2.0, loc=0.5,
                                         scale=2.0)
    np.testing.assert_allclose(got, np.log(0.1) + fixed, rtol=1e-6)
    plain = np.asarray(vdn.VAMP_PRIOR.log_prob(x, (far_loc, far_scale), LO, HI))
    assert np.all(plain < -1e6)          # the paper's VampPrior: a needle, -z^2 / 2 ~ -5e6


def test_prior_fixed_weight_flag_is_checked_and_reaches_the_objective():
    from jaxdepth import config

    base = config.replace(config.Config(), loss=dict(method="vdn"))
    for vdn_cfg, message in ((dict(prior_fixed_weight=1.0), "must be in [0, 1)"),
                             (dict(prior_fixed_weight=-0.1), "must be in [0, 1)"),
                             (dict(prior="fixed", prior_fixed_weight=0.1),
                              "only for --prior=vamp")):
        with pytest.raises(config.ConfigError, match=re.escape(message)):
            config.validate(config.replace(base, vdn=vdn_cfg))
    assert vdn.make_prior(base) is vdn.VAMP_PRIOR
    mixed = vdn.make_prior(config.validate(config.replace(base, vdn=dict(prior_fixed_weight=0.1))))
    x, pl, ps = jnp.full((1, 1, 1, 1), 0.3), jnp.full((1, 1, 1), 9.0), jnp.full((1, 1, 1), 1e-3)
    np.testing.assert_allclose(np.asarray(mixed.log_prob(x, (pl, ps), LO, HI)),
                               np.asarray(vdn.vamp_with_fixed(0.1).log_prob(x, (pl, ps), LO, HI)))


def test_the_collapse_warning_points_a_vdn_run_at_the_probe_and_the_bounded_prior():
    from jaxdepth import config, methods
    from jaxdepth.training import collapse

    base = config.replace(config.Config(), loss=dict(method="vdn"), run=dict(run_dir="runs/x"))
    vamp = methods.get(base).collapse_hint()
    assert "bin/probe_posterior.py --checkpoint=runs/x" in vamp and "--prior_fixed_weight" in vamp
    bounded = methods.get(config.replace(base, vdn=dict(prior_fixed_weight=0.1))).collapse_hint()
    fixed = methods.get(config.replace(base, vdn=dict(prior="fixed"))).collapse_hint()
    assert "probe_posterior" in bounded and "--prior_fixed_weight" not in bounded + fixed
    # Monodepth2's own hint (tests/test_models.py) is not VDN's
    md2 = methods.get(config.replace(base, loss=dict(method="monodepth2"))).collapse_hint()
    assert "probe_posterior" not in md2 and "--prior_fixed_weight" not in md2
    line = collapse.collapse_warning(7, "constant depth", vamp)
    assert line.startswith("WARNING: depth collapse at step 7: constant depth.")
    assert line.endswith(" " + vamp) and collapse.collapse_warning(7, "x").endswith("show it.")
