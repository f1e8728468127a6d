"""ManyDepth (--method manydepth): the cost volume against an analytic scene and a brute-force
reference, the adaptive depth range against a hand computation and through a checkpoint, the
lookup augmentations switching the multi-frame reprojection loss off, and the freeze."""
from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import ndimage

from jaxdepth import cost_volume as cv
from jaxdepth.models import manydepth_net as mdn
from jaxdepth.models.outputs import ManyDepthOutputs
from jaxdepth.objectives import manydepth as md_obj
from jaxdepth.objectives import monodepth2 as md2_obj

from training_fixtures import BATCH, HEIGHT, WIDTH, tiny_config


# ----------------------------------------------------------------------------- cost volume

def _K(fx, fy, cx, cy, b=1):
    return np.tile(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64), (b, 1, 1))


def _translation(t, b=1):
    T = np.tile(np.eye(4), (b, 1, 1))
    T[:, :3, 3] = t
    return T


def _texture(X, Y, k, phase):
    """Three-channel sum of plane waves (wave number k per unit length) at points (X, Y)."""
    chans = []
    for c in range(3):
        p = phase + 1.7 * c
        chans.append(0.5 + 0.2 * np.sin(k * X + 0.6 * k * Y + p)
                     + 0.15 * np.sin(0.7 * k * X - 1.1 * k * Y + 2.0 * p))
    return np.stack(chans, -1)


def _render(K, t, zf, zb, box, h, w):
    """Image and depth of a camera at -t (in target coordinates) looking at a textured
    background plane Z = zb with a textured box face Z = zf, box = (x0, x1, y0, y1) in target
    coordinates, computed per pixel by ray-plane intersection (nearest hit wins)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    # a camera point s * ray is the target point s * ray - t, on Z_t = z when s = z + t_z
    front = (zf + t[2]) * rays - t
    back = (zb + t[2]) * rays - t
    x0, x1, y0, y1 = box
    on_box = (front[..., 0] >= x0) & (front[..., 0] <= x1) & (front[..., 1] >= y0) & (
        front[..., 1] <= y1)
    image = np.where(on_box[..., None], _texture(front[..., 0], front[..., 1], 14.0, 0.3),
                     _texture(back[..., 0], back[..., 1], 7.0, 1.1))
    depth = np.where(on_box, zf + t[2], zb + t[2])
    return image, depth


def test_depth_hypotheses_are_linear_in_depth_with_both_ends():
    d = np.asarray(cv.depth_hypotheses(jnp.array([0.5, 2.0]), jnp.array([10.0, 4.0]), 96))
    assert d.shape == (2, 96)
    np.testing.assert_allclose(d[0], 0.5 + 9.5 * np.arange(96) / 95, rtol=1e-6)
    np.testing.assert_allclose(d[1], np.linspace(2.0, 4.0, 96), rtol=1e-6)
    assert cv.depth_hypotheses(0.1, 10.0).shape == (cv.DEFAULT_NUM_BINS,)


def test_cost_volume_argmin_recovers_the_true_depth_bin():
    """Features = images of an analytic two-plane scene, ground-truth pose: on every pixel
    whose true match is unoccluded and fully observed, the cheapest hypothesis is the bin at
    the true depth."""
    h, w = 48, 64
    K = _K(50.0, 50.0, 31.5, 23.5)[0]
    bins = np.linspace(2.0, 6.0, 8)
    zf, zb = bins[1], bins[5]
    box = (-0.35, 0.25, -0.3, 0.35)
    t = np.array([0.6, 0.1, 0.05])
    target, depth_t = _render(K, np.zeros(3), zf, zb, box, h, w)
    lookup, depth_l = _render(K, t, zf, zb, box, h, w)
    vol = cv.build_cost_volume(jnp.asarray(target[None], jnp.float32),
                               jnp.asarray(lookup[None], jnp.float32),
                               jnp.asarray(K[None], jnp.float32),
                               jnp.asarray(_translation(t), jnp.float32),
                               jnp.asarray(bins[None], jnp.float32), border=2)
    best = np.asarray(jnp.argmin(vol.cost, -1))[0]
    true_bin = np.where(depth_t == zf, 1, 5)
    # the true match: project the target point, check all 4 bilinear taps see the same plane
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    X = depth_t * (u - K[0, 2]) / K[0, 0] + t[0]
    Y = depth_t * (v - K[1, 2]) / K[1, 1] + t[1]
    Z = depth_t + t[2]
    xs, ys = K[0, 0] * X / Z + K[0, 2], K[1, 1] * Y / Z + K[1, 2]
    x0 = np.clip(np.floor(xs).astype(int), 0, w - 2)
    y0 = np.clip(np.floor(ys).astype(int), 0, h - 2)
    same = np.ones((h, w), bool)
    for dy in (0, 1):
        for dx in (0, 1):
            same &= np.isclose(depth_l[y0 + dy, x0 + dx], Z)
    good = same & np.asarray(vol.observed)[0, ..., 0]
    assert good.sum() > 400 and (good & (true_bin == 1)).sum() > 100
    hit = best[good] == true_bin[good]
    assert hit.mean() > 0.97, hit.mean()


def _brute_force_volume(ft, fl, K, T, depths, border):
    """numpy / scipy loops: per sample, hypothesis and pixel."""
    b, h, w, c = ft.shape
    d_n = depths.shape[1]
    cost = np.zeros((b, h, w, d_n))
    valid = np.zeros((b, h, w, d_n), bool)
    Kinv = np.linalg.inv(K)
    for i in range(b):
        for k in range(d_n):
            for y in range(h):
                for x in range(w):
                    if not (border <= x <= w - 1 - border and border <= y <= h - 1 - border):
                        continue  # target border pixel: ManyDepth's mask of the current map
                    p = depths[i, k] * Kinv[i] @ np.array([x, y, 1.0])
                    q = T[i, :3, :3] @ p + T[i, :3, 3]
                    pix = K[i] @ q
                    z = pix[2]
                    if z <= 0:
                        continue
                    xs, ys = pix[0] / z, pix[1] / z
                    if not (border <= xs <= w - border and border <= ys <= h - border):
                        continue
                    warped = [ndimage.map_coordinates(fl[i, ..., ch], [[ys], [xs]], order=1)[0]
                              for ch in range(c)]
                    cost[i, y, x, k] = np.mean(np.abs(ft[i, y, x] - np.array(warped)))
                    valid[i, y, x, k] = True
    for i, y, x in np.ndindex(b, h, w):
        m = cost[i, y, x][valid[i, y, x]].max() if valid[i, y, x].any() else 0.0
        cost[i, y, x][~valid[i, y, x]] = m
    return cost, valid.all(-1)


def test_cost_volume_matches_a_brute_force_loop_and_a_zero_pose_is_empty():
    rng = np.random.default_rng(0)
    b, h, w, c = 2, 6, 9, 3
    ft = rng.random((b, h, w, c))
    fl = rng.random((b, h, w, c))
    K = _K(6.0, 5.0, 4.0, 2.5, b)
    # (0.31, not 0.3: a sample of 0.3 lands exactly on the border, x = 8.0, where float32
    # and float64 round to different sides)
    T = _translation(np.array([[0.31, -0.1, 0.2], [-0.5, 0.2, -0.3]]), b)
    angle = 0.1
    T[1, :3, :3] = [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0,
                                                                   np.cos(angle)]]
    depths = np.array([[0.5, 1.0, 2.0, 4.0], [0.3, 0.8, 1.5, 3.0]])
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    vol = cv.build_cost_volume(f32(ft), f32(fl), f32(K), f32(T), f32(depths), border=1)
    want_cost, want_obs = _brute_force_volume(ft, fl, K, T, depths, border=1)
    np.testing.assert_allclose(np.asarray(vol.cost), want_cost, atol=2e-5)
    np.testing.assert_array_equal(np.asarray(vol.observed)[..., 0], want_obs)
    assert 0 < want_obs.sum() < want_obs.size  # both cases occur
    for per_step in (0, 3):  # one vmap over all 4; chunks of 3 (a remainder of 1); the
        # fusions differ, so the channel means may round differently
        other = cv.build_cost_volume(f32(ft), f32(fl), f32(K), f32(T), f32(depths), border=1,
                                     hypotheses_per_step=per_step)
        np.testing.assert_allclose(np.asarray(other.cost), np.asarray(vol.cost), atol=1e-6)
        np.testing.assert_array_equal(np.asarray(other.observed), np.asarray(vol.observed))
    empty = cv.build_cost_volume(f32(ft), f32(fl), f32(K), jnp.zeros((b, 4, 4)), f32(depths))
    assert float(jnp.abs(empty.cost).max()) == 0.0 and not bool(empty.observed.any())


def _matching_encoder(num_bins=8, seed=0):
    """A MatchingEncoder at the tiny training size with the feature half of reduce_conv's
    kernel zeroed, so that layers 2-4 see the target only through the cost volume."""
    enc = mdn.MatchingEncoder(num_layers=18, num_depth_bins=num_bins)
    rng = np.random.default_rng(seed)
    target = jnp.asarray(rng.random((1, HEIGHT, WIDTH, 3)), jnp.float32)
    lookup = jnp.asarray(rng.random((1, HEIGHT, WIDTH, 3)), jnp.float32)
    K = jnp.asarray(_K(0.58 * WIDTH, 1.92 * HEIGHT, 0.5 * WIDTH, 0.5 * HEIGHT), jnp.float32)
    v = enc.init(jax.random.key(seed), target, lookup, K, jnp.eye(4)[None], 1.0, 10.0,
                 train=False)
    kernel = v["params"]["reduce_conv"]["kernel"]
    ch = kernel.shape[2] - num_bins
    params = {**v["params"], "reduce_conv": {**v["params"]["reduce_conv"],
                                             "kernel": kernel.at[:, :, :ch].set(0.0)}}
    return enc, {**v, "params": params}, target, lookup, K


def _run_encoder(enc, v, target, lookup, K, T):
    feats, volume, _ = enc.apply(v, target, lookup, K, T, 1.0, 10.0, train=False)
    return feats, volume


def test_matching_encoder_learns_nothing_through_the_cost_volume():
    """The reference builds the cost volume under no_grad: with reduce_conv's feature input
    zeroed, layers 2-4 still depend on the target image (through the cost) but their
    gradient with respect to it is exactly zero."""
    enc, v, target, lookup, K = _matching_encoder()
    T = jnp.asarray(_translation(np.array([0.05, 0.0, 0.3])), jnp.float32)

    def deep(img):
        feats, _ = _run_encoder(enc, v, img, lookup, K, T)
        return sum(jnp.sum(f) for f in feats[2:])

    other = target[:, ::-1]
    assert abs(float(deep(other)) - float(deep(target))) > 1e-3 * abs(float(deep(target)))
    g = jax.grad(deep)(target)
    assert float(jnp.abs(g).max()) == 0.0
    # the skips (conv1 and layer1 of the target) do carry the gradient
    shallow = jax.grad(lambda img: jnp.sum(_run_encoder(enc, v, img, lookup, K, T)[0][1]))
    assert float(jnp.abs(shallow(target)).max()) > 0.0


def test_matching_encoder_zeroes_the_cost_at_pixels_not_fully_observed():
    """A sideways motion that pushes the nearest hypotheses off the map for every pixel
    leaves no pixel fully observed, though the far hypotheses have valid samples: the
    features then do not depend on the lookup image at all. Under a small forward motion
    (most pixels fully observed) they do."""
    enc, v, target, lookup, K = _matching_encoder()
    other = lookup[:, ::-1]
    side = jnp.asarray(_translation(np.array([2.0, 0.0, 0.0])), jnp.float32)
    _, vol = _run_encoder(enc, v, target, lookup, K, side)
    cost = np.asarray(vol.cost)
    assert not bool(vol.observed.any()) and np.ptp(cost, axis=-1).max() > 0.0
    for T, depends in ((side, False),
                       (jnp.asarray(_translation(np.array([0.0, 0.0, 0.05])), jnp.float32),
                        True)):
        a = _run_encoder(enc, v, target, lookup, K, T)[0][2]
        b = _run_encoder(enc, v, target, other, K, T)[0][2]
        assert bool(jnp.any(a != b)) == depends


def test_feature_intrinsics_put_stride_4_pixel_k_on_image_pixel_4k():
    K = jnp.asarray(_K(100.0, 80.0, 60.0, 20.0), jnp.float32)
    Kf = np.asarray(cv.scale_intrinsics(K))[0]
    pt = np.array([0.3, -0.2, 2.0])
    img = (np.asarray(K)[0] @ pt)[:2] / pt[2]
    feat = (Kf @ pt)[:2] / pt[2]
    np.testing.assert_allclose(feat * 4, img, rtol=1e-6)


# ----------------------------------------------------------------------------- objective

def test_consistency_mask_cases():
    a = jnp.array([1.0, 1.0, 1.0, 3.0, 1.0]).reshape(1, 1, 5, 1)
    t = jnp.array([1.9, 2.0, 0.5, 1.0, 1.0]).reshape(1, 1, 5, 1)
    obs = jnp.array([1, 1, 1, 1, 0.0]).reshape(1, 1, 5, 1)
    m = np.asarray(md_obj.consistency_mask(a, t, obs, jnp.zeros(1)))[0, 0, :, 0]
    np.testing.assert_array_equal(m, [0, 1, 1, 1, 1])
    m_aug = md_obj.consistency_mask(a, t, obs, jnp.ones(1))
    assert float(m_aug.min()) == 1.0


def _fake_outputs_and_batch(modes, seed=0):
    from jaxdepth.data.batch import Batch

    rng = np.random.default_rng(seed)
    b, h, w = 2, 32, 32
    scales = (0, 1)
    images = rng.random((b, 3, h, w, 3)).astype(np.float32)
    pyramid = tuple(images[:, 0, ::2 ** s, ::2 ** s] for s in (1, 2, 3))
    batch = Batch(images=jnp.asarray(images), images_aug=jnp.asarray(images),
                  K=jnp.asarray(_K(30.0, 30.0, 15.5, 15.5, b), jnp.float32),
                  pyramid=tuple(jnp.asarray(p) for p in pyramid))
    def sig(s, lo=0.05, hi=0.3):
        return jnp.asarray(rng.uniform(lo, hi, (b, h >> s, w >> s, 1)), jnp.float32)

    # teacher depth in [0.83, 1.0] m, argmin depth 0.9 m and fully observed: only the
    # augmentation marks pixels as untrusted
    out = ManyDepthOutputs(
        disps=tuple(sig(s) for s in scales),
        teacher_disps=tuple(sig(s, 0.1, 0.12) for s in scales),
        axisangle=jnp.asarray(rng.normal(0, 0.01, (b, 2, 3)), jnp.float32),
        translation=jnp.asarray(rng.normal(0, 0.1, (b, 2, 3)), jnp.float32),
        argmin_depth=jnp.full((b, h // 4, w // 4, 1), 0.9),
        observed=jnp.ones((b, h // 4, w // 4, 1)),
        lookup_mode=jnp.asarray(modes, jnp.int32), depth_bins=jnp.array([0.1, 10.0]))
    return out, batch, scales


@functools.partial(jax.jit, static_argnums=2)
def _multi_reprojection(outputs, batch, scales):
    fn = md_obj.manydepth_loss
    out = fn(outputs, batch, jax.random.key(0), frame_ids=(0, -1, 1), scales=scales)
    return out[1]["multi_reprojection"]


@pytest.mark.parametrize("mode", [mdn.LOOKUP_STATIC, mdn.LOOKUP_MISSING])
def test_augmented_samples_get_no_multi_frame_reprojection_loss(mode):
    """Sample 0 augmented, sample 1 not: changing sample 0's source frames or multi-frame
    disparity leaves the multi-frame reprojection term unchanged (and its gradient zero),
    while the same change on sample 1, or on sample 0 without augmentation, changes it."""
    out, batch, scales = _fake_outputs_and_batch([mode, mdn.LOOKUP_REAL])
    base = float(_multi_reprojection(out, batch, scales))
    noise = jnp.asarray(np.random.default_rng(1).random(batch.images.shape[1:]), jnp.float32)

    def with_sources(b, i):
        return b._replace(images=b.images.at[i, 1:].set(noise[1:]))

    assert float(_multi_reprojection(out, with_sources(batch, 0), scales)) == base
    assert float(_multi_reprojection(out, with_sources(batch, 1), scales)) != base

    def of_disps(disps):
        return _multi_reprojection(out._replace(disps=disps), batch, scales)

    g = jax.grad(of_disps)(out.disps)
    assert all(float(jnp.abs(x[0]).max()) == 0.0 for x in g)
    assert float(jnp.abs(g[0][1]).max()) > 0.0
    plain = out._replace(lookup_mode=jnp.zeros(2, jnp.int32))
    assert float(_multi_reprojection(plain, with_sources(batch, 0), scales)) != float(
        _multi_reprojection(plain, batch, scales))


def test_consistency_term_is_averaged_over_all_pixels_not_over_the_mask():
    """The reference's consistency loss is mean(|D - D_teacher| * M) over every pixel; with
    one sample augmented (M = 1 on it) and one not (M = 0 where the argmin agrees), the
    mask-normalised mean would be about twice as large."""
    from jaxdepth import geometry

    out, batch, scales = _fake_outputs_and_batch([mdn.LOOKUP_STATIC, mdn.LOOKUP_REAL])
    aux = md_obj.manydepth_loss(out, batch, jax.random.key(0), frame_ids=(0, -1, 1),
                                scales=scales)[1]
    h, w = batch.images.shape[2:4]
    mask = np.asarray(md_obj.multi_frame_mask(out, h, w))
    assert 0.3 < mask.mean() < 0.9
    want = []
    for d, t in zip(out.disps, out.teacher_disps):
        depth = np.asarray(geometry.disp_to_depth(md2_obj.upsample_to(d, h, w), 0.1, 100.0)[1])
        tdepth = np.asarray(geometry.disp_to_depth(md2_obj.upsample_to(t, h, w), 0.1,
                                                   100.0)[1])
        want.append(np.mean(np.abs(depth - tdepth) * mask))
    np.testing.assert_allclose(float(aux["consistency"]), np.mean(want), rtol=1e-5)


def test_multi_pose_gradient_off_leaves_only_the_teachers_pose_gradient():
    """With multi_pose_gradient=False (the default, as the reference detaches the poses in
    the multi-frame warp) the pose gradient of the whole loss equals that of the teacher's
    Monodepth2 loss alone; with True it differs by the multi-frame warp's gradient (nonzero),
    and the loss value is the same either way."""
    out, batch, scales = _fake_outputs_and_batch([mdn.LOOKUP_REAL, mdn.LOOKUP_REAL])
    key = jax.random.key(0)
    ids = (0, -1, 1)

    def loss(translation, **kw):
        o = out._replace(translation=translation)
        return md_obj.manydepth_loss(o, batch, key, frame_ids=ids, scales=scales, **kw)[0]

    def teacher(translation):
        o = md2_obj.DepthPoseOutputs(out.teacher_disps, out.axisangle, translation)
        return md2_obj.monodepth2_loss(o, batch, key, frame_ids=ids, scales=scales)[0]

    t = out.translation
    g_off = jax.grad(loss)(t)
    g_on = jax.grad(functools.partial(loss, multi_pose_gradient=True))(t)
    g_teacher = jax.grad(teacher)(t)
    np.testing.assert_allclose(np.asarray(g_off), np.asarray(g_teacher), rtol=1e-5, atol=1e-8)
    assert float(jnp.abs(g_on - g_teacher).max()) > 1e-4 * float(jnp.abs(g_teacher).max())
    assert float(loss(t, multi_pose_gradient=True)) == float(loss(t))


def test_lookup_augmentation_frequencies():
    model = mdn.ManyDepthNet(static_camera_prob=0.25, missing_frame_prob=0.25, seed=3)
    variables = {"batch_stats": {"min_depth_bin": jnp.array(0.1), "max_depth_bin":
                                 jnp.array(10.0), "num_updates": jnp.array(7, jnp.int32)}}
    modes = np.asarray(model.apply(variables, 8000, method=mdn.ManyDepthNet._lookup_modes))
    freq = np.bincount(modes, minlength=3) / modes.size
    np.testing.assert_allclose(freq, [0.5, 0.25, 0.25], atol=0.02)
    again = np.asarray(model.apply(variables, 8000, method=mdn.ManyDepthNet._lookup_modes))
    np.testing.assert_array_equal(modes, again)  # a function of (seed, num_updates)


# ----------------------------------------------------------------------------- training

def _tiny_batch(seed=0):
    """A batch of the tiny training shapes: frames of the analytic two-plane scene seen from
    a camera moving forward and sideways (frames 0, -1, +1), with its pyramid."""
    from jaxdepth.data.batch import Batch
    from jaxdepth.data.calib import normalised_intrinsics

    K = normalised_intrinsics(WIDTH, HEIGHT)
    frames = []
    for i in range(BATCH):
        box = (-0.8 + 0.3 * i, 0.6, -0.5, 0.3)
        frames.append([_render(K, np.array([0.1 * f, 0.0, 0.4 * f]), 4.0, 12.0, box, HEIGHT,
                               WIDTH)[0] for f in (0, 1, -1)])  # T_target->f: motion +z
    images = np.clip(np.asarray(frames, np.float32), 0.0, 1.0)
    pyramid = []
    level = images[:, 0]
    for _ in range(3):
        level = 0.25 * (level[:, ::2, ::2] + level[:, 1::2, ::2] + level[:, ::2, 1::2]
                        + level[:, 1::2, 1::2])
        pyramid.append(level)
    return Batch(images=images, images_aug=images.copy(),
                 K=np.tile(K.astype(np.float32), (BATCH, 1, 1)), pyramid=tuple(pyramid))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Three compiled train steps on a tiny batch (the training tests' 64x96, batch-2
    shapes; one scale and 8 hypotheses keep the compile short), teacher and pose frozen from
    update 1 on (freeze_teacher_epoch=1 with one step per epoch)."""
    from jaxdepth.training import step as S
    from jaxdepth import methods

    cfg = tiny_config(tmp_path_factory.mktemp("data"), tmp_path_factory.mktemp("run"),
                      loss=dict(method="manydepth"),
                      # ManyDepth's ResNet pose encoder: its BatchNorm statistics freeze too
                      model=dict(scales=(0,), pose_num_layers=18),
                      multiframe=dict(num_depth_bins=8, freeze_teacher_epoch=1))
    method = methods.get(cfg)
    opt, _ = method.make_optimizer(cfg, steps_per_epoch=1)
    batch = S.put_batch(_tiny_batch())
    state = S.init_state(method.model, opt, jax.random.key(0), batch)
    phases = method.train_phases(steps_per_epoch=1)
    assert [first for first, _, _ in phases] == [0, 1]
    fns = [S.make_train_step(model, objective, opt) for _, model, objective in phases]
    states, metrics = [jax.device_get(state)], []
    for k in range(3):
        state, met = fns[min(k, 1)](state, batch, jax.random.key(1))
        states.append(jax.device_get(state))
        metrics.append(jax.device_get(met))
    return dict(cfg=cfg, method=method, opt=opt, batch=batch, states=states, metrics=metrics)


def _changed(a, b):
    return any(np.any(np.asarray(x) != np.asarray(y))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_train_step_is_finite_and_freeze_stops_teacher_and_pose(trained):
    states, metrics = trained["states"], trained["metrics"]
    assert all(np.isfinite(m["loss"]) and np.isfinite(m["grad_norm"]) for m in metrics)
    p = [s["params"] for s in states]
    # update 0: everything trains
    for group in ("depth", "pose", "multi_encoder", "multi_decoder"):
        assert _changed(p[0][group], p[1][group]), group
    # updates 1 and 2: teacher and pose frozen bit for bit, the multi-frame network trains
    for k in (1, 2):
        for group in ("depth", "pose"):
            assert not _changed(p[k][group], p[k + 1][group]), (group, k)
        for group in ("multi_encoder", "multi_decoder"):
            assert _changed(p[k][group], p[k + 1][group]), (group, k)
    # BatchNorm: the frozen phase runs teacher and pose in eval mode (running statistics
    # stay), the multi-frame encoder keeps updating its own
    bn = [s["batch_stats"] for s in states]
    for group in ("depth", "pose"):
        assert _changed(bn[0][group], bn[1][group]), group
        assert not _changed(bn[1][group], bn[2][group]) and not _changed(bn[2][group],
                                                                          bn[3][group]), group
    assert _changed(bn[2]["multi_encoder"], bn[3]["multi_encoder"])
    bins = [(float(s["batch_stats"]["min_depth_bin"]), float(s["batch_stats"]["max_depth_bin"]))
            for s in states]
    assert bins[0] == (float(np.float32(0.1)), 10.0) and bins[1] != bins[0]
    assert bins[1] == bins[2] == bins[3]  # frozen with the teacher
    assert [int(s["batch_stats"]["num_updates"]) for s in states] == [0, 1, 2, 3]
    # the loss reports the range the cost volume used: the one from before the step
    np.testing.assert_allclose([metrics[0]["min_depth_bin"], metrics[0]["max_depth_bin"]],
                               bins[0], rtol=1e-7)


def test_depth_range_moves_as_a_hand_computed_moving_average(trained):
    method, cfg, s0 = trained["method"], trained["cfg"], trained["states"][0]
    variables = {"params": s0["params"], "batch_stats": s0["batch_stats"]}
    out, new = jax.jit(lambda v, b: method.model.apply(v, b, train=True,
                                                       mutable=["batch_stats"]))(
        variables, trained["batch"])
    sig = np.asarray(out.teacher_disps[0], np.float64)
    lo, hi = cfg.model.min_depth, cfg.model.max_depth
    depth = 1.0 / (1.0 / hi + (1.0 / lo - 1.0 / hi) * sig)
    per_min = depth.reshape(depth.shape[0], -1).min(1)
    per_max = depth.reshape(depth.shape[0], -1).max(1)
    want_min = 0.99 * 0.1 + 0.01 * np.mean(np.maximum(0.9 * per_min, lo))
    want_max = 0.99 * 10.0 + 0.01 * np.mean(1.1 * per_max)
    got = new["batch_stats"]
    np.testing.assert_allclose(float(got["min_depth_bin"]), want_min, rtol=1e-5)
    np.testing.assert_allclose(float(got["max_depth_bin"]), want_max, rtol=1e-5)
    # the train step's forward pass made the same update
    s1 = trained["states"][1]["batch_stats"]
    np.testing.assert_allclose(float(s1["min_depth_bin"]), want_min, rtol=1e-5)
    np.testing.assert_allclose(float(s1["max_depth_bin"]), want_max, rtol=1e-5)


def test_depth_range_restores_exactly_from_a_checkpoint(trained, tmp_path):
    from jaxdepth.training import checkpoint as ckpt_lib, step as S

    method, opt, state = trained["method"], trained["opt"], trained["states"][2]
    saver = ckpt_lib.Checkpointer(str(tmp_path), keep=1, async_save=False)
    saver.save(2, state, {"step": 2})
    saver.wait()
    target = S.abstract_state(method.model, opt, trained["batch"])
    restored, meta = saver.restore(target)
    saver.close()
    assert meta["step"] == 2
    for name in ("min_depth_bin", "max_depth_bin", "num_updates"):
        a, b = np.asarray(restored["batch_stats"][name]), np.asarray(state["batch_stats"][name])
        assert a.dtype == b.dtype and a == b, name
    assert not _changed(restored, state)
    # the freeze counter of the optimiser comes back too
    assert int(jax.tree.leaves(restored["opt_state"][1])[0]) == 2


@pytest.mark.parametrize("changes, flag", [
    (dict(data=dict(frame_ids=(0, 1))), "--frame_ids=0,1"),
    (dict(multiframe=dict(num_depth_bins=1)), "--num_depth_bins=1"),
    (dict(multiframe=dict(hypotheses_per_step=-1)), "--hypotheses_per_step=-1"),
    (dict(multiframe=dict(static_camera_prob=0.6, missing_frame_prob=0.6)),
     "--static_camera_prob"),
    (dict(multiframe=dict(min_depth_bin_init=5.0, max_depth_bin_init=1.0)),
     "--min_depth_bin_init"),
    (dict(multiframe=dict(freeze_teacher_epoch=-1)), "--freeze_teacher_epoch=-1"),
    (dict(multiframe=dict(depth_range_percentile=50.0)), "--depth_range_percentile=50.0"),
])
def test_multiframe_settings_name_the_flag(changes, flag):
    from jaxdepth.config import Config, ConfigError, replace, validate

    with pytest.raises(ConfigError, match=flag):
        validate(replace(Config(), loss=dict(method="manydepth"), **changes))


def test_freeze_after_zeroes_only_the_frozen_groups_from_the_given_update():
    from jaxdepth.methods.manydepth import freeze_after

    tx = freeze_after(2)
    grads = {"depth": {"w": jnp.ones(3)}, "pose": jnp.ones(2), "multi_decoder": jnp.ones(2)}
    state = tx.init(grads)
    seen = []
    for _ in range(4):
        upd, state = tx.update(grads, state)
        seen.append((float(upd["depth"]["w"].sum()), float(upd["pose"].sum()),
                     float(upd["multi_decoder"].sum())))
    assert seen == [(3, 2, 2), (3, 2, 2), (0, 0, 2), (0, 0, 2)]


def test_cost_volume_rows_keep_only_fully_observed_pixels_of_two_frame_images():
    """A (2, 4) argmin / observed map on an (4, 8) ground truth: each 1/4-resolution pixel
    covers a 2 x 2 block; unobserved blocks lose their ground truth, fallback lines (None)
    are skipped, the argmin is repeated blockwise, the fraction is the observed share."""
    from jaxdepth.evaluation import multiframe as mfe

    gt = np.arange(1.0, 33.0, dtype=np.float32).reshape(4, 8)
    argmin = np.array([[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]], np.float32)
    observed = np.array([[True, False, True, True], [False, True, True, True]])
    idx, masked, argmins, frac = mfe.cost_volume_ground_truth(
        [gt, gt], [None, (argmin, observed)])
    assert idx == [1] and frac == 0.75
    want = gt * np.kron(observed, np.ones((2, 2)))
    np.testing.assert_array_equal(masked[0], want)
    np.testing.assert_array_equal(argmins[0], np.kron(argmin, np.ones((2, 2))))


@pytest.mark.slow
def test_cli_train_resume_evaluate_multiframe_and_infer_a_pair(tmp_path):
    """bin/train.py (2 steps, resumed to 3: the depth range comes back from the checkpoint),
    bin/evaluate.py --multiframe (sequence starts counted) and bin/infer.py on a pair."""
    import subprocess
    import sys

    from training_fixtures import REPO, make_dataset, subprocess_env

    root = make_dataset(tmp_path / "data")
    run_dir = tmp_path / "run"
    train = [sys.executable, "bin/train.py", "--flagfile", "configs/synthetic_multiframe.flags",
             f"--data_path={root}", "--img_ext=.png", f"--height={HEIGHT}", f"--width={WIDTH}",
             f"--batch_size={BATCH}", "--scales=0", "--num_depth_bins=8", "--num_threads=1",
             "--val_every=0", "--image_every=0", "--checkpoint_every=2", "--progress=false",
             f"--run_dir={run_dir}", "--evaluate_after=false"]

    def run(args):
        res = subprocess.run([str(a) for a in args], capture_output=True, text=True, cwd=REPO,
                             env=subprocess_env(), timeout=900)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
        return res.stdout

    run(train + ["--max_steps=2"])
    assert "resumed from step 2" in run(train + ["--max_steps=3", "--resume"])
    from jaxdepth.evaluation.model import load_checkpoint

    _, _, variables = load_checkpoint(str(run_dir))
    assert int(variables["batch_stats"]["num_updates"]) == 3
    test = root / "splits" / "test_files.txt"
    out = run([sys.executable, "bin/evaluate.py", f"--checkpoint={run_dir}",
               f"--data_path={root}", f"--split_file={test}", "--multiframe"])
    n = len([ln for ln in test.read_text().splitlines() if ln.strip()])
    assert f"{n - 1} images with their previous frame, 1 at a sequence start" in out, out
    assert "cost-volume argmin, observed pixels (median)" in out and "same pixels" in out, out
    frames = sorted((root / test.read_text().split()[0] / "image_02" / "data").iterdir())
    out = run([sys.executable, "bin/infer.py", frames[0], frames[1], f"--checkpoint={run_dir}",
               f"--output_dir={tmp_path / 'pred'}"])
    assert sorted(os.listdir(tmp_path / "pred")) == sorted(
        f"{f.stem}_{k}" for f in frames[:2] for k in ("depth.npy", "disp.png"))
    h0, w0 = np.load(tmp_path / "pred" / f"{frames[0].stem}_depth.npy").shape[:2]
    assert (h0, w0) != (HEIGHT, WIDTH)      # the frames are larger than the training size
    assert out.count(f"resizing {w0}x{h0} inputs to the network's {WIDTH}x{HEIGHT}") == 1, out


def test_percentile_depth_range_ignores_a_few_teacher_pixels_at_the_floor():
    """--depth_range_percentile=p: the range moves toward the batch mean of the per-image
    p-th / (100 - p)-th depth percentiles (numpy's, linear interpolation), widened 10 %; p = 0
    keeps the reference's per-image minimum and maximum."""
    from jaxdepth.models.manydepth_net import update_depth_range

    rng = np.random.default_rng(0)
    depth = rng.uniform(2.0, 40.0, (3, 8, 12, 1)).astype(np.float32)
    depth[:, 0, :3] = 0.1                                # 3 of 96 pixels at --min_depth
    lo, hi = update_depth_range(1.0, 20.0, jnp.asarray(depth), momentum=0.9, min_depth=0.1,
                                percentile=5.0)
    flat = depth.reshape(3, -1).astype(np.float64)
    want_lo = np.mean(np.maximum(0.9 * np.percentile(flat, 5.0, axis=1), 0.1))
    want_hi = np.mean(1.1 * np.percentile(flat, 95.0, axis=1))
    np.testing.assert_allclose(float(lo), 0.9 * 1.0 + 0.1 * want_lo, rtol=1e-5)
    np.testing.assert_allclose(float(hi), 0.9 * 20.0 + 0.1 * want_hi, rtol=1e-5)
    assert want_lo > 1.5                                 # the floor pixels do not set it
    lo0, hi0 = update_depth_range(1.0, 20.0, jnp.asarray(depth), momentum=0.9, min_depth=0.1)
    np.testing.assert_allclose(float(lo0), 0.9 + 0.1 * 0.1, rtol=1e-5)
    np.testing.assert_allclose(float(hi0), 0.9 * 20.0 + 0.1 * np.mean(1.1 * flat.max(axis=1)),
                               rtol=1e-5)
