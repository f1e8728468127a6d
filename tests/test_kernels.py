"""jaxdepth.kernels: the native kernel gradient of a convolution against XLA's (float64
references: the same convolution's VJP in float64, and a brute-force sum over taps in numpy),
the conv layer's forward and input gradient unchanged bit for bit, whole-network gradients,
the fallback without a compiler. Skips when the machine has no C++ compiler."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdepth import kernels
from jaxdepth.models import layers

pytestmark = pytest.mark.skipif(not kernels.load(), reason=f"no kernels: {kernels.load_error()}")

DIMS = ("NHWC", "HWIO", "NHWC")


def _conv(x, w, strides, padding):
    return jax.lax.conv_general_dilated(x, w, strides, padding, dimension_numbers=DIMS)


def _brute_force(x, g, k, strides, padding):
    """dw[a, b, c, o] = sum_{n,i,j} xpad[n, i s + a, j s + b, c] g[n, i, j, o], in float64."""
    (pt, pb), (pl, pr) = padding
    xp = np.pad(np.asarray(x, np.float64), ((0, 0), (pt, pb), (pl, pr), (0, 0)))
    g = np.asarray(g, np.float64)
    _, ho, wo, _ = g.shape
    sh, sw = strides
    out = np.zeros((k, k, x.shape[-1], g.shape[-1]))
    for a in range(k):
        for b in range(k):
            taps = xp[:, a:a + sh * (ho - 1) + 1:sh, b:b + sw * (wo - 1) + 1:sw]
            out[a, b] = np.einsum("nhwc,nhwo->co", taps, g)
    return out


# (input NHWC, kernel, stride, padding, output channels): ResNet's stem (6-channel pose input),
# stride-2 and 1x1 layers, channel counts off the kernel's register tiles, a decoder layer
# on a reflection-padded map, enough pixels for several thread parts
CASES = [((2, 20, 28, 6), 7, 2, 3, 64), ((2, 9, 11, 24), 3, 1, 1, 16),
         ((1, 8, 10, 40), 3, 2, 1, 32), ((2, 6, 7, 64), 1, 2, 0, 128),
         ((2, 14, 18, 13), 3, 1, 0, 48), ((1, 4, 5, 520), 3, 1, 1, 16),
         ((3, 40, 260, 16), 3, 1, 1, 32)]


@pytest.mark.parametrize("shape, k, s, p, co", CASES)
def test_kernel_gradient_matches_xla_and_a_float64_brute_force(shape, k, s, p, co):
    rng = np.random.default_rng(sum(shape) + k)
    x = jnp.asarray(rng.standard_normal(shape), jnp.float32)
    w = jnp.asarray(rng.standard_normal((k, k, shape[-1], co)) * 0.1, jnp.float32)
    strides, padding = (s, s), ((p, p), (p, p))
    y = _conv(x, w, strides, padding)
    g = jnp.asarray(rng.standard_normal(y.shape), jnp.float32)

    def grads(f, x, w):
        out, vjp = jax.vjp(lambda a, b: f(a, b, strides, padding), x, w)
        return out, *vjp(g)

    out, gx, gw = jax.jit(lambda x, w: grads(layers.kernel_grad_conv, x, w))(x, w)
    ref_out, ref_gx, ref_gw = jax.jit(lambda x, w: grads(_conv, x, w))(x, w)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(ref_out))
    np.testing.assert_array_equal(np.asarray(gx), np.asarray(ref_gx))
    exact = _brute_force(x, g, k, strides, padding)
    scale = np.abs(exact).max()
    err = np.abs(np.asarray(gw, np.float64) - exact).max() / scale
    xla_err = np.abs(np.asarray(ref_gw, np.float64) - exact).max() / scale
    assert err < max(4 * xla_err, 1e-6), (err, xla_err)


def test_network_gradients_agree_and_the_switch_is_read_at_trace_time():
    """A ResNet-18 encoder's loss gradient with the kernel on equals XLA's to float32
    rounding, leaf by leaf; outside the `use_conv_weight_grad` block the program is XLA's
    (no custom call)."""
    from jaxdepth.models.resnet import ResnetEncoder

    net = ResnetEncoder(num_layers=18)
    x = jnp.asarray(np.random.default_rng(0).random((2, 64, 96, 3)), jnp.float32)
    variables = net.init(jax.random.key(0), x, train=False)

    def loss(params):
        feats, _ = net.apply({**variables, "params": params}, x, train=True,
                             mutable=["batch_stats"])
        return sum(jnp.mean(f ** 2) for f in feats)

    grads = {}
    for on in (False, True):
        with kernels.use_conv_weight_grad(on) as active:
            assert active == on
            fn = jax.jit(jax.grad(loss))
            assert (kernels.TARGET in fn.lower(variables["params"]).as_text()) == on
            grads[on] = fn(variables["params"])
        assert not kernels.conv_weight_grad_active()
    leaves = jax.tree_util.tree_leaves_with_path(grads[True])
    ref = dict(jax.tree_util.tree_leaves_with_path(grads[False]))
    assert len(leaves) == len(ref) > 40
    for path, leaf in leaves:
        r = np.asarray(ref[path])
        np.testing.assert_allclose(np.asarray(leaf), r, rtol=2e-4,
                                   atol=2e-5 * np.abs(r).max() + 1e-12,
                                   err_msg=jax.tree_util.keystr(path))


def test_the_train_step_takes_the_kernel_only_when_asked():
    """make_train_step(conv_weight_grad=True) traces its own step with the kernel, and only
    that step (one built without it is XLA's, whichever is traced first); the flag is
    checked."""
    import flax.linen as nn
    import optax

    from jaxdepth import config
    from jaxdepth.training import step as step_lib

    class Net(nn.Module):
        @nn.compact
        def __call__(self, batch, train=False):
            return layers.conv(batch, 16, 3, padding=1)

    def objective(y, batch, key):
        return jnp.mean(y ** 2), {}

    model, opt = Net(), optax.sgd(0.1)
    x = jnp.ones((1, 8, 8, 3))
    params = model.init(jax.random.key(0), x)["params"]
    state = {"params": params, "batch_stats": {}, "opt_state": opt.init(params),
             "step": jnp.int32(0)}
    texts = {on: step_lib.make_train_step(model, objective, opt, conv_weight_grad=on)
             .lower(state, x, jax.random.key(1)).as_text() for on in (True, False)}
    assert kernels.TARGET in texts[True] and kernels.TARGET not in texts[False]
    assert not kernels.conv_weight_grad_active()
    base = config.replace(config.Config(), data=dict(height=64, width=96))
    with pytest.raises(config.ConfigError, match="--conv_weight_grad"):
        config.validate(config.replace(base, model=dict(conv_weight_grad="fast")))


def test_without_a_compiler_load_says_why_and_training_keeps_xla(monkeypatch, tmp_path):
    monkeypatch.setattr(kernels, "_state", {"loaded": None, "error": ""})
    monkeypatch.setenv("CXX", "")
    monkeypatch.setenv("JAXDEPTH_KERNEL_DIR", str(tmp_path))
    monkeypatch.setattr(kernels.shutil, "which", lambda name: None)
    assert not kernels.load()
    assert "no C++ compiler" in kernels.load_error()
    with kernels.use_conv_weight_grad(True) as active:
        assert not active and not kernels.conv_weight_grad_active()
    assert not list(tmp_path.iterdir())
