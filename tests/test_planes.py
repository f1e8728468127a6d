"""Plane fitting: Normal-to-Depth against analytic planes, the bounded parametrisation,
superpixel pooling / masks / smoothness against brute-force loops, the normal loss and its
gradient (finite differences and an independent formula), the input encodings, the ImageNet
conv1 expansion, and one tiny end-to-end training run of ``--method planes``."""
from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, strategies as st

from jaxdepth import geometry, planes
from jaxdepth.data import superpixels as sp
from jaxdepth.data.batch import Batch
from jaxdepth.data.calib import normalised_intrinsics, scale_intrinsics
from jaxdepth.objectives import planes as obj
from jaxdepth.config import Config, ConfigError, PlanesConfig, replace, validate

from training_fixtures import REPO, make_dataset, subprocess_env, tiny_config

H, W = 12, 16


def _two_cameras(h=H, w=W):
    """(2, 3, 3): KITTI's normalised intrinsics and a different, off-centre camera."""
    k0 = normalised_intrinsics(w, h)
    k1 = np.array([[0.9 * w, 0.0, 0.4 * w], [0.0, 1.3 * h, 0.6 * h], [0.0, 0.0, 1.0]])
    return np.stack([k0, k1]).astype(np.float32)


def _const_coeffs(n, b=2, h=H, w=W):
    return jnp.broadcast_to(jnp.asarray(n, jnp.float32), (b, h, w, 3))


# ----------------------------------------------------------------------------- Eq. 1-4

def test_road_plane_165m_below_the_camera_matches_the_analytic_inverse_depth():
    K = _two_cameras()
    inv_K = geometry.invert_K(jnp.asarray(K))
    disp = np.asarray(planes.plane_to_disparity(_const_coeffs([0.0, 1 / 1.65, 0.0]), inv_K))
    ys = np.arange(H, dtype=np.float64)[:, None] * np.ones((1, W))
    for b in range(2):
        fy, cy = K[b, 1, 1], K[b, 1, 2]
        # the ray through row y meets Y = 1.65 (y down) at z = 1.65 fy / (y - cy)
        want = (ys - cy) / (1.65 * fy)
        np.testing.assert_allclose(disp[b, ..., 0], want, rtol=1e-5, atol=1e-6)
    # below the horizon the depth is positive and the 3D points lie on the road
    depth = planes.plane_to_depth(_const_coeffs([0.0, 1 / 1.65, 0.0]), inv_K)
    pts = np.asarray(geometry.backproject(depth, inv_K))
    below = ys > K[:, 1, 2][:, None, None]
    np.testing.assert_allclose(pts[..., 1][below], 1.65, rtol=1e-5)


def test_fronto_parallel_and_side_walls():
    K = _two_cameras()
    inv_K = geometry.invert_K(jnp.asarray(K))
    wall = np.asarray(planes.plane_to_depth(_const_coeffs([0.0, 0.0, 0.1]), inv_K))
    np.testing.assert_allclose(wall, 10.0, rtol=1e-6)
    # a facade 4 m to the left (X = -4): inverse depth -(x - cx) / (4 fx)
    disp = np.asarray(planes.plane_to_disparity(_const_coeffs([-0.25, 0.0, 0.0]), inv_K))
    xs = np.arange(W, dtype=np.float64)[None, :] * np.ones((H, 1))
    for b in range(2):
        want = -(xs - K[b, 0, 2]) / (4.0 * K[b, 0, 0])
        np.testing.assert_allclose(disp[b, ..., 0], want, rtol=1e-5, atol=1e-6)


def test_plane_to_depth_stays_finite_where_the_ray_misses_the_plane():
    inv_K = geometry.invert_K(jnp.asarray(_two_cameras()))
    coeffs = _const_coeffs([0.0, 1 / 1.65, 0.0])   # the sky rows never meet the road
    f = lambda c: jnp.sum(planes.plane_to_depth(c, inv_K))  # noqa: E731
    assert np.isfinite(float(f(coeffs)))
    assert np.all(np.isfinite(np.asarray(jax.grad(f)(coeffs))))


def test_per_scale_intrinsics_keep_the_plane():
    """Disparity is affine in the pixel, so a scale-1 pixel (the centre of a 2x2 block) sees
    the block's mean; K_s also equals the data layer's resize rule."""
    K = _two_cameras(2 * H, 2 * W)
    n = _const_coeffs([0.03, 0.4, 0.2], h=2 * H, w=2 * W)
    full = planes.plane_to_disparity(n, geometry.invert_K(jnp.asarray(K)))
    K1 = planes.scale_intrinsics(jnp.asarray(K), 0.5)
    np.testing.assert_allclose(np.asarray(K1),
                               scale_intrinsics(K, (2 * W, 2 * H), (W, H)), rtol=1e-6)
    half = planes.plane_to_disparity(n[:, ::2, ::2], geometry.invert_K(K1))
    pooled = np.asarray(full).reshape(2, H, 2, W, 2, 1).mean(axis=(2, 4))
    np.testing.assert_allclose(np.asarray(half), pooled, rtol=1e-5, atol=1e-6)


@given(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4), st.floats(-1e4, 1e4))
def test_bounded_planes_respect_the_disparity_range(a, b, c):
    inv_K = geometry.invert_K(jnp.asarray(_two_cameras()))
    raw = jnp.broadcast_to(jnp.array([a, b, c], jnp.float32), (2, H, W, 3))
    coeffs, sig = planes.bounded_planes(raw, inv_K, 0.1, 100.0)
    disp = np.asarray(planes.plane_to_disparity(coeffs, inv_K))
    want, _ = geometry.disp_to_depth(sig, 0.1, 100.0)
    want = np.asarray(want)
    assert np.all((want >= 0.01) & (want <= 10.0))
    # n^T r re-evaluated in float32 rounds at ~1e-7 |n| |r| (the loss uses `sig` directly)
    tol = 2e-6 * (1 + abs(a) + abs(b) + abs(c))
    assert np.all((disp >= 0.01 - tol) & (disp <= 10.0 + tol))
    np.testing.assert_allclose(disp, want, rtol=1e-5, atol=tol)
    # only the along-ray component changes: raw - coeffs is parallel to the ray
    rays = np.asarray(planes.pixel_rays(inv_K, H, W))
    diff = np.asarray(raw - coeffs)
    cross = np.cross(diff, rays)
    assert np.all(np.abs(cross) <= 1e-4 * (1 + np.abs(diff).max()) * np.abs(rays).max())
    g = jax.grad(lambda r: jnp.sum(planes.bounded_planes(r, inv_K)[0]))(raw)
    assert np.all(np.isfinite(np.asarray(g)))


def test_bounded_planes_reach_a_road_plane():
    """Every plane whose disparity is in range at a pixel is an output: invert the map."""
    inv_K = geometry.invert_K(jnp.asarray(_two_cameras()))
    n = _const_coeffs([0.0, 1 / 1.65, 0.0])
    rays = planes.pixel_rays(inv_K, H, W)
    unit = rays / jnp.linalg.norm(rays, axis=-1, keepdims=True)
    d = jnp.clip(planes.plane_to_disparity(n, inv_K), 0.02, 9.0)
    keep = np.asarray(planes.plane_to_disparity(n, inv_K) == d)[..., 0]
    sig = (d - 0.01) / (10.0 - 0.01)
    logit = jnp.log(sig) - jnp.log1p(-sig)
    raw = n - jnp.sum(n * unit, -1, keepdims=True) * unit + logit * unit
    coeffs, _ = planes.bounded_planes(raw, inv_K, 0.1, 100.0)
    assert keep.sum() > 20
    np.testing.assert_allclose(np.asarray(coeffs)[keep], np.asarray(n)[keep], atol=2e-5)


# ----------------------------------------------------------------------------- pooling

def _random_labels(rng, b=2, h=5, w=7, k=4):
    return rng.integers(0, k, size=(b, h, w)).astype(np.int32)


def test_segment_mean_and_its_gradient_match_a_loop():
    rng = np.random.default_rng(0)
    labels = _random_labels(rng)
    values = rng.normal(size=labels.shape + (3,)).astype(np.float32)
    weights = rng.normal(size=values.shape).astype(np.float32)
    got = np.asarray(planes.segment_mean(jnp.asarray(values), jnp.asarray(labels), 35))
    want = np.zeros_like(values)
    grad_want = np.zeros_like(values)
    for b, i, j in itertools.product(range(2), range(5), range(7)):
        same = labels[b] == labels[b, i, j]
        want[b, i, j] = values[b][same].mean(axis=0)
        grad_want[b, i, j] = weights[b][same].sum(axis=0) / same.sum()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    g = jax.grad(lambda v: jnp.sum(weights * planes.segment_mean(v, jnp.asarray(labels), 35)))
    np.testing.assert_allclose(np.asarray(g(jnp.asarray(values))), grad_want, rtol=1e-5,
                               atol=1e-6)


def test_boundaries_and_mean_colour_agree_with_the_data_layer_and_a_loop():
    rng = np.random.default_rng(1)
    labels = _random_labels(rng, h=6, w=5, k=3)
    want = np.zeros(labels.shape, np.float32)
    for b, i, j in itertools.product(range(2), range(6), range(5)):
        for di, dj in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            if 0 <= i + di < 6 and 0 <= j + dj < 5 and labels[b, i + di, j + dj] != labels[b, i, j]:
                want[b, i, j] = 1.0
    np.testing.assert_array_equal(sp.boundary_map(labels), want)
    np.testing.assert_array_equal(np.asarray(planes.superpixel_boundaries(jnp.asarray(labels)))
                                  [..., 0], want)
    # a function of the partition only: renaming the segments changes nothing
    perm = np.array([7, 2, 40])
    np.testing.assert_array_equal(sp.boundary_map(perm[labels]), want)

    from jaxdepth.models.planes_net import encoder_input

    image = rng.uniform(size=labels.shape + (3,)).astype(np.float32)
    six = np.asarray(encoder_input(jnp.asarray(image), jnp.asarray(labels), 6))
    four = np.asarray(encoder_input(jnp.asarray(image), jnp.asarray(labels), 4))
    np.testing.assert_array_equal(six[..., :3], image)
    np.testing.assert_array_equal(four[..., 3], want)
    for b in range(2):
        np.testing.assert_allclose(six[b, ..., 3:], sp.mean_colour(image[b], labels[b]),
                                   rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="superpixels"):
        encoder_input(jnp.asarray(image), None, 4)


# ----------------------------------------------------------------------------- normal loss

def _l1_normal_loss_loop(coeffs, labels):
    total = 0.0
    for b in range(coeffs.shape[0]):
        for k in np.unique(labels[b]):
            seg = coeffs[b][labels[b] == k]
            total += np.abs(seg - seg.mean(axis=0)).sum()
    return total / labels.size


def test_normal_loss_is_zero_on_piecewise_constant_planes_and_positive_otherwise():
    rng = np.random.default_rng(2)
    labels = _random_labels(rng, k=5)
    table = rng.normal(size=(2, 5, 3)).astype(np.float32)
    flat = np.stack([table[b][labels[b]] for b in range(2)])
    assert float(planes.normal_loss(jnp.asarray(flat), jnp.asarray(labels))) < 1e-6
    assert float(planes.normal_loss(jnp.asarray(flat), jnp.asarray(labels), kind="std")) < 1e-5
    noisy = flat + rng.normal(scale=0.1, size=flat.shape).astype(np.float32)
    got = float(planes.normal_loss(jnp.asarray(noisy), jnp.asarray(labels), weight=0.01))
    np.testing.assert_allclose(got, 0.01 * _l1_normal_loss_loop(noisy.astype(np.float64),
                                                                labels), rtol=1e-5)
    assert got > 0


def test_normal_loss_std_variant_matches_a_loop():
    rng = np.random.default_rng(3)
    labels = _random_labels(rng, k=3)
    c = rng.normal(size=labels.shape + (3,))
    want = 0.0
    for b in range(2):
        for k in np.unique(labels[b]):
            seg = c[b][labels[b] == k]
            want += len(seg) * seg.std(axis=0).sum()  # each segment counted by its area
    got = float(planes.normal_loss(jnp.asarray(c, jnp.float32), jnp.asarray(labels), weight=1.0,
                                   kind="std"))
    np.testing.assert_allclose(got, want / labels.size, rtol=1e-4)


def test_normal_loss_gradient_is_nonzero_and_correct():
    """The reference computes this loss on detached copies (no gradient); here it has one,
    equal to central finite differences (float64) and to the closed form
    d/dn_k = sign(n_k - m) - mean_{i in s} sign(n_i - m)."""
    rng = np.random.default_rng(4)
    labels = _random_labels(rng, k=4)
    c = rng.normal(size=labels.shape + (3,))
    with jax.enable_x64(True):
        lab = jnp.asarray(labels)
        f = lambda x: planes.normal_loss(x, lab, weight=1.0)  # noqa: E731
        g = np.asarray(jax.grad(f)(jnp.asarray(c)))
        eps = 1e-6
        fd = np.zeros_like(c)
        for idx in np.ndindex(c.shape):
            e = np.zeros_like(c)
            e[idx] = eps
            fd[idx] = (float(f(jnp.asarray(c + e))) - float(f(jnp.asarray(c - e)))) / (2 * eps)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)
    closed = np.zeros_like(c)
    for b in range(2):
        for k in np.unique(labels[b]):
            m = labels[b] == k
            s = np.sign(c[b][m] - c[b][m].mean(axis=0))
            closed[b][m] = s - s.mean(axis=0)
    np.testing.assert_allclose(g, closed / labels.size, rtol=1e-10, atol=1e-12)
    assert np.abs(g).sum() > 0


# ----------------------------------------------------------------------------- smoothness

def _masks_loop(labels, image, kind, thr=0.0):
    b, h, w = labels.shape
    mx, my = np.ones((b, h, w - 1)), np.ones((b, h - 1, w))
    for n, i, j in itertools.product(range(b), range(h), range(w)):
        for m, (di, dj) in ((mx, (0, 1)), (my, (1, 0))):
            if i + di >= h or j + dj >= w or labels[n, i, j] == labels[n, i + di, j + dj]:
                continue
            grad = np.abs(image[n, i + di, j + dj] - image[n, i, j]).mean()
            if kind == "binary":
                m[n, i, j] = 1.0 if grad < thr else 0.0
            else:
                m[n, i, j] = np.exp(-grad)
    return mx, my


@pytest.mark.parametrize("kind,thr", [("binary", 0.0), ("binary", 0.3), ("continuous", 0.0)])
def test_superpixel_masks_and_smoothness_match_a_loop(kind, thr):
    rng = np.random.default_rng(5)
    labels = _random_labels(rng, h=4, w=6, k=3)
    image = rng.uniform(size=labels.shape + (3,)).astype(np.float32)
    disp = rng.uniform(0.1, 1, size=labels.shape + (1,)).astype(np.float32)
    lab, img = jnp.asarray(labels), jnp.asarray(image)
    if kind == "binary":
        mx, my = planes.superpixel_mask_binary(lab, img, thr)
    else:
        mx, my = planes.superpixel_mask_continuous(lab, img)
    wx, wy = _masks_loop(labels, image, kind, thr)
    np.testing.assert_allclose(np.asarray(mx)[..., 0], wx, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(my)[..., 0], wy, rtol=1e-6)
    d = disp[..., 0].astype(np.float64)
    want = (np.abs(d[:, :, 1:] - d[:, :, :-1]) * wx).mean() + \
        (np.abs(d[:, 1:] - d[:, :-1]) * wy).mean()
    got = float(planes.superpixel_smoothness(jnp.asarray(disp), mx, my))
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_labels_per_scale_follow_the_loaders_nearest_neighbour():
    from jaxdepth.data.augment import resize_nearest

    labels = np.arange(2 * 16 * 24).reshape(2, 16, 24).astype(np.int32)
    for s in range(4):
        got = np.asarray(planes.scale_labels(jnp.asarray(labels), s))
        want = np.stack([resize_nearest(l, 24 >> s, 16 >> s) for l in labels])
        np.testing.assert_array_equal(got, want)


# ----------------------------------------------------------------------------- objective

def _tiny_batch(rng, b=1, h=32, w=32):
    images = rng.uniform(size=(b, 3, h, w, 3)).astype(np.float32)
    K = np.broadcast_to(normalised_intrinsics(w, h).astype(np.float32), (b, 3, 3))
    labels = (np.arange(h)[:, None] // 8 * 4 + np.arange(w)[None, :] // 8).astype(np.int32)
    pyramid = tuple(images[:, 0, ::2 ** s, ::2 ** s] for s in (1, 2, 3))
    return Batch(images=images, images_aug=images, K=K, pyramid=pyramid,
                 superpixels=np.broadcast_to(labels, (b, h, w)).copy())


def test_combined_loss_sends_normal_loss_gradient_to_the_coefficients():
    rng = np.random.default_rng(6)
    batch = jax.tree.map(jnp.asarray, _tiny_batch(rng))
    inv_K = geometry.invert_K(batch.K)
    raws = [jnp.asarray(rng.normal(size=(1, 32 >> s, 32 >> s, 3)).astype(np.float32))
            for s in range(4)]

    def loss(raws, normal_term):
        coeffs, sigs = [], []
        for s, r in enumerate(raws):
            c, g = planes.bounded_planes(r, geometry.invert_K(planes.scale_intrinsics(
                batch.K, 0.5 ** s)))
            coeffs.append(c)
            sigs.append(g)
        out = obj.PlanesOutputs(tuple(sigs), tuple(coeffs), jnp.full((1, 2, 3), 0.01),
                                jnp.full((1, 2, 3), 0.1))
        return obj.planes_loss(out, batch, jax.random.key(0), frame_ids=(0, -1, 1),
                               scales=(0, 1, 2, 3), smoothness_term=obj.continuous_smoothness,
                               normal_term=normal_term, automask=False)[0]

    with_n = partial(obj.scale_free_normal_loss, weight=1.0)  # a visible share of the total
    # one compile for both (eager grad of the warps would compile op by op)
    g_with, g_without = jax.jit(lambda r: (jax.grad(loss)(r, with_n),
                                           jax.grad(loss)(r, None)))(raws)
    diff = sum(float(jnp.abs(a - b).sum()) for a, b in zip(g_with, g_without))
    assert diff > 1e-6 and all(np.all(np.isfinite(np.asarray(g))) for g in g_with)
    # the normal loss moves the across-ray (tilt) components, which the photometric term
    # cannot see: the photometric-only gradient is parallel to each pixel's ray
    rays = np.asarray(planes.pixel_rays(inv_K, 32, 32))
    unit = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    gw, go = np.asarray(g_with[0]), np.asarray(g_without[0])
    across = lambda g: g - np.sum(g * unit, -1, keepdims=True) * unit  # noqa: E731
    assert np.abs(across(go)).max() < 1e-5 * np.abs(go).max()
    assert np.abs(across(gw)).max() > 100 * np.abs(across(go)).max() + 1e-7
    # scale-free: scaling the scene (all coefficients) leaves the normal term unchanged
    c = jnp.asarray(rng.normal(size=(1, 32, 32, 3)).astype(np.float32))
    d = planes.plane_to_disparity(c, inv_K) + 5.0
    a = obj.scale_free_normal_loss(c, d, batch.superpixels)
    b = obj.scale_free_normal_loss(3.0 * c, 3.0 * d, batch.superpixels)
    np.testing.assert_allclose(float(a), float(b), rtol=1e-5)


# ----------------------------------------------------------------------------- config, flags

def test_config_validation_names_the_flag():
    base = replace(Config(), loss=dict(method="planes"))
    validate(base)
    for planes_cfg, flag in ((dict(input_channels=5), "--input_channels=5"),
                             (dict(smoothness="tv"), "--smoothness=tv"),
                             (dict(n2d=False), "--normal_loss_weight=0.01"),
                             (dict(superpixel_method="quick"), "--superpixel_method=quick")):
        with pytest.raises(ConfigError, match=flag):
            validate(replace(base, planes=planes_cfg))
    assert all(f.metadata.get("help") for f in dataclasses.fields(PlanesConfig))


def test_table4_flagfiles_parse():
    files = sorted((REPO / "configs" / "planes").glob("*.flags")) + [
        REPO / "configs" / "synthetic_planes.flags"]
    assert len(files) == 18
    code = ("import sys; from jaxdepth.config import flags as F; F.define_train_flags()\n"
            "for p in sys.argv[1:]:\n"
            "    F.FLAGS.unparse_flags(); F.FLAGS(['t', '--flagfile', p])\n"
            "    c = F.config_from_flags()\n"
            "    q = c.planes\n"
            "    print(p.split('/')[-1], c.loss.method, q.input_channels, q.superpixel_method,"
            " q.n2d, q.smoothness, q.normal_loss_weight, c.data.width)\n")
    res = subprocess.run([sys.executable, "-c", code] + [str(f.relative_to(REPO)) for f in files],
                         capture_output=True, text=True, cwd=REPO, env=subprocess_env())
    assert res.returncode == 0, res.stderr
    rows = {l.split()[0]: l.split()[1:] for l in res.stdout.strip().splitlines()}
    assert rows["kitti_4ch_n2d_cont_norm.flags"] == ["planes", "4", "felzenszwalb", "True",
                                                      "continuous", "0.01", "640"]
    assert rows["kitti_6ch.flags"][1:5] == ["6", "felzenszwalb", "False", "monodepth2"]
    assert rows["kitti_4ch_slic_n2d_cont.flags"][1:6] == ["4", "slic", "True", "continuous",
                                                          "0.0"]
    assert rows["kitti_4ch_n2d_norm1e-1.flags"][5] == "0.1"
    assert rows["synthetic_planes.flags"][-1] == "192"
    assert (REPO / "configs" / "kitti.flags").is_file()  # the Monodepth2 row


# ----------------------------------------------------------------------------- network

def test_imagenet_weights_keep_rgb_filters_and_zero_the_extra_channels(tmp_path):
    from jaxdepth.models import ResnetEncoder, convert, planes_net

    enc_shapes = jax.eval_shape(lambda x: ResnetEncoder(18).init(jax.random.key(0), x,
                                                                 train=False),
                                jax.ShapeDtypeStruct((1, 64, 64, 3), jnp.float32))
    enc = _random_variables(enc_shapes, 1)
    path = convert.save_variables(tmp_path / "resnet18.npz", enc)
    model = planes_net.PlanesNet(in_channels=6, n2d=True)
    batch = Batch(images=jax.ShapeDtypeStruct((1, 3, 64, 64, 3), jnp.float32),
                  images_aug=jax.ShapeDtypeStruct((1, 3, 64, 64, 3), jnp.float32),
                  K=jax.ShapeDtypeStruct((1, 3, 3), jnp.float32),
                  superpixels=jax.ShapeDtypeStruct((1, 64, 64), jnp.int32))
    shapes = jax.eval_shape(lambda b: model.init(jax.random.key(0), b), batch)
    variables = _random_variables(shapes, 2)
    state = {"params": variables["params"], "batch_stats": variables["batch_stats"]}
    out = planes_net.apply_imagenet_weights(state, str(path), 6)
    k = np.asarray(out["params"]["depth"]["encoder"]["conv1"]["kernel"])
    file_k = np.asarray(enc["params"]["conv1"]["kernel"])
    assert k.shape == (7, 7, 6, 64)
    np.testing.assert_array_equal(k[:, :, :3], file_k)
    assert np.all(k[:, :, 3:] == 0)
    np.testing.assert_array_equal(
        np.asarray(out["params"]["depth"]["encoder"]["layer3_1"]["conv2"]["kernel"]),
        np.asarray(enc["params"]["layer3_1"]["conv2"]["kernel"]))
    np.testing.assert_allclose(np.asarray(out["params"]["pose"]["encoder"]["conv1"]["kernel"]),
                               np.concatenate([file_k] * 2, axis=2) / 2, rtol=1e-6)
    # the decoder (plane head) keeps its own initialisation
    np.testing.assert_array_equal(
        np.asarray(out["params"]["depth"]["decoder"]["head_0"]["kernel"]),
        np.asarray(variables["params"]["depth"]["decoder"]["head_0"]["kernel"]))
    assert out["params"]["depth"]["decoder"]["head_0"]["kernel"].shape[-1] == 3
    with pytest.raises(ValueError, match="expected a"):
        planes_net.expand_first_conv(np.zeros((7, 7, 4, 64)), 6)


def _random_variables(shapes, seed=0):
    """Numpy-filled variables shaped like a Flax init (no compile of the init): He-normal
    kernels keep the ResNet's activations O(1), BN scales / variances near 1."""
    rng = np.random.default_rng(seed)

    def fill(path, x):
        name = path[-1].key
        if name == "kernel":
            return rng.normal(0, np.sqrt(2 / np.prod(x.shape[:-1])), x.shape).astype(x.dtype)
        if name in ("scale", "var"):
            return rng.uniform(0.5, 1.5, x.shape).astype(x.dtype)
        return rng.normal(0, 0.05, x.shape).astype(x.dtype)

    return jax.tree.map(jnp.asarray, jax.tree_util.tree_map_with_path(fill, shapes))


def test_planes_method_trains_and_predicts_consistent_planes(tmp_path):
    """One compiled train step of --method planes (4ch + N2D + continuous + normal loss) on a
    batch from the real loaders, then prediction with the batch's K and superpixels."""
    from jaxdepth.training import datasets, step as step_lib
    from jaxdepth import methods

    root = make_dataset(tmp_path / "data")
    cfg = tiny_config(root, tmp_path / "run", loss=dict(method="planes"),
                      planes=dict(input_channels=4, smoothness="continuous",
                                  normal_loss_weight=0.01, felzenszwalb_min_size=20))
    validate(cfg)
    batch = next(iter(datasets.build_loaders(cfg).train.epoch(0)))
    assert batch.superpixels.shape == (2, 64, 96) and batch.superpixels.dtype == np.int32
    method = methods.get(cfg)
    optimizer, _ = methods.make_optimizer(cfg, 10)
    spec = step_lib.batch_spec(batch)
    variables = _random_variables(jax.eval_shape(
        lambda b: method.model.init(jax.random.key(0), b, train=False), spec))
    state = {"params": variables["params"], "batch_stats": variables["batch_stats"],
             "opt_state": optimizer.init(variables["params"]), "step": jnp.zeros((), jnp.int32)}
    step = step_lib.make_train_step(method.model, method.objective, optimizer)
    state, metrics = step(state, step_lib.put_batch(batch), jax.random.key(1))
    metrics = jax.device_get(metrics)
    assert np.isfinite(metrics["loss"]) and metrics["grad_norm"] > 0
    assert metrics["normal_loss"] > 0 and int(state["step"]) == 1

    out = method.predict(method.variables(state), batch.images[:, 0], batch.K,
                         batch.superpixels)
    assert out["disp"].shape == (2, 64, 96, 1) and out["coeffs"].shape == (2, 64, 96, 3)
    assert np.all((out["disp"] >= 0.01) & (out["disp"] <= 10.0))
    # N2D: the returned disparity is the planes' inverse depth under the batch's K
    back = planes.plane_to_disparity(jnp.asarray(out["coeffs"]),
                                     geometry.invert_K(jnp.asarray(batch.K)))
    # up to the float32 rounding of n^T r, ~1e-7 |n| |r| (random weights give large tilts)
    tol = 1e-6 * (1.0 + np.abs(out["coeffs"]).max())
    np.testing.assert_allclose(np.asarray(back), out["disp"], rtol=1e-5, atol=tol)
    # evaluation (predict_split) feeds the loader's K and superpixels too, never the
    # recompute-at-prediction-size fallback
    from jaxdepth.evaluation.predict import predict_split

    seen, real = [], method.predict

    def spy(v, images, K=None, superpixels=None):
        seen.append(K is not None and superpixels is not None)
        return real(v, images, K, superpixels)

    method.predict = spy
    test_split = root / "splits" / "test_files.txt"
    disps = predict_split(method, method.variables(state), cfg, str(root), str(test_split),
                          batch_size=2, img_ext=".png", progress=False)
    assert len(disps) == len(test_split.read_text().split()) // 3 and seen and all(seen)
    assert not getattr(method, "_warned", False)
