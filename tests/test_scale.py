"""Metric-scale terms: velocity (Eq. 5) and GPS-to-scale (Eq. 6) against hand-computed values
and closed-form gradients, the wrapper that adds them to any objective (exactly weight * term),
the set-up wiring (config checks, Method, datasets), and zoom augmentation keeping the
ground-truth warp consistent."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxdepth import geometry, photometric
from jaxdepth.data.augment import AugmentSettings, zoom_crop
from jaxdepth.data.batch import Batch
from jaxdepth.data.kitti import KITTIRawDataset
from jaxdepth.objectives import monodepth2 as md2
from jaxdepth.objectives import scale
from jaxdepth import config as cfg_lib
from jaxdepth.training import datasets
from jaxdepth import methods

from training_fixtures import make_dataset, tiny_config


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("synthetic_scale"))


# ----------------------------------------------------------------------------- velocity

# Two samples, two sources each: translations with norms 5, 1 | 0, 3.
T_HAND = np.array([[[3.0, 4.0, 0.0], [0.0, 0.0, 1.0]],
                   [[0.0, 0.0, 0.0], [1.0, 2.0, 2.0]]])
SPEED = np.array([2.0, -5.0])                      # the sign is ignored
STAMPS = np.array([[0.0, -0.1, 0.1], [10.0, 9.9, 10.2]])   # target first


def test_velocity_loss_hand_value():
    # targets |v| |dt|: 0.2, 0.2 | 0.5, 1.0 -> |5 - .2|, |1 - .2|, |0 - .5|, |3 - 1|
    want = (4.8 + 0.8 + 0.5 + 2.0) / 4
    got = scale.velocity_loss(jnp.asarray(T_HAND), SPEED, STAMPS)
    assert float(got) == pytest.approx(want, abs=1e-5)


def test_velocity_loss_accepts_poses_in_either_direction():
    rot = Rotation.from_rotvec([[0.1, -0.2, 0.05], [0.0, 0.3, 0.0], [0.2, 0.1, -0.1],
                                [0.0, 0.0, 0.4]]).as_matrix().reshape(2, 2, 3, 3)
    poses = np.tile(np.eye(4), (2, 2, 1, 1))
    poses[..., :3, :3], poses[..., :3, 3] = rot, T_HAND
    inverse = np.linalg.inv(poses)                 # translation -R^T t, same norm
    want = scale.velocity_loss(jnp.asarray(T_HAND), SPEED, STAMPS)
    for p in (poses, inverse):
        assert float(scale.velocity_loss(jnp.asarray(p), SPEED, STAMPS)) == pytest.approx(
            float(want), abs=1e-5)


def test_velocity_loss_gradient_closed_form_and_finite_at_zero():
    rng = np.random.default_rng(0)
    t = jnp.asarray(rng.normal(size=(3, 2, 3)), jnp.float32)
    speed, stamps = np.array([8.0, 0.5, 12.0]), np.array([[0, -.1, .1]] * 3)
    g = jax.grad(lambda x: scale.velocity_loss(x, speed, stamps))(t)
    norm = np.linalg.norm(np.asarray(t), axis=-1, keepdims=True)
    target = np.abs(speed)[:, None, None] * 0.1
    want = np.sign(norm - target) * np.asarray(t) / norm / t.shape[0] / t.shape[1]
    np.testing.assert_allclose(np.asarray(g), want, rtol=1e-4, atol=1e-7)
    # a zero-initialised pose head: the plain norm's gradient would be 0 / 0
    g0 = jax.grad(lambda x: scale.velocity_loss(x, speed, stamps))(jnp.zeros((3, 2, 3)))
    assert np.all(np.isfinite(np.asarray(g0)))


def test_velocity_loss_rejects_bad_shapes():
    with pytest.raises(ValueError, match="timestamps"):
        scale.velocity_loss(jnp.asarray(T_HAND), SPEED, STAMPS[:, :2])
    with pytest.raises(ValueError, match="speed"):
        scale.velocity_loss(jnp.asarray(T_HAND), SPEED[:1], STAMPS)
    with pytest.raises(ValueError, match="translation"):
        scale.velocity_loss(jnp.zeros((2, 2, 4)), SPEED, STAMPS)


# ----------------------------------------------------------------------------- GPS to scale

T_G2S = np.array([[[0.0, 0.0, 2.0], [0.0, 0.3, 0.4]],        # norms 2, 0.5
                  [[0.0, 0.0, 2.0], [1.2, 0.0, 1.6]]])       # norms 2, 2
GPS = np.array([[[0, 0, 0], [0, -1, 0], [0, 1.5, 0]],        # distances 1, 1.5
                [[5, 5, 1], [5, 7, 1], [5, 3, 1]]], float)    # distances 2, 2


def test_gps_to_scale_hand_value():
    # ratios 1/2, 1.5/0.5 = 3 | 1, 1 -> ((-.5)^2 + 2^2 + 0 + 0) summed per sample, batch mean
    want = (0.25 + 4.0 + 0.0) / 2
    got = scale.gps_to_scale_loss(jnp.asarray(T_G2S), GPS, eps=0.0)
    assert float(got) == pytest.approx(want, rel=1e-6)
    np.testing.assert_allclose(np.asarray(scale.gps_scale_ratios(jnp.asarray(T_G2S), GPS,
                                                                 eps=0.0)),
                               [[0.5, 3.0], [1.0, 1.0]], rtol=1e-6)
    # the default smooth floor (1 cm) changes a metre-scale ratio by < 1e-4
    assert float(scale.gps_to_scale_loss(jnp.asarray(T_G2S), GPS)) == pytest.approx(want,
                                                                                   rel=1e-3)


def test_gps_drop_altitude_uses_horizontal_components():
    t = np.array([[[3.0, 7.0, 4.0]]])              # camera y (down) dropped: |(3, 4)| = 5
    gps = np.array([[[0, 0, 0], [6.0, 8.0, 30.0]]])  # east / north: 10, up dropped
    r = scale.gps_scale_ratios(jnp.asarray(t), gps, drop_altitude=True, eps=0.0)
    assert float(r[0, 0]) == pytest.approx(2.0, rel=1e-6)
    full = scale.gps_scale_ratios(jnp.asarray(t), gps, eps=0.0)
    assert float(full[0, 0]) == pytest.approx(np.linalg.norm([6, 8, 30]) / np.linalg.norm(
        [3, 7, 4]), rel=1e-6)


def test_gps_to_scale_gradient_closed_form_and_finite_at_zero():
    rng = np.random.default_rng(1)
    t = jnp.asarray(rng.normal(size=(2, 2, 3)), jnp.float32)
    g = jax.grad(lambda x: scale.gps_to_scale_loss(x, GPS, eps=0.0))(t)
    tn = np.asarray(t, np.float64)
    n = np.linalg.norm(tn, axis=-1, keepdims=True)
    d = np.linalg.norm(GPS[:, 1:] - GPS[:, :1], axis=-1)[..., None]
    # d/dt (d/|t| - 1)^2 = 2 (d/|t| - 1) * (-d t / |t|^3), then the batch mean
    want = 2 * (d / n - 1) * (-d * tn / n ** 3) / tn.shape[0]
    np.testing.assert_allclose(np.asarray(g), want, rtol=1e-4, atol=1e-6)
    g0 = jax.grad(lambda x: scale.gps_to_scale_loss(x, GPS))(jnp.zeros((2, 2, 3)))
    assert np.all(np.isfinite(np.asarray(g0)))


def test_g2s_epoch_weight_matches_reference_schedule():
    assert float(scale.g2s_epoch_weight(0, 20)) == pytest.approx(np.exp(-19.0), rel=1e-5)
    assert float(scale.g2s_epoch_weight(19, 20)) == pytest.approx(1.0)
    assert float(scale.g2s_epoch_weight(17, 20)) == pytest.approx(np.exp(-2.0), rel=1e-6)


# ----------------------------------------------------------------------------- the wrapper

H, W = 16, 32


def _fake(rng):
    """Small DepthPoseOutputs and a Batch with oxts fields (no network involved)."""
    disps = tuple(jnp.asarray(rng.uniform(0.05, 0.9, (2, H >> s, W >> s, 1)), jnp.float32)
                  for s in range(4))
    axisangle = jnp.asarray(rng.normal(scale=0.05, size=(2, 2, 3)), jnp.float32)
    translation = jnp.asarray(rng.normal(scale=0.5, size=(2, 2, 3)), jnp.float32)
    images = rng.random((2, 3, H, W, 3)).astype(np.float32)
    K = np.tile(np.array([[20.0, 0, 15.5], [0, 20, 7.5], [0, 0, 1]], np.float32), (2, 1, 1))
    pyramid = tuple(images[:, 0, ::2 ** s, ::2 ** s] for s in (1, 2, 3))
    batch = Batch(images=images, images_aug=images, K=K, pyramid=pyramid,
                  speed=np.array([9.0, 11.0], np.float32),
                  timestamps=np.array([[0, -0.1, 0.1], [0, -0.1, 0.1]]),
                  gps=(rng.normal(size=(2, 3, 3)) * 2).astype(np.float32))
    return md2.DepthPoseOutputs(disps, axisangle, translation), batch


def _cfg(**scale_fields):
    cfg = cfg_lib.replace(cfg_lib.Config(), data=dict(height=H, width=W),
                          optim=dict(num_epochs=20))
    return dataclasses.replace(cfg, scale=cfg_lib.ScaleConfig(**scale_fields))


def test_wrapper_adds_exactly_weight_times_term():
    outputs, batch = _fake(np.random.default_rng(2))
    key = jax.random.key(0)
    base = md2.make_objective(_cfg())
    loss0, aux0 = base(outputs, batch, key)
    wrapped = scale.with_scale_terms(base, _cfg(velocity_weight=0.1, gps_weight=0.05))
    loss, aux = wrapped(outputs, batch, key)
    # independent reference: numpy norms of the raw (un-inverted) translations
    t = np.asarray(outputs.translation, np.float64)
    n = np.linalg.norm(t, axis=-1)
    lv = np.mean(np.abs(n - np.asarray(batch.speed)[:, None] * 0.1))
    d = np.linalg.norm(batch.gps[:, 1:] - batch.gps[:, :1], axis=-1)
    ratio = d / np.sqrt(n ** 2 + scale.G2S_MIN_TRANSLATION ** 2)
    lg = np.mean(np.sum((ratio - 1) ** 2, axis=1))
    assert float(loss) == pytest.approx(float(loss0) + 0.1 * lv + 0.05 * lg, rel=1e-5)
    assert float(aux["velocity_loss"]) == pytest.approx(lv, rel=1e-5)
    assert float(aux["gps_loss"]) == pytest.approx(lg, rel=1e-5)
    assert float(aux["gps_scale"]) == pytest.approx(np.mean(ratio), rel=1e-5)
    for k, v in aux0.items():
        assert float(aux[k]) == pytest.approx(float(v))
    # no term enabled: the objective is returned as it is
    assert scale.with_scale_terms(base, _cfg()) is base


def test_wrapper_epoch_schedule_and_missing_fields():
    outputs, batch = _fake(np.random.default_rng(3))
    key = jax.random.key(0)

    def base(o, b, k):
        return jnp.float32(0.25), {}

    sched = scale.with_scale_terms(base, _cfg(gps_weight=2.0, gps_weight_schedule="g2s_epoch"))
    const = scale.with_scale_terms(base, _cfg(gps_weight=2.0))
    lg = float(const(outputs, batch, key)[1]["gps_loss"])
    loss, aux = sched(outputs, batch, key, epoch=18)          # num_epochs = 20: weight 2 e^-1
    assert float(loss) == pytest.approx(0.25 + 2.0 * np.exp(-1.0) * lg, rel=1e-5)
    assert float(aux["gps_weight"]) == pytest.approx(2.0 * np.exp(-1.0), rel=1e-6)
    # under jit with a traced epoch, as a train step would pass it
    jl = jax.jit(lambda e: sched(outputs, batch, key, epoch=e)[0])(jnp.int32(18))
    assert float(jl) == pytest.approx(float(loss), rel=1e-6)
    with pytest.raises(ValueError, match="without `epoch`"):
        sched(outputs, batch, key)
    vel = scale.with_scale_terms(base, _cfg(velocity_weight=0.1))
    with pytest.raises(ValueError, match="--velocity_weight.*speed, timestamps"):
        vel(outputs, batch._replace(speed=None, timestamps=None), key)
    with pytest.raises(ValueError, match="--gps_weight.*gps"):
        const(outputs, batch._replace(gps=None), key)


def test_velocity_warmup_switches_the_weight_at_the_epoch():
    """Weight 0.02 in epochs 0-7, 0.3 from epoch 8 (traced epoch under jit too); the term
    itself is the constant-weight one's."""
    outputs, batch = _fake(np.random.default_rng(5))
    key = jax.random.key(0)

    def base(o, b, k):
        return jnp.float32(0.5), {}

    warm = scale.with_scale_terms(base, _cfg(velocity_weight=0.3, velocity_warmup_epochs=8,
                                             velocity_warmup_weight=0.02))
    assert warm.needs_epoch
    assert not scale.with_scale_terms(base, _cfg(velocity_weight=0.3)).needs_epoch
    lv = float(scale.with_scale_terms(base, _cfg(velocity_weight=1.0))(
        outputs, batch, key)[1]["velocity_loss"])
    step = jax.jit(lambda e: warm(outputs, batch, key, epoch=e)[0])
    for epoch, w in ((0, 0.02), (7, 0.02), (8, 0.3), (19, 0.3)):
        loss, aux = warm(outputs, batch, key, epoch=epoch)
        assert float(loss) == pytest.approx(0.5 + w * lv, rel=1e-5)
        assert float(aux["velocity_weight"]) == pytest.approx(w)
        assert float(step(jnp.int32(epoch))) == pytest.approx(float(loss), rel=1e-6)
    with pytest.raises(ValueError, match="without `epoch`"):
        warm(outputs, batch, key)
    with pytest.raises(cfg_lib.ConfigError, match="--velocity_warmup_epochs=8: needs"):
        cfg_lib.validate(cfg_lib.replace(
            _cfg(velocity_warmup_epochs=8, velocity_warmup_weight=0.1),
            data=dict(height=64, width=64)))


def test_pair_translations_invert_frames_before_the_target():
    outputs, _ = _fake(np.random.default_rng(4))
    got = np.asarray(scale.pair_translations(outputs, (0, -1, 1)))
    for b in range(2):
        for j, invert in ((0, True), (1, False)):
            M = np.eye(4)
            M[:3, :3] = Rotation.from_rotvec(np.asarray(outputs.axisangle[b, j])).as_matrix()
            M[:3, 3] = np.asarray(outputs.translation[b, j])
            want = (np.linalg.inv(M) if invert else M)[:3, 3]
            np.testing.assert_allclose(got[b, j], want, atol=1e-6)


def test_wrapper_reads_any_outputs_with_translations():
    """VDN / plane outputs are other NamedTuples with the same pose fields; outputs with only
    `translation` use it as is; outputs without it are rejected by name."""
    from typing import NamedTuple

    class Other(NamedTuple):
        mu: jnp.ndarray
        translation: jnp.ndarray

    outputs, batch = _fake(np.random.default_rng(5))
    wrapped = scale.with_scale_terms(lambda o, b, k: (jnp.float32(0.0), {}),
                                     _cfg(velocity_weight=1.0))
    loss, _ = wrapped(Other(outputs.disps[0], outputs.translation), batch, jax.random.key(0))
    want = scale.velocity_loss(outputs.translation, batch.speed, batch.timestamps)
    assert float(loss) == pytest.approx(float(want), rel=1e-6)

    class NoPose(NamedTuple):
        mu: jnp.ndarray

    with pytest.raises(TypeError, match="translation"):
        wrapped(NoPose(outputs.disps[0]), batch, jax.random.key(0))


# ----------------------------------------------------------------------------- set-up wiring

def test_config_checks_name_the_flag():
    base = cfg_lib.replace(cfg_lib.Config(), data=dict(height=64, width=96))
    ok = cfg_lib.validate(dataclasses.replace(
        base, scale=cfg_lib.ScaleConfig(velocity_weight=0.1, gps_weight=1.0)))
    assert ok.scale.gps_weight == 1.0
    bad = [(dict(velocity_weight=-0.1), "--velocity_weight=-0.1"),
           (dict(gps_weight=1.0, gps_weight_schedule="linear"), "--gps_weight_schedule=linear")]
    for fields, msg in bad:
        with pytest.raises(cfg_lib.ConfigError, match=msg):
            cfg_lib.validate(dataclasses.replace(base, scale=cfg_lib.ScaleConfig(**fields)))
    odom = cfg_lib.replace(base, data=dict(dataset="kitti_odom"))
    with pytest.raises(cfg_lib.ConfigError, match="--gps_weight=1.0: KITTI odometry has no GPS"):
        cfg_lib.validate(dataclasses.replace(odom, scale=cfg_lib.ScaleConfig(gps_weight=1.0)))


def _one_parameter_metrics(objective, steps, steps_per_epoch):
    """The metrics of `steps` steps of make_train_step around `objective` on a one-parameter
    network (one compiled step throughout; building without steps_per_epoch fails)."""
    import flax.linen as nn
    import optax

    from jaxdepth.training import step as step_lib

    class One(nn.Module):
        @nn.compact
        def __call__(self, batch, train=False):
            return self.param("w", nn.initializers.ones, ())

    model, opt = One(), optax.sgd(0.0)
    params = model.init(jax.random.key(0), None)["params"]
    state = {"params": params, "batch_stats": {}, "opt_state": opt.init(params),
             "step": jnp.int32(0)}
    with pytest.raises(ValueError, match="steps_per_epoch"):
        step_lib.make_train_step(model, objective, opt)
    fn = step_lib.make_train_step(model, objective, opt, steps_per_epoch=steps_per_epoch)
    seen = []
    for _ in range(steps):
        state, met = fn(state, None, jax.random.key(1))
        seen.append(met)
    assert fn._cache_size() == 1
    return seen


def test_train_step_passes_the_epoch_to_an_epoch_dependent_objective():
    """make_train_step gives a `needs_epoch` objective step // steps_per_epoch, traced (one
    compiled step across epochs), and refuses to build without steps_per_epoch."""
    def objective(w, batch, key, epoch=None):
        return w ** 2, {"epoch": epoch, "weight": scale.g2s_epoch_weight(epoch, 5)}

    objective.needs_epoch = True
    seen = [(int(m["epoch"]), float(m["weight"]))
            for m in _one_parameter_metrics(objective, 7, steps_per_epoch=3)]
    assert [e for e, _ in seen] == [0, 0, 0, 1, 1, 1, 2]
    np.testing.assert_allclose([w for _, w in seen], np.exp(np.array([e for e, _ in seen]) - 4.0),
                               rtol=1e-6)


def test_train_step_passes_the_progress_to_a_progress_dependent_objective():
    """A `needs_progress` objective (VDN's --kl_warmup_epochs) gets (step + 1) /
    steps_per_epoch, traced (one compiled step), and the step needs steps_per_epoch."""
    def objective(w, batch, key, progress=None):
        return w ** 2, {"progress": progress}

    objective.needs_progress = True
    seen = [float(m["progress"]) for m in _one_parameter_metrics(objective, 6, steps_per_epoch=4)]
    np.testing.assert_allclose(seen, np.arange(1, 7) / 4.0, rtol=1e-7)


def test_validation_selects_scale_supervised_checkpoints_without_median_scaling(tmp_path):
    """With a velocity term, or with ground-truth poses (metric warps, the ScanNet protocol),
    the best checkpoint is chosen by the unscaled abs_rel: a model that is exact up to a
    factor 2 scores 0 median-scaled but 0.5 metric."""
    from types import SimpleNamespace

    rng = np.random.default_rng(0)
    gt = rng.uniform(2.0, 50.0, (2, 8, 12))

    class Loader:
        def epoch(self, e):
            yield SimpleNamespace(depth_gt=gt, images=None)

    results = {}
    for name, over in (("plain", {}), ("velocity", dict(scale=dict(velocity_weight=0.1))),
                       ("gt_poses", dict(model=dict(pose_source="gt")))):
        cfg = tiny_config(tmp_path, tmp_path / "run", **over)
        method = methods.get(cfg)
        method._validation_depth = lambda variables, batch: (batch.depth_gt / 2.0)[..., None]
        method.variables = staticmethod(lambda state: None)
        results[name] = method.validate(None, Loader(), cfg)
    plain = results.pop("plain")
    assert plain["abs_rel"] == pytest.approx(0.0, abs=1e-9) and plain["select"] == plain["abs_rel"]
    assert "metric_abs_rel" not in plain
    for name, metric in results.items():
        assert metric["abs_rel"] == pytest.approx(0.0, abs=1e-9), name
        assert metric["metric_abs_rel"] == pytest.approx(0.5), name
        assert metric["select"] == metric["metric_abs_rel"], name
        assert metric["scale_ratio"] == pytest.approx(2.0), name


def test_method_wraps_its_objective_once(tmp_path):
    plain = methods.get(tiny_config(tmp_path, tmp_path / "run"))
    assert not hasattr(plain.objective, "base_objective")
    cfg = tiny_config(tmp_path, tmp_path / "run", scale=dict(velocity_weight=0.1))
    wrapped = methods.get(cfg).objective
    assert not hasattr(wrapped.base_objective, "base_objective")


def test_training_loader_brings_relative_oxts_fields(data_root, tmp_path):
    cfg = tiny_config(data_root, tmp_path / "run", scale=dict(velocity_weight=0.1))
    batch = next(iter(datasets.build_loaders(cfg).train.epoch(0)))
    # absolute times (~1.3e9 s) would keep no sub-second precision in float32
    np.testing.assert_array_equal(batch.timestamps[:, 0], 0.0)
    np.testing.assert_allclose(batch.timestamps[:, 1:], [[-0.1, 0.1]] * 2, atol=1e-6)
    assert batch.speed.shape == (2,) and np.all(batch.speed > 5)
    assert batch.gps.shape == (2, 3, 3)
    np.testing.assert_allclose(np.linalg.norm(batch.gps[:, 1:] - batch.gps[:, :1], axis=-1),
                               0.1 * batch.speed[:, None] * np.ones((1, 2)), rtol=0.05)
    plain = next(iter(datasets.build_loaders(tiny_config(data_root, tmp_path)).train.epoch(0)))
    assert plain.speed is None and plain.timestamps is None


# ----------------------------------------------------------------------------- zoom and warp

def _median_warp_error(images, depth, K, poses):
    """Median photometric error of the sources warped into the target with the true depth and
    poses, over pixels with depth that land inside the source."""
    n = images.shape[0] - 1
    d = jnp.asarray(depth)[None, ..., None]
    has = d > 0
    dep = jnp.broadcast_to(jnp.where(has, d, 1.0), (n,) + d.shape[1:])
    warped, valid = geometry.warp(jnp.asarray(images[1:]), dep,
                                  jnp.broadcast_to(jnp.asarray(K, jnp.float32), (n, 3, 3)),
                                  jnp.asarray(poses[1:]))
    target = jnp.broadcast_to(jnp.asarray(images[0]), warped.shape)
    err = photometric.reprojection_error(warped, target, 0.85)
    mask = ((valid * has) > 0)[..., 0]
    return float(jnp.median(err[mask]))


def test_zoom_keeps_the_ground_truth_warp_consistent(data_root):
    """Zoom (Jiang et al., RA-L 2022, as the reference code: all frames, depth and K) leaves the true
    depth and poses a valid explanation of the zoomed frames; zooming only the target, or
    not the depth, does not."""
    def dataset(p):
        return KITTIRawDataset(str(data_root), split_file=str(data_root / "splits" /
                                                              "train_files.txt"),
                               height=64, width=192, is_train=True, load_poses=True,
                               load_depth_gt=True,
                               augment=AugmentSettings(color_jitter=False, flip=False,
                                                       zoom_prob=p))
    zoomed, plain = dataset(1.0), dataset(0.0)
    ok, ident, target_only, depth_unzoomed, unzoomed = [], [], [], [], []
    for i in range(len(zoomed)):
        s, s0 = zoomed.load(i, 0), plain.load(i, 0)
        assert s.zoom is not None
        if max(s.zoom) > 0.9:
            continue
        fx, fy = s.zoom
        np.testing.assert_allclose(s.K[[0, 1], [0, 1]], s0.K[[0, 1], [0, 1]] / [
            round(fx * 192) / 192, round(fy * 64) / 64], rtol=1e-6)
        ok.append(_median_warp_error(s.images, s.depth_gt, s.K, s.poses_gt))
        unzoomed.append(_median_warp_error(s0.images, s0.depth_gt, s0.K, s0.poses_gt))
        ident.append(float(jnp.median(photometric.reprojection_error(
            jnp.asarray(s.images[1:]), jnp.broadcast_to(jnp.asarray(s.images[0]),
                                                         s.images[1:].shape), 0.85))))
        tgt, K2, (dep,) = zoom_crop(s0.images[:1], s0.K, fx, fy, [s0.depth_gt])
        target_only.append(_median_warp_error(np.concatenate([tgt, s0.images[1:]]), dep, K2,
                                              s.poses_gt))
        depth_unzoomed.append(_median_warp_error(s.images, s0.depth_gt, s.K, s.poses_gt))
    assert len(ok) >= 3, "too few strongly zoomed samples"
    ok = np.mean(ok)
    # The zoomed frames are upsampled crops (blurrier), hence a little above the unzoomed error.
    assert ok < 4.0 * np.mean(unzoomed)
    assert ok < 0.5 * np.mean(ident)
    assert ok < 0.2 * np.mean(target_only)
    assert ok < 0.75 * np.mean(depth_unzoomed)
