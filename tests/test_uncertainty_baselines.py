"""The uncertainty baselines against hand formulas (numpy / scipy densities), their networks'
parameter trees (shapes only, no compile), teacher loading for self-teaching, config checks,
and the material statistics of the uncertainty evaluation."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.special
import scipy.stats

from jaxdepth import geometry, photometric
from jaxdepth.data.batch import Batch
from jaxdepth.models.vdn_net import flat_colour_init
from jaxdepth.objectives import discrete, monodepth2 as md2
from jaxdepth.objectives import photometric_uncertainty as pu, self_teaching as st
from jaxdepth.objectives.vdn import VDNOutputs
from jaxdepth import config as cfg_lib
from jaxdepth import methods
from jaxdepth.config import Config, ConfigError, replace

B, F, H, W = 1, 3, 16, 32
FRAMES = (0, -1, 1)


# ----------------------------------------------------------------------- discrete volume

def test_discrete_moments_match_numpy():
    rng = np.random.default_rng(0)
    n = 128
    logits = rng.normal(0, 3, (2, 3, 4, n)).astype(np.float32)
    got = np.asarray(discrete.disparity_moments(jnp.asarray(logits), discrete.bin_centres(n)))
    c = np.arange(n) / (n - 1.0)
    p = scipy.special.softmax(logits.astype(np.float64), axis=-1)
    mean = (p * c).sum(-1)
    var = (p * c**2).sum(-1) - mean**2                 # float64: no cancellation issue here
    np.testing.assert_allclose(got[..., 0], mean, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(got[..., 1], var, rtol=1e-4, atol=1e-8)


def test_discrete_moments_extremes():
    n = 16
    c = np.arange(n) / (n - 1.0)
    peaked = np.full((n, n), -200.0, np.float32) + 400.0 * np.eye(n, dtype=np.float32)
    got = np.asarray(discrete.disparity_moments(jnp.asarray(peaked), discrete.bin_centres(n)))
    np.testing.assert_allclose(got[:, 0], c, atol=1e-6)
    assert np.all(got[:, 1] >= 0) and got[:, 1].max() < 1e-10
    flat = np.asarray(discrete.disparity_moments(jnp.zeros((1, n)), discrete.bin_centres(n)))
    np.testing.assert_allclose(flat[0], [0.5, np.var(c)], rtol=1e-5)
    with pytest.raises(ValueError, match="expected 16"):
        discrete.moments_head(16)(jnp.zeros((1, 2, 2, 8)))


@pytest.mark.parametrize("n, mean", [(16, 0.3), (128, 0.0404), (128, 0.9), (128, 0.002)])
def test_discrete_mean_logits_give_the_maximum_entropy_distribution_of_that_mean(n, mean):
    logits = np.asarray(discrete.mean_logits(n, mean), np.float64)
    c = np.arange(n) / (n - 1.0)
    p = scipy.special.softmax(logits)
    np.testing.assert_allclose(np.sum(p * c), mean, rtol=1e-9)
    # linear in the centres (an exponential family), so every other distribution over the
    # bins with the same sum and mean has less entropy: perturb along directions that keep both
    np.testing.assert_allclose(np.diff(logits), np.diff(logits)[0], rtol=1e-9, atol=1e-12)
    entropy = -np.sum(p * np.log(p))
    rng = np.random.default_rng(n)
    A = np.stack([p, p * c])             # q = p (1 + d) keeps the sum and mean iff A d = 0
    for _ in range(20):
        d = rng.normal(size=n)
        d -= A.T @ np.linalg.solve(A @ A.T, A @ d)
        q = p * (1.0 + 0.5 * d / np.abs(d).max())
        np.testing.assert_allclose([q.sum(), np.sum(q * c)], [1.0, mean], rtol=1e-9)
        assert -np.sum(q * np.log(q)) < entropy
    # the network head's activation reads the same mean back
    got = discrete.disparity_moments(jnp.asarray(logits, jnp.float32)[None],
                                     discrete.bin_centres(n))
    np.testing.assert_allclose(float(got[0, 0]), mean, rtol=1e-4)
    with pytest.raises(ValueError, match="in \\(0, 1\\)"):
        discrete.mean_logits(n, 1.0)


# ----------------------------------------------------------------- the likelihood terms

def test_laplacian_nll_is_the_laplace_negative_log_density():
    rng = np.random.default_rng(1)
    pred, target = rng.random(50), rng.random(50)
    log_b = rng.uniform(-6, 2, 50)
    got = np.asarray(st.laplacian_nll(jnp.asarray(pred), jnp.asarray(target),
                                      jnp.asarray(log_b)))
    want = -scipy.stats.laplace.logpdf(target, loc=pred, scale=np.exp(log_b)) - np.log(2.0)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    # minimised at b = |residual|
    r = np.abs(pred - target)
    g = jax.vmap(jax.grad(st.laplacian_nll, argnums=2))(
        jnp.asarray(pred), jnp.asarray(target), jnp.log(jnp.asarray(r)))
    np.testing.assert_allclose(np.asarray(g), 0.0, atol=1e-5)


def test_scaled_error_nll_is_eq3_negative_log_density():
    """Eq. 3, p(e) = exp(-e / s) / s, is the exponential density of the error with scale s."""
    rng = np.random.default_rng(2)
    e, log_s = rng.random(40) * 0.5, rng.uniform(-8, 2, 40)
    got = np.asarray(pu.scaled_error_nll(jnp.asarray(e), jnp.asarray(log_s)))
    want = -scipy.stats.expon.logpdf(e, scale=np.exp(log_s))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    # negative errors (identity error + tie-breaking noise) are treated as 0
    np.testing.assert_allclose(np.asarray(pu.scaled_error_nll(jnp.asarray(-1e-5), -3.0)), -3.0)
    np.testing.assert_allclose(np.asarray(pu.clip_log_scale(jnp.asarray([-50.0, 0.0, 50.0]))),
                               [np.log(1e-5), 0.0, np.log(10.0)], rtol=1e-6)


def _batch_and_motion(seed=0):
    rng = np.random.default_rng(seed)
    images = rng.random((B, F, H, W, 3)).astype(np.float32)
    K = np.array([[[0.58 * W, 0, W / 2 - 0.5], [0, 1.92 * H, H / 2 - 0.5], [0, 0, 1]]],
                 np.float32)
    pyramid = tuple(rng.random((B, H >> s, W >> s, 3)).astype(np.float32) for s in (1, 2, 3))
    aa = jnp.asarray(rng.normal(0, 0.02, (B, F - 1, 3)), jnp.float32)
    tr = jnp.asarray(rng.normal(0, 0.3, (B, F - 1, 3)), jnp.float32)
    return Batch(images=images, images_aug=images, K=K, pyramid=pyramid), aa, tr, rng


def test_photometric_uncertainty_loss_matches_hand_formula():
    batch, aa, tr, rng = _batch_and_motion()
    disp = jnp.asarray(rng.uniform(0.02, 0.3, (B, H, W, 1)), jnp.float32)
    log_s = jnp.asarray(rng.uniform(-4, 0, (B, H, W, 1)), jnp.float32)
    out = VDNOutputs((disp,), (log_s,), aa, tr)
    loss, aux = jax.jit(lambda o: pu.photometric_uncertainty_loss(
        o, batch, jax.random.key(0), frame_ids=FRAMES, scales=(0,), identity_noise=0.0,
        disparity_smoothness=1e-3))(out)
    # reference: Monodepth2's per-pixel error (min over identity and warped sources), then
    # e / sigma + log sigma by hand in float64
    _, depth = geometry.disp_to_depth(disp, 0.1, 100.0)
    T = md2.source_poses(aa, tr, FRAMES)
    reproj = md2.reprojection_errors(batch.images, depth, batch.K, T, 0.85)
    ident = md2.identity_errors(batch.images, 0.85)
    e = np.asarray(jnp.min(jnp.concatenate([ident, reproj], -1), -1, keepdims=True), np.float64)
    s = np.asarray(log_s, np.float64)
    smooth = float(photometric.smoothness(photometric.normalize_disparity(disp),
                                          batch.images[:, 0]))
    np.testing.assert_allclose(float(loss), np.mean(e / np.exp(s) + s) + 1e-3 * smooth,
                               rtol=1e-5)
    np.testing.assert_allclose(float(aux["photometric"]), e.mean(), rtol=1e-5)


def test_photometric_uncertainty_loss_with_ground_truth_poses_warps_with_batch_poses():
    """--pose_source=gt: the same loss as with a pose network that predicted those poses."""
    batch, aa, tr, rng = _batch_and_motion(4)
    disp = jnp.asarray(rng.uniform(0.02, 0.3, (B, H, W, 1)), jnp.float32)
    log_s = jnp.asarray(rng.uniform(-4, 0, (B, H, W, 1)), jnp.float32)
    T = md2.source_poses(aa, tr, FRAMES)
    poses_gt = jnp.concatenate([jnp.broadcast_to(jnp.eye(4), (B, 1, 4, 4)), T], axis=1)
    kw = dict(frame_ids=FRAMES, scales=(0,), identity_noise=0.0)
    want, want_aux = pu.photometric_uncertainty_loss(VDNOutputs((disp,), (log_s,), aa, tr),
                                                     batch, jax.random.key(0), **kw)
    got, got_aux = pu.photometric_uncertainty_loss(
        VDNOutputs((disp,), (log_s,), None, None), batch._replace(poses_gt=poses_gt),
        jax.random.key(0), pose_fn=md2.ground_truth_poses, **kw)
    np.testing.assert_allclose(float(got), float(want), rtol=1e-6)
    np.testing.assert_allclose(float(got_aux["translation_norm"]),
                               np.linalg.norm(np.asarray(tr), axis=-1).mean(), rtol=1e-5)


def test_self_teaching_loss_matches_hand_formula_over_scales():
    rng = np.random.default_rng(3)
    batch, _, _, _ = _batch_and_motion()
    disps = tuple(jnp.asarray(rng.random((B, H >> s, W >> s, 1)), jnp.float32) for s in (0, 1))
    logs = tuple(jnp.asarray(rng.uniform(-3, 0, (B, H >> s, W >> s, 1)), jnp.float32)
                 for s in (0, 1))
    teacher = jnp.asarray(rng.random((B, H, W, 1)), jnp.float32)
    loss, _ = st.self_teaching_loss(st.SelfTeachingOutputs(disps, logs, teacher), batch, None)
    terms = []
    for d, ls in zip(disps, logs):
        d = np.asarray(jax.image.resize(d, (B, H, W, 1), "bilinear"), np.float64)
        b = np.exp(np.asarray(jax.image.resize(ls, (B, H, W, 1), "bilinear"), np.float64))
        terms.append(np.mean(np.abs(d - np.asarray(teacher)) / b + np.log(b)))
    np.testing.assert_allclose(float(loss), np.mean(terms), rtol=1e-5)


# ------------------------------------------------------------- networks (shapes only)

def _tiny_cfg(method, **vdn):
    return replace(Config(), data=dict(height=64, width=96), loss=dict(method=method),
                   vdn=dict(num_pseudo_inputs=3, num_bins=16, teacher_checkpoint="unused",
                            **vdn))


def _spec_batch(frames=3):
    f32 = jnp.float32
    return Batch(images=jax.ShapeDtypeStruct((2, frames, 64, 96, 3), f32),
                 images_aug=jax.ShapeDtypeStruct((2, frames, 64, 96, 3), f32),
                 K=jax.ShapeDtypeStruct((2, 3, 3), f32))


def _param_shapes(method):
    return jax.eval_shape(lambda b: method.model.init(jax.random.key(0), b), _spec_batch())


@pytest.mark.parametrize("name", ["vdn", "photometric_uncertainty", "discrete",
                                  "self_teaching"])
def test_method_networks(name):
    method = methods.get(_tiny_cfg(name))
    params = _param_shapes(method)["params"]
    dec = params["depth"]["decoder"]
    if name == "discrete":
        assert dec["head_0"]["kernel"].shape[-1] == 16 and "pose" in params
    else:
        assert "scale_decoder" in params["depth"]
        assert (params["depth"]["scale_decoder"]["head_0"]["kernel"].shape ==
                dec["head_0"]["kernel"].shape)
    assert ("pseudo_inputs" in params) == (name == "vdn")
    if name == "vdn":
        assert params["pseudo_inputs"]["images"].shape == (3, 64, 96, 3)
    assert ("teacher" in params) == (name == "self_teaching")
    assert ("pose" in params) == (name != "self_teaching")


@pytest.mark.parametrize("name", ["photometric_uncertainty", "discrete", "self_teaching"])
def test_baselines_under_the_scannet_protocol(name):
    """--pose_source=gt builds no pose network; --init_depth starts every baseline's depth
    there: the sigmoid heads' bias is the depth's logit, the discrete volume's bias the bins'
    logits of that mean disparity."""
    cfg = cfg_lib.validate(replace(_tiny_cfg(name), data=dict(dataset="scannet"), model=dict(
        pose_source="gt", init_depth=2.0, min_depth=0.1, max_depth=10.0)))
    params = _param_shapes(methods.get(cfg))["params"]
    assert "pose" not in params
    bias_shape = params["depth"]["decoder"]["head_0"]["bias"].shape
    variables = methods.get(cfg).model.init(
        jax.random.key(0), jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), _spec_batch()))
    bias = np.asarray(variables["params"]["depth"]["decoder"]["head_0"]["bias"])
    sig = (1 / 2.0 - 1 / 10.0) / (1 / 0.1 - 1 / 10.0)
    if name == "discrete":
        assert bias_shape == (16,)
        c = np.arange(16) / 15.0
        np.testing.assert_allclose(np.sum(scipy.special.softmax(bias) * c), sig, rtol=1e-5)
    else:
        np.testing.assert_allclose(bias, np.log(sig / (1 - sig)), rtol=1e-6)


def test_fixed_prior_network_has_no_pseudo_inputs():
    params = _param_shapes(methods.get(_tiny_cfg("vdn", prior="fixed")))["params"]
    assert "pseudo_inputs" not in params


def test_pseudo_images_start_as_flat_random_colours():
    x = np.asarray(flat_colour_init(jax.random.key(0), (5, 8, 12, 3)))
    assert np.all((x >= 0) & (x <= 1))
    np.testing.assert_array_equal(x, np.broadcast_to(x[:, :1, :1], x.shape))
    assert len({tuple(c) for c in x[:, 0, 0]}) == 5


def test_self_teaching_loads_the_teacher_from_a_monodepth2_checkpoint(tmp_path):
    from jaxdepth.training.checkpoint import Checkpointer
    from jaxdepth.training.loop import pretrained_state

    rng = np.random.default_rng(0)
    teacher_cfg = replace(Config(), data=dict(height=64, width=96))
    teacher = methods.get(teacher_cfg)
    tvars = jax.tree.map(lambda s: rng.random(s.shape).astype(s.dtype), _param_shapes(teacher))
    ck = Checkpointer(str(tmp_path / "teacher"), keep=1, async_save=False)
    ck.save(1, {"params": tvars["params"], "batch_stats": tvars["batch_stats"]},
            {"step": 1, "config": __import__("json").loads(teacher_cfg.to_json())})
    ck.close()
    cfg = _tiny_cfg("self_teaching")
    cfg = replace(cfg, vdn=dict(teacher_checkpoint=str(tmp_path / "teacher")))
    student = methods.get(cfg)
    spec = _param_shapes(student)
    state = {k: jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), spec[k])
             for k in ("params", "batch_stats")}
    loaded = pretrained_state(student, state, cfg)
    want = tvars["params"]["depth"]["decoder"]["head_0"]["kernel"]
    got = loaded["params"]["teacher"]["decoder"]["head_0"]["kernel"]
    np.testing.assert_array_equal(np.asarray(got), want)
    got_bn = loaded["batch_stats"]["teacher"]["encoder"]["bn1"]["mean"]
    np.testing.assert_array_equal(np.asarray(got_bn),
                                  tvars["batch_stats"]["depth"]["encoder"]["bn1"]["mean"])
    # the student is left alone
    assert float(jnp.abs(loaded["params"]["depth"]["decoder"]["head_0"]["kernel"]).max()) == 0
    with pytest.raises(ConfigError, match="teacher_checkpoint"):
        pretrained_state(student, state, replace(cfg, vdn=dict(teacher_checkpoint="/nope")))


@pytest.mark.parametrize("changes, flag", [
    (dict(vdn=dict(prior="gaussian")), "--prior"),
    (dict(vdn=dict(num_test_samples=1)), "--num_test_samples"),
    (dict(vdn=dict(num_samples=0)), "--num_samples"),
    (dict(vdn=dict(kl_weight=-1.0)), "--kl_weight"),
    (dict(loss=dict(method="self_teaching")), "--teacher_checkpoint"),
    (dict(loss=dict(method="planes"), model=dict(init_depth=2.0)),
     "--init_depth=2.0: only for --method=monodepth2 / vdn / photometric_uncertainty / "
     "discrete / self_teaching, not planes"),
    (dict(loss=dict(method="discrete"), model=dict(disp_restoring_bound=12.0)),
     "--disp_restoring_bound=12.0: only for"),
])
def test_config_errors_name_the_flag(changes, flag):
    with pytest.raises(ConfigError, match=flag):
        cfg_lib.validate(replace(Config(), **changes))


# ------------------------------------------------------------------ material statistics

def test_uncertainty_by_material_normalises_per_image_and_pools():
    from jaxdepth.evaluation.uncertainty import uncertainty_by_material

    mat = np.array([[5, 5, 6, 7], [0, 5, 6, 7]])
    gt = np.array([[4.0, 4.0, 5.0, 6.0], [0.0, 4.0, 5.0, 6.0]])
    u1 = np.array([[1.0, 1.0, 3.0, 3.0], [9.0, 1.0, 3.0, 3.0]])     # median over GT pixels 3
    out = uncertainty_by_material({"material": [mat, mat], "depth_gt": [gt, gt],
                                   "uncertainty": [u1, 10 * u1]})
    tl, tx = out["textureless (6, 7)"], out["textured (5)"]
    assert tl["pixels"] == 8 and tx["pixels"] == 6
    np.testing.assert_allclose(tl["uncertainty"], 1.0)
    np.testing.assert_allclose(tx["uncertainty"], 1.0 / 3.0)
    np.testing.assert_allclose(tl["mean_depth"], 5.5)
    assert out["paired"] == {"images": 2, "fraction_textureless_higher": 1.0}


def test_uncertainty_by_material_at_matched_depth_removes_the_depth_confound():
    """A depth variance that only grows with depth (u = depth^4, no texture effect) makes far
    textured pixels look more uncertain when pooled, but equal within each depth bin; a real
    texture effect (x3 on textureless) shows in every bin."""
    from jaxdepth.evaluation.uncertainty import (format_material_table,
                                                          uncertainty_by_material)

    rng = np.random.default_rng(0)
    h, w = 20, 40
    mat = np.full((h, w), 5)
    mat[:, : w // 2] = 6                              # left half textureless
    gts, mats, pure, texture = [], [], [], []
    for _ in range(3):
        gt = rng.uniform(5.0, 12.0, (h, w))
        gt[:, w // 2:] += rng.choice([0.0, 20.0], (h, w // 2))   # textured: some of it far
        gts.append(gt)
        mats.append(mat)
        pure.append(gt ** 4)
        texture.append(gt ** 4 * np.where(mat == 6, 3.0, 1.0))
    bins = ((5.0, 12.0), (25.0, 32.0))
    out = uncertainty_by_material({"material": mats, "depth_gt": gts, "uncertainty": pure},
                                  depth_bins=bins, min_pixels=5)
    assert out["textured (5)"]["uncertainty"] > 2 * out["textureless (6, 7)"]["uncertainty"]
    first = out["by_depth"][0]
    assert first["paired_images"] == 3
    ratio = first["textureless (6, 7)"]["uncertainty"] / first["textured (5)"]["uncertainty"]
    assert 0.8 < ratio < 1.25                          # same depths, same variance
    assert out["by_depth"][1]["textureless (6, 7)"]["images"] == 0   # no far textureless
    out = uncertainty_by_material({"material": mats, "depth_gt": gts, "uncertainty": texture},
                                  depth_bins=bins, min_pixels=5)
    first = out["by_depth"][0]
    ratio = first["textureless (6, 7)"]["uncertainty"] / first["textured (5)"]["uncertainty"]
    assert 2.4 < ratio < 3.75 and first["fraction_first_higher"] == 1.0
    assert "at matched ground-truth depth" in format_material_table(out)
