"""Networks: shapes, parameter counts, BatchNorm semantics, decoder heads, pose scaling."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import linen as nn

import jaxdepth.models as models
from jaxdepth.models import DepthDecoder, PoseDecoder, ResnetEncoder
from jaxdepth.models.layers import (BatchNorm, conv, max_pool, restoring_sigmoid,
                                    small_input_conv, upsample_nearest2x)


def _numpy_variables(init, *args, seed=0):
    """Random variables shaped like `init(key, *args)` without compiling `init`.

    Jitting a Flax init costs ~1 s of XLA compile per random initialiser on CPU (15 s for a
    ResNet-18); tracing it under eval_shape costs nothing, so numpy fills the leaves.
    """
    shapes = jax.eval_shape(init, jax.random.key(0), *args)
    rng = np.random.default_rng(seed)

    def fill(path, s):
        name = path[-1].key
        if name == "kernel":  # He-normal keeps activations O(1) through the ResNet
            return rng.normal(0, np.sqrt(2 / np.prod(s.shape[:-1])), s.shape).astype(np.float32)
        if name in ("scale", "var"):
            return rng.uniform(0.5, 1.5, s.shape).astype(np.float32)
        return rng.normal(0, 0.1, s.shape).astype(np.float32)

    return jax.tree_util.tree_map_with_path(fill, shapes)


def test_public_names():
    assert set(models.__all__) == {"ResnetEncoder", "DepthDecoder", "PoseDecoder"}


# torchvision's published parameter counts minus the classifier (fc: 512 or 2048 -> 1000).
_TORCHVISION_PARAMS = {18: 11_689_512 - 513_000, 34: 21_797_672 - 513_000,
                       50: 25_557_032 - 2_049_000}


@pytest.mark.parametrize("num_layers", [18, 34, 50])
def test_encoder_shapes_and_parameter_count(num_layers):
    model = ResnetEncoder(num_layers)
    x = jax.ShapeDtypeStruct((2, 64, 64, 3), jnp.float32)
    variables = jax.eval_shape(lambda x: model.init(jax.random.key(0), x, train=False), x)
    feats = jax.eval_shape(lambda v, x: model.apply(v, x, train=False), variables, x)
    mult = 4 if num_layers == 50 else 1
    assert model.num_ch_enc == (64, 64 * mult, 128 * mult, 256 * mult, 512 * mult)
    assert [f.shape for f in feats] == [(2, 64 // 2 ** (k + 1), 64 // 2 ** (k + 1), c)
                                        for k, c in enumerate(model.num_ch_enc)]
    n_params = sum(int(np.prod(p.shape)) for p in jax.tree_util.tree_leaves(variables["params"]))
    assert n_params == _TORCHVISION_PARAMS[num_layers]


@pytest.mark.slow
def test_resnet50_forward_runs():
    model = ResnetEncoder(50)
    x = jnp.full((1, 64, 64, 3), 0.5)
    v = _numpy_variables(functools.partial(model.init, train=False), x)
    feats = jax.jit(functools.partial(model.apply, train=False))(v, x)
    assert feats[-1].shape == (1, 2, 2, 2048) and all(bool(jnp.isfinite(f).all()) for f in feats)


def test_encoder_rejects_wrong_channels():
    with pytest.raises(ValueError, match=r"\(B, H, W, 6\)"):
        ResnetEncoder(18, num_input_images=2).init(jax.random.key(0), jnp.zeros((1, 64, 64, 3)),
                                                   train=False)
    with pytest.raises(ValueError, match="num_layers"):
        ResnetEncoder(20).num_ch_enc


def test_batchnorm_matches_torch_formulas():
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, (2, 3, 5, 4)).astype(np.float32)
    bn = BatchNorm()
    v = dict(bn.init(jax.random.key(0), x, train=True))
    assert np.all(v["batch_stats"]["mean"] == 0) and np.all(v["batch_stats"]["var"] == 1)
    v["params"] = {"scale": rng.uniform(0.5, 2, 4).astype(np.float32),
                   "bias": rng.normal(size=4).astype(np.float32)}
    v["batch_stats"] = {"mean": rng.normal(size=4).astype(np.float32),
                        "var": rng.uniform(0.5, 2, 4).astype(np.float32)}
    p, s = v["params"], v["batch_stats"]
    # Reference: torch.nn.BatchNorm2d's documented formulas, in float64 numpy.
    x64 = x.astype(np.float64).reshape(-1, 4)
    mu, var_b, var_u = x64.mean(0), x64.var(0), x64.var(0, ddof=1)
    y, upd = bn.apply(v, x, train=True, mutable=["batch_stats"])
    want = (x64 - mu) / np.sqrt(var_b + 1e-5) * p["scale"] + p["bias"]
    np.testing.assert_allclose(np.asarray(y).reshape(-1, 4), want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(upd["batch_stats"]["mean"], 0.9 * s["mean"] + 0.1 * mu, rtol=1e-6)
    np.testing.assert_allclose(upd["batch_stats"]["var"], 0.9 * s["var"] + 0.1 * var_u, rtol=1e-6)
    y_eval = bn.apply(v, x, train=False)
    want = (x64 - s["mean"]) / np.sqrt(s["var"] + 1e-5) * p["scale"] + p["bias"]
    np.testing.assert_allclose(np.asarray(y_eval).reshape(-1, 4), want, rtol=1e-5, atol=1e-5)


def test_encoder_train_mode_needs_mutable_stats_and_differs_from_eval():
    model = ResnetEncoder(18)
    x = jax.random.uniform(jax.random.key(1), (2, 64, 64, 3))
    v = _numpy_variables(functools.partial(model.init, train=False), x)
    with pytest.raises(Exception, match="batch_stats"):
        jax.eval_shape(functools.partial(model.apply, train=True), v, x)
    train_feats, upd = jax.jit(functools.partial(model.apply, train=True,
                                                 mutable=["batch_stats"]))(v, x)
    eval_feats = jax.jit(functools.partial(model.apply, train=False))(v, x)
    # The running stats are random, unrelated to this batch: the two modes must disagree, and
    # all 20 BN layers (bn1, 2 per block, 3 downsamples) must move their running statistics.
    assert float(jnp.abs(train_feats[4] - eval_feats[4]).max()) > 1e-3
    old = jax.tree_util.tree_leaves(v["batch_stats"])
    new = jax.tree_util.tree_leaves(upd["batch_stats"])
    assert len(old) == len(new) == 2 * 20
    assert all(not np.allclose(a, b) for a, b in zip(old, new))


@pytest.mark.parametrize("hw,kernel,stride,pad", [((2, 3), 3, 1, 1), ((1, 2), 3, 1, 1),
                                                  ((2, 2), 3, 2, 1), ((2, 4), 3, 1, 1),
                                                  ((3, 5), 7, 2, 3), ((4, 6), 3, 1, 1)])
def test_small_input_conv_equals_xla_convolution_with_gradients(hw, kernel, stride, pad):
    """The matmul form of a convolution whose input is smaller than its kernel (and the pass-
    through for larger inputs, (4, 6)) against lax.conv_general_dilated in float64: values,
    input gradient and kernel gradient."""
    with jax.enable_x64(True):
        rng = np.random.default_rng(0)
        x = jnp.asarray(rng.normal(size=(2, *hw, 5)))
        k = jnp.asarray(rng.normal(size=(kernel, kernel, 5, 7)))
        dn = jax.lax.conv_dimension_numbers(x.shape, k.shape, ("NHWC", "HWIO", "NHWC"))
        args = ((stride, stride), ((pad, pad), (pad, pad)))

        def loss(f, x, k):
            y = f(x, k, *args, dimension_numbers=dn)
            return jnp.sum(jnp.sin(y)), y

        (_, want), gw = jax.value_and_grad(functools.partial(loss, jax.lax.conv_general_dilated),
                                           (0, 1), has_aux=True)(x, k)
        (_, got), gg = jax.value_and_grad(functools.partial(loss, small_input_conv), (0, 1),
                                          has_aux=True)(x, k)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    for a, b in zip(gg, gw):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


class _Conv3x3(nn.Module):
    @nn.compact
    def __call__(self, x):
        return conv(x, 16, 3, padding=1)


def test_conv_layer_on_a_tiny_map_lowers_to_a_matmul():
    """A 3x3 conv layer on a 2 x 3 map lowers to a dot and no convolution (XLA would swap the
    operands of that convolution and run it as a loop nest); on a 6 x 6 map it stays a
    convolution. The lowered StableHLO is what jaxdepth emits, before XLA's passes."""
    def lowered(h, w):
        x = jnp.ones((2, h, w, 8))
        variables = _Conv3x3().init(jax.random.key(0), x)
        return jax.jit(_Conv3x3().apply).lower(variables, x).as_text()

    small, large = lowered(2, 3), lowered(6, 6)
    assert "convolution" not in small and "dot_general" in small
    assert "convolution" in large


def _max_pool_grad_loop(x, g, size=3, stride=2, pad=1):
    """Brute force: each window's gradient to its first maximum in row-major order, as
    torch's MaxPool2d does."""
    b, h, w, c = x.shape
    xp = np.pad(x, ((0, 0), (pad, pad), (pad, pad), (0, 0)), constant_values=-np.inf)
    dxp = np.zeros(xp.shape, np.float64)
    for n in range(b):
        for oi in range(g.shape[1]):
            for oj in range(g.shape[2]):
                for ch in range(c):
                    win = xp[n, oi * stride:oi * stride + size, oj * stride:oj * stride + size, ch]
                    k = int(np.argmax(win))   # first maximum, row-major
                    dxp[n, oi * stride + k // size, oj * stride + k % size, ch] += g[n, oi, oj, ch]
    return dxp[:, pad:pad + h, pad:pad + w, :]


@pytest.mark.parametrize("shape", [(2, 9, 11, 3), (1, 8, 12, 2), (2, 5, 4, 1)])
def test_max_pool_values_and_first_maximum_gradient(shape):
    """layers.max_pool: the values of nn.max_pool (torch's -inf padding), and a gradient
    that a brute-force loop over windows confirms (first maximum in row-major order, summed
    where windows overlap), on inputs with many ties (ReLU zeros, values on a 0.5 grid).
    It also equals JAX's own gradient of nn.max_pool bit for bit, so a model trains the
    same."""
    rng = np.random.default_rng(sum(shape))
    x = np.maximum(np.round(rng.standard_normal(shape) * 2) / 2, 0).astype(np.float32)
    x[0, :3, :3, 0] = 0.0    # a window of equal values

    def pooled(v):
        return nn.max_pool(v, (3, 3), strides=(2, 2), padding=((1, 1), (1, 1)))

    y, vjp = jax.vjp(max_pool, jnp.asarray(x))
    y_ref, vjp_ref = jax.vjp(pooled, jnp.asarray(x))
    np.testing.assert_array_equal(y, y_ref)
    g = rng.standard_normal(y.shape).astype(np.float32)
    (dx,) = vjp(jnp.asarray(g))
    np.testing.assert_allclose(dx, _max_pool_grad_loop(x, g), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(dx, vjp_ref(jnp.asarray(g))[0])
    assert np.count_nonzero(dx) < dx.size   # the ties sent some pixels nothing


def test_upsample_nearest_matches_numpy_repeat():
    x = np.arange(2 * 3 * 4 * 5, dtype=np.float32).reshape(2, 3, 4, 5)
    np.testing.assert_array_equal(upsample_nearest2x(x), x.repeat(2, 1).repeat(2, 2))


def _features(key, b=2, h=64, w=96, chans=(64, 64, 128, 256, 512)):
    keys = jax.random.split(key, 5)
    return tuple(jax.random.normal(k, (b, h // 2 ** (i + 1), w // 2 ** (i + 1), c))
                 for i, (k, c) in enumerate(zip(keys, chans)))


def test_depth_decoder_sigmoid_shapes_order_and_range():
    feats = _features(jax.random.key(0))
    dec = DepthDecoder(scales=(3, 0, 1))
    v = _numpy_variables(dec.init, feats)
    outs = jax.jit(dec.apply)(v, feats)
    assert [o.shape for o in outs] == [(2, 8, 12, 1), (2, 64, 96, 1), (2, 32, 48, 1)]
    for o in outs:
        assert float(o.min()) > 0.0 and float(o.max()) < 1.0
    assert set(v["params"]) == {f"upconv_{i}_{j}" for i in range(5) for j in range(2)} | {
        "head_3", "head_0", "head_1"}


def test_depth_decoder_custom_head_applies_activation_to_conv_output():
    feats = _features(jax.random.key(2), b=1, h=32, w=64)
    # A head may change the channel count: here it returns the raw conv output beside its
    # clipped copy, so one compiled decoder shows both what the head sees and what it does.
    head = lambda y: jnp.concatenate([y, jnp.clip(y, -0.1, 0.1)], axis=-1)  # noqa: E731
    dec = DepthDecoder(num_output_channels=3, activation=head)
    v = _numpy_variables(dec.init, feats)
    assert v["params"]["head_0"]["kernel"].shape == (3, 3, 16, 3)
    outs = jax.jit(dec.apply)(v, feats)
    assert [o.shape for o in outs] == [(1, 32 // 2 ** s, 64 // 2 ** s, 6) for s in range(4)]
    for o in outs:
        np.testing.assert_array_equal(o[..., 3:], np.clip(o[..., :3], -0.1, 0.1))
    assert float(jnp.abs(outs[0][..., :3]).max()) > 0.1  # the clip was active somewhere


def test_restoring_sigmoid_is_the_sigmoid_with_the_gradient_of_a_penalty_beyond_the_bound():
    """Forward: the sigmoid bit for bit. Gradient: that of the second formulation
    sigmoid(z) + strength / 2 relu(|z| - bound)^2 written out and differentiated by jax, and
    (inside the band) the plain sigmoid's; at z = +-30 the plain gradient is < 1e-12 and the
    pull is strength (30 - bound) toward the band."""
    bound, strength = 12.0, 1e-3
    with jax.enable_x64(True):
        z = jnp.linspace(-40.0, 40.0, 801, dtype=jnp.float64)
        w = jnp.cos(z)  # a cotangent that is not constant
        np.testing.assert_array_equal(restoring_sigmoid(z, bound, strength), jax.nn.sigmoid(z))

        def explicit(z):
            return jnp.sum(w * jax.nn.sigmoid(z)) + strength / 2 * jnp.sum(
                jax.nn.relu(jnp.abs(z) - bound) ** 2)

        g = jax.grad(lambda z: jnp.sum(w * restoring_sigmoid(z, bound, strength)))(z)
        want = jax.grad(explicit)(z)
        plain = jax.grad(lambda z: jnp.sum(w * jax.nn.sigmoid(z)))(z)
        g0 = {z0: float(jax.grad(lambda z: restoring_sigmoid(z, bound, strength))(
            jnp.float64(z0))) for z0 in (-30.0, 30.0)}
        plain0 = float(jax.grad(jax.nn.sigmoid)(jnp.float64(30.0)))
    np.testing.assert_allclose(g, want, rtol=1e-12, atol=1e-300)
    inside = np.abs(np.asarray(z)) <= bound
    np.testing.assert_allclose(np.asarray(g)[inside], np.asarray(plain)[inside], rtol=1e-13)
    assert plain0 < 1e-12
    for z0, g_z0 in g0.items():
        assert g_z0 == pytest.approx(np.sign(z0) * strength * (30.0 - bound), rel=1e-9)


def test_restoring_head_pulls_a_saturated_decoder_back_and_the_flag_builds_it():
    """A decoder whose disparity heads start saturated (bias -25: every pixel at the far
    bound): with the plain sigmoid the heads' biases get no gradient (< 1e-9); with the
    restoring sigmoid each head's bias gets -strength * sum over its pixels of (|z| - bound),
    the analytic pull, and its outputs are unchanged. --disp_restoring_bound builds it into
    Monodepth2's network; it is refused for other methods and for a bad value."""
    from jaxdepth import methods
    from jaxdepth.config import Config, ConfigError, replace, validate

    bound, strength = 12.0, 1e-3
    feats = _features(jax.random.key(3), b=1, h=32, w=64)
    results = {}
    for name, act in (("plain", nn.sigmoid),
                      ("restoring", functools.partial(restoring_sigmoid, bound=bound,
                                                      strength=strength))):
        dec = DepthDecoder(activation=act, head_bias=-25.0)
        v = _numpy_variables(dec.init, feats)
        v = {"params": {**v["params"], **{f"head_{s}": {
            "kernel": v["params"][f"head_{s}"]["kernel"] * 0.01,
            "bias": jnp.full((1,), -25.0)} for s in range(4)}}}

        def loss(params):
            outs = dec.apply({"params": params}, feats)
            return sum(jnp.mean((o - 0.3) ** 2) for o in outs), outs

        (_, outs), grads = jax.jit(jax.value_and_grad(loss, has_aux=True))(v["params"])
        results[name] = (outs, grads)
    # the heads' logits: the same parameters through a decoder whose heads are the identity
    logits = jax.jit(DepthDecoder(activation=lambda y: y).apply)(v, feats)
    outs_p, grads_p = results["plain"]
    outs_r, grads_r = results["restoring"]
    for s in range(4):
        np.testing.assert_array_equal(outs_r[s], outs_p[s])
        assert float(jnp.abs(grads_p[f"head_{s}"]["bias"]).max()) < 1e-9
        assert float(logits[s].max()) < -bound
        want = -strength * float(jnp.sum(jnp.abs(logits[s]) - bound))
        assert float(grads_r[f"head_{s}"]["bias"][0]) == pytest.approx(want, rel=1e-4)

    cfg = validate(replace(Config(), model=dict(disp_restoring_bound=bound, pose_num_layers=0)))
    act = methods.get(cfg).model.activation
    assert act.func is restoring_sigmoid and act.keywords == dict(bound=bound,
                                                                 strength=strength)
    assert methods.get(validate(Config())).model.activation is nn.sigmoid
    # the collapse warning's hint names the flag until it is set
    assert "--disp_restoring_bound=12" in methods.get(validate(Config())).collapse_hint()
    assert methods.get(cfg).collapse_hint() == ""
    photometric = replace(Config(), loss=dict(method="photometric_uncertainty"))
    assert "--disp_restoring_bound=12" in methods.get(validate(photometric)).collapse_hint()
    assert methods.get(validate(replace(photometric, model=dict(
        disp_restoring_bound=bound)))).collapse_hint() == ""
    # VDN: the location heads (of the images and of the VampPrior's pseudo-images), not the
    # scale heads
    vdn = methods.get(validate(replace(cfg, loss=dict(method="vdn"))))
    assert vdn.model.activation.func is restoring_sigmoid
    assert vdn.model.second_activation is not vdn.model.activation
    # ManyDepth: the teacher's and the multi-frame network's heads
    many = methods.get(validate(replace(cfg, loss=dict(method="manydepth"))))
    assert many.model.activation.func is restoring_sigmoid and many.collapse_hint() == ""
    assert methods.get(validate(replace(Config(), loss=dict(method="manydepth")))
                       ).model.activation is nn.sigmoid
    assert "--disp_restoring_bound=12" in methods.get(
        validate(replace(Config(), loss=dict(method="manydepth")))).collapse_hint()
    for bad, msg in ((dict(model=dict(disp_restoring_bound=-1.0)), "--disp_restoring_bound=-1.0"),
                     (dict(model=dict(disp_restoring_bound=12.0, disp_restoring_strength=0.0)),
                      "a strength > 0"),
                     (dict(model=dict(disp_restoring_bound=12.0), loss=dict(method="planes")),
                      "only for --method=monodepth2 / vdn / photometric_uncertainty / manydepth, "
                      "not planes")):
        with pytest.raises(ConfigError, match=msg):
            validate(replace(Config(), **bad))


def test_depth_decoder_rejects_sizes_not_multiple_of_32():
    feats = _features(jax.random.key(0), h=64, w=96)
    bad = feats[:4] + (jnp.zeros((2, 3, 3, 512)),)
    with pytest.raises(ValueError, match="multiples of 32"):
        DepthDecoder().init(jax.random.key(0), bad)
    with pytest.raises(ValueError, match=r"features\[1\]"):
        DepthDecoder(num_ch_enc=(64, 256, 512, 1024, 2048)).init(jax.random.key(0), feats)


def test_pose_decoder_scaling_and_layout():
    last = jax.random.uniform(jax.random.key(0), (2, 2, 3, 512))
    dec = PoseDecoder(num_frames_to_predict_for=2)
    v = _numpy_variables(dec.init, [[last]])
    # Zero final kernel: the output is the bias, averaged over H, W, times 0.01, read as
    # N groups of (axisangle, translation).
    bias = np.arange(12, dtype=np.float32)
    v["params"]["pose_2"] = {"kernel": np.zeros((1, 1, 256, 12), np.float32), "bias": bias}
    axisangle, translation = jax.jit(dec.apply)(v, (last,))  # one encoder output passed directly
    want = 0.01 * bias.reshape(2, 6)
    np.testing.assert_allclose(axisangle, np.broadcast_to(want[:, :3], (2, 2, 3)), rtol=1e-6)
    np.testing.assert_allclose(translation, np.broadcast_to(want[:, 3:], (2, 2, 3)), rtol=1e-6)
    with pytest.raises(ValueError, match="num_input_features"):
        dec.apply(v, [[last], [last]])


@pytest.mark.slow  # ~20-45 s of XLA compile on 2 cores; the train-step tests differentiate too
def test_encoder_decoder_gradients_finite():
    enc, dec = ResnetEncoder(18), DepthDecoder()
    x = jax.random.uniform(jax.random.key(0), (2, 64, 64, 3))
    ve = _numpy_variables(functools.partial(enc.init, train=False), x)
    vd = _numpy_variables(dec.init, jax.eval_shape(functools.partial(enc.apply, train=False),
                                                   ve, x))

    def loss(params):
        feats, upd = enc.apply({"params": params[0], "batch_stats": ve["batch_stats"]}, x,
                               train=True, mutable=["batch_stats"])
        return sum(jnp.mean(o) for o in dec.apply({"params": params[1]}, feats)), upd

    grads, _ = jax.jit(jax.grad(loss, has_aux=True))((ve["params"], vd["params"]))
    leaves = jax.tree_util.tree_leaves(grads)
    assert all(bool(jnp.isfinite(g).all()) for g in leaves)
    assert float(jnp.abs(grads[0]["conv1"]["kernel"]).max()) > 0


def test_init_depth_sets_the_disparity_heads_bias():
    """--init_depth: every disparity head's bias is the logit of that depth (the inverse of
    disp_to_depth), so a fresh network predicts about that depth; the default keeps
    Monodepth2's initialisation (torch's uniform bias, depth near 2 min_depth)."""
    from jaxdepth import geometry
    from jaxdepth import methods
    from jaxdepth.config import Config, ConfigError, replace, validate

    logit = geometry.depth_to_logit(12.0, 0.1, 100.0)
    _, depth = geometry.disp_to_depth(jax.nn.sigmoid(jnp.float32(logit)), 0.1, 100.0)
    assert float(depth) == pytest.approx(12.0, rel=1e-5)
    x = jnp.asarray(np.random.default_rng(0).random((1, 64, 96, 3)), jnp.float32)
    medians = {}
    for init in (0.0, 12.0):
        cfg = validate(replace(Config(), data=dict(height=64, width=96),
                               model=dict(init_depth=init, pose_num_layers=0)))
        net = methods.get(cfg).model
        v = net.init(jax.random.key(0), x, method="predict_depth")
        heads = [v["params"]["depth"]["decoder"][f"head_{s}"]["bias"] for s in range(4)]
        if init:
            np.testing.assert_allclose(np.concatenate(heads), logit, rtol=1e-6)
        sig = net.apply(v, x, method="predict_depth")[0]
        medians[init] = float(np.median(geometry.disp_to_depth(sig, 0.1, 100.0)[1]))
    assert medians[0.0] < 0.5                        # Monodepth2: about 0.2 m
    assert 4.0 < medians[12.0] < 36.0                # the head's random weights spread it
    # VDN: the location head (not the scale head) starts there too
    cfg = validate(replace(Config(), data=dict(height=64, width=96), loss=dict(method="vdn"),
                           model=dict(init_depth=12.0, pose_num_layers=0),
                           vdn=dict(prior="fixed")))
    v = methods.get(cfg).model.init(jax.random.key(0), x, method="predict_posterior")
    np.testing.assert_allclose(v["params"]["depth"]["decoder"]["head_0"]["bias"], logit,
                               rtol=1e-6)
    assert not np.allclose(v["params"]["depth"]["scale_decoder"]["head_0"]["bias"], logit)
    for bad, msg in ((dict(model=dict(init_depth=200.0)), "--init_depth=200.0"),
                     (dict(model=dict(init_depth=5.0), loss=dict(method="planes")),
                      "--init_depth=5.0: only")):
        with pytest.raises(ConfigError, match=msg):
            validate(replace(Config(), **bad))
