"""Layers shared by the jaxdepth networks (Flax Linen, NHWC, float32).

- `BatchNorm`: batch normalisation with PyTorch's exact train-mode semantics, so weights and
  running statistics imported from PyTorch behave the same and keep evolving the same way.
- `conv` / `reflect_conv3x3`: convolutions with explicit symmetric padding, initialised as
  `torch.nn.Conv2d` is by default (the decoders were tuned with that initialisation); a
  convolution whose input is spatially smaller than its kernel runs as one matmul
  (`small_input_conv`), and with ``--conv_weight_grad=kernel`` the others take their kernel
  gradient from `jaxdepth.kernels` (`kernel_grad_conv`).
- `upsample_nearest2x`: nearest-neighbour x2 upsampling by broadcasting (no gather).
- `max_pool`: ResNet's 3x3 / 2 max pooling (torch's MaxPool2d padding semantics) whose
  gradient is computed tap by tap instead of by XLA's select-and-scatter.
- `restoring_sigmoid`: the sigmoid in the forward pass whose saturated inputs keep a gradient
  back toward range (an opt-in guard against the disparity heads' absorbing state).
- `AUGMENT_RNG`: the rng stream of train-time randomness inside a network.
"""
from __future__ import annotations

import functools
from typing import Optional

import jax
import jax.numpy as jnp
from flax import linen as nn

from jaxdepth import kernels

# The rng stream a network draws its train-time randomness from (ManyDepth's lookup-frame
# augmentation): the train step passes its key, folded with the step, under this name.
AUGMENT_RNG = "augment"

# torch.nn.Conv2d default: kaiming_uniform_(a=sqrt(5)) == U(-1/sqrt(fan_in), 1/sqrt(fan_in)),
# i.e. variance 1 / (3 fan_in).
torch_default_kernel_init = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")
# torchvision's ResNet: kaiming_normal_(mode="fan_out", nonlinearity="relu"), not truncated.
resnet_kernel_init = nn.initializers.variance_scaling(2.0, "fan_out", "normal")


def torch_default_bias_init(fan_in: int):
    """torch.nn.Conv2d's default bias initialiser U(-1/sqrt(fan_in), 1/sqrt(fan_in))."""
    bound = 1.0 / float(fan_in) ** 0.5

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


def small_input_conv(inputs, kernel, window_strides, padding, lhs_dilation=None,
                     rhs_dilation=None, dimension_numbers=None, feature_group_count=1,
                     precision=None):
    """`lax.conv_general_dilated` for Flax's NHWC / HWIO convolutions (the same signature and
    result), computed as patches @ kernel when the input's spatial area is smaller than the
    kernel's.

    Why: XLA's algebraic simplifier swaps the operands of such a convolution (it treats the
    smaller input as the filter), and XLA's CPU backend then runs the swapped, kernel-reversed
    convolution as a plain loop nest. Measured in this jaxlib (0.12.1, 2 cores): the 3x3,
    512-channel convolutions of ResNet's last stage on the 2 x 3 map of a 64 x 96 input took
    ~100 ms each, and the Monodepth2 train step at 64 x 96, batch 2, took 1.03 s against
    0.31-0.34 s at 64 x 160 or 64 x 192 (where the map is 2 x 5 or 2 x 6, nothing is
    swapped). Gathering the kh * kw shifted taps into one (B * H' * W', kh * kw * Cin) matrix
    makes it a matmul forward and backward. Exact up to float32 summation order.
    Larger inputs, when `kernels.use_conv_weight_grad` is on, go to `kernel_grad_conv` where
    it applies. Any other case (dilations, groups) is `lax.conv_general_dilated` itself.
    """
    kh, kw = kernel.shape[:2]
    flax_layout = (dimension_numbers is not None
                   and tuple(dimension_numbers.lhs_spec) == (0, 3, 1, 2)
                   and tuple(dimension_numbers.rhs_spec) == (3, 2, 0, 1))
    plain = (inputs.ndim == 4 and kernel.ndim == 4 and feature_group_count == 1
             and all(d == 1 for d in (lhs_dilation or (1, 1)))
             and all(d == 1 for d in (rhs_dilation or (1, 1)))
             and not isinstance(padding, str))
    small = flax_layout and plain and inputs.shape[1] * inputs.shape[2] < kh * kw
    pads = None if isinstance(padding, str) else tuple((int(lo), int(hi)) for lo, hi in padding)
    if (flax_layout and plain and not small and kernels.conv_weight_grad_active()
            and kernel.shape[-1] % 16 == 0 and inputs.dtype == kernel.dtype == jnp.float32
            and all(0 <= p < k for (p, _), k in zip(pads, (kh, kw)))
            and all(hi >= 0 for _, hi in pads)):
        return kernel_grad_conv(inputs, kernel, tuple(window_strides), pads)
    if not small:
        return jax.lax.conv_general_dilated(
            inputs, kernel, window_strides, padding, lhs_dilation=lhs_dilation,
            rhs_dilation=rhs_dilation, dimension_numbers=dimension_numbers,
            feature_group_count=feature_group_count, precision=precision)
    return patch_matmul_conv(inputs, kernel, window_strides, padding, precision)


_FLAX_DIMS = ("NHWC", "HWIO", "NHWC")


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def kernel_grad_conv(inputs, kernel, window_strides, padding):
    """NHWC / HWIO `lax.conv_general_dilated` (padding: ((top, bottom), (left, right)), top
    and left below the kernel's size, none negative) whose kernel gradient is
    `kernels.conv_weight_grad` (output channels a multiple of 16). The
    forward pass and the input gradient are XLA's, bit for bit; the kernel gradient agrees
    with XLA's to float32 summation order (tests/test_kernels.py)."""
    return jax.lax.conv_general_dilated(inputs, kernel, window_strides, padding,
                                        dimension_numbers=_FLAX_DIMS)


def _kernel_grad_conv_fwd(inputs, kernel, window_strides, padding):
    return kernel_grad_conv(inputs, kernel, window_strides, padding), (inputs, kernel)


def _kernel_grad_conv_bwd(window_strides, padding, residuals, g):
    inputs, kernel = residuals
    _, input_vjp = jax.vjp(lambda x: jax.lax.conv_general_dilated(
        x, kernel, window_strides, padding, dimension_numbers=_FLAX_DIMS), inputs)
    (pt, _), (pl, _) = padding
    grad_kernel = kernels.conv_weight_grad(inputs, g, kernel.shape[:2], window_strides,
                                           (pt, pl))
    return input_vjp(g)[0], grad_kernel


kernel_grad_conv.defvjp(_kernel_grad_conv_fwd, _kernel_grad_conv_bwd)


def conv_patches(inputs, kernel_hw, window_strides, padding):
    """(B, H', W', kh * kw * Cin): the kh * kw strided taps of the padded NHWC input,
    concatenated in the (i, j, c) order of an HWIO kernel's first three axes.
    `padding`: ((top, bottom), (left, right))."""
    kh, kw = kernel_hw
    (pt, pb), (pl, pr) = padding
    x = jnp.pad(inputs, ((0, 0), (pt, pb), (pl, pr), (0, 0)))
    h, w = x.shape[1:3]
    sh, sw = window_strides
    oh, ow = (h - kh) // sh + 1, (w - kw) // sw + 1
    return jnp.concatenate([x[:, i:i + sh * (oh - 1) + 1:sh, j:j + sw * (ow - 1) + 1:sw, :]
                            for i in range(kh) for j in range(kw)], axis=-1)


def patch_matmul_conv(inputs, kernel, window_strides, padding, precision=None):
    """NHWC / HWIO convolution as one matmul: `conv_patches` as a
    (B * H' * W', kh * kw * Cin) matrix times the kernel reshaped to (kh * kw * Cin, Cout)."""
    patches = conv_patches(inputs, kernel.shape[:2], window_strides, padding)
    b, oh, ow, k = patches.shape
    y = jnp.dot(patches.reshape(b * oh * ow, k), kernel.reshape(k, -1), precision=precision)
    return y.reshape(b, oh, ow, -1)


def conv(x: jax.Array, features: int, kernel: int, *, strides: int = 1, padding: int = 0,
         use_bias: bool = True, kernel_init=torch_default_kernel_init,
         bias_init=None, name: Optional[str] = None) -> jax.Array:
    """Zero-padded square convolution with torch's padding semantics, inside a compact module.

    x: (B, H, W, Cin) -> (B, H', W', features). `padding` is symmetric (torch `padding=p`):
    Flax's 'SAME' pads (0, 1) at stride 2 instead of (1, 1) and would shift every feature
    map by half a pixel against weights trained in PyTorch. bias_init None: torch's default.
    """
    fan_in = kernel * kernel * x.shape[-1]
    return nn.Conv(
        features, (kernel, kernel), strides=(strides, strides),
        padding=((padding, padding), (padding, padding)), use_bias=use_bias,
        kernel_init=kernel_init, bias_init=bias_init or torch_default_bias_init(fan_in),
        conv_general_dilated=small_input_conv, name=name,
    )(x)


def reflect_conv3x3(x: jax.Array, features: int, name: Optional[str] = None,
                    bias_init=None) -> jax.Array:
    """3x3 convolution (with bias) on the input reflection-padded by 1 pixel.

    x: (B, H, W, Cin) with H, W >= 2 -> (B, H, W, features). Reflection (not zero) padding
    avoids the dark border a zero pad imprints on dense disparity maps.
    """
    x = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)), mode="reflect")
    return conv(x, features, 3, name=name, bias_init=bias_init)


def upsample_nearest2x(x: jax.Array) -> jax.Array:
    """Nearest-neighbour x2 upsampling. x: (B, H, W, C) -> (B, 2H, 2W, C).

    Broadcast + reshape instead of `jax.image.resize`: no gather, and the gradient is a plain
    2x2 sum-reduction.
    """
    b, h, w, c = x.shape
    x = jnp.broadcast_to(x[:, :, None, :, None, :], (b, h, 2, w, 2, c))
    return x.reshape(b, 2 * h, 2 * w, c)


def _pool_taps(xp, size, stride, out_hw):
    """The size x size strided views of the padded input, one per window position, in
    row-major window order; each has the pooled output's shape."""
    oh, ow = out_hw
    return [((i, j), xp[:, i:i + stride * (oh - 1) + 1:stride,
                       j:j + stride * (ow - 1) + 1:stride, :])
            for i in range(size) for j in range(size)]


@functools.partial(jax.custom_vjp, nondiff_argnums=(1, 2, 3))
def max_pool(x: jax.Array, size: int = 3, stride: int = 2, padding: int = 1) -> jax.Array:
    """Max pooling of x: (B, H, W, C) over size x size windows at `stride`, padded by
    `padding` with -inf on each side (torch's MaxPool2d(size, stride, padding)); the values
    are `nn.max_pool`'s.

    The gradient goes, as in torch and in XLA's select-and-scatter, to the first maximum of
    each window in row-major order (ties are common after a ReLU), summed where windows
    overlap. Why not XLA's: its CPU backend expands select-and-scatter into a variadic
    reduce-window that carries four int32 index maps of the padded input, plus a scatter;
    measured in the Monodepth2 step at 64x192, batch 8 (jax 0.12.1, 2-core AMD EPYC, loaded
    machine), that was ~5 % of the step's thunk time for three pools. Here the backward pass
    is size^2 compares against the pooled output and interior-padded adds, which fuse.
    """
    return _max_pool_fwd(x, size, stride, padding)[0]


def _max_pool_fwd(x, size, stride, padding):
    pads = ((0, 0), (padding, padding), (padding, padding), (0, 0))
    y = jax.lax.reduce_window(x, -jnp.inf, jax.lax.max, (1, size, size, 1),
                              (1, stride, stride, 1), pads)
    return y, (x, y)


def _max_pool_bwd(size, stride, padding, residuals, g):
    x, y = residuals
    xp = jnp.pad(x, ((0, 0), (padding, padding), (padding, padding), (0, 0)),
                 constant_values=-jnp.inf)
    hp, wp = xp.shape[1:3]
    oh, ow = y.shape[1:3]
    taken = jnp.zeros(y.shape, bool)
    firsts = []
    for (i, j), tap in _pool_taps(xp, size, stride, (oh, ow)):
        first = (tap == y) & ~taken
        taken = taken | first
        firsts.append(((i, j), first))
    # g of the windows whose first maximum sits at tap (i, j), spread back onto the padded
    # grid (rows i, i + stride, ..., columns j, j + stride, ...). Taps in reverse order: an
    # input pixel then receives its windows' gradients in the windows' row-major order, as
    # the scatter adds them, so the sums round alike.
    zero = jnp.zeros((), g.dtype)
    dxp = None
    for (i, j), first in reversed(firsts):
        spread = jax.lax.pad(
            jnp.where(first, g, zero), zero,
            ((0, 0, 0), (i, hp - i - stride * (oh - 1) - 1, stride - 1),
             (j, wp - j - stride * (ow - 1) - 1, stride - 1), (0, 0, 0)))
        dxp = spread if dxp is None else dxp + spread
    return (dxp[:, padding:hp - padding, padding:wp - padding, :],)


max_pool.defvjp(_max_pool_fwd, _max_pool_bwd)


@functools.partial(jax.custom_vjp, nondiff_argnums=(1, 2))
def restoring_sigmoid(z: jax.Array, bound: float, strength: float) -> jax.Array:
    """sigmoid(z), exactly, with the gradient of sigmoid(z) + strength / 2 relu(|z| - bound)^2
    per element: inside |z| <= bound the plain sigmoid's, beyond it a pull of
    strength (|z| - bound) back toward the band.

    The hazard it names: a sigmoid head whose logits run past ~15 has a gradient below 1e-6,
    so a disparity map that reaches its depth bound everywhere (within a few dozen steps from
    random weights at a high learning rate) never leaves it. The penalty acts on the gradient
    only: the outputs are the plain sigmoid's, so a model trained with it is a plain
    Monodepth2 model. It is a sum over elements, so each saturated pixel gets the same pull
    at any batch size or resolution."""
    return jax.nn.sigmoid(z)


def _restoring_sigmoid_fwd(z, bound, strength):
    s = jax.nn.sigmoid(z)
    return s, (z, s)


def _restoring_sigmoid_bwd(bound, strength, residuals, g):
    z, s = residuals
    return (g * s * (1.0 - s) + strength * jnp.sign(z) * jax.nn.relu(jnp.abs(z) - bound),)


restoring_sigmoid.defvjp(_restoring_sigmoid_fwd, _restoring_sigmoid_bwd)


class BatchNorm(nn.Module):
    """BatchNorm over (B, H, W) per channel, matching `torch.nn.BatchNorm2d` exactly.

    x: (B, H, W, C) -> (B, H, W, C). Parameters `scale`, `bias`; collection `batch_stats`
    holds `mean`, `var`. train=True normalises with the biased batch variance and updates
    `mean <- m * mean + (1 - m) * batch_mean`, `var <- m * var + (1 - m) * unbiased_var`
    (m = momentum = 0.9 is torch's momentum 0.1). Flax's own BatchNorm stores the *biased*
    variance, which drifts from PyTorch by n / (n - 1), about 9 % at the 2 x 3 ResNet
    stride-32 map of a 64 x 96 batch of 2. Under a sharded `jit` the batch statistics are
    global over all devices by construction.
    """
    momentum: float = 0.9
    epsilon: float = 1e-5

    @nn.compact
    def __call__(self, x: jax.Array, train: bool) -> jax.Array:
        c = x.shape[-1]
        scale = self.param("scale", nn.initializers.ones, (c,), jnp.float32)
        bias = self.param("bias", nn.initializers.zeros, (c,), jnp.float32)
        ra_mean = self.variable("batch_stats", "mean", lambda: jnp.zeros((c,), jnp.float32))
        ra_var = self.variable("batch_stats", "var", lambda: jnp.ones((c,), jnp.float32))
        if train:
            axes = (0, 1, 2)
            mean = jnp.mean(x, axis=axes)
            # Two-pass variance: E[x^2] - E[x]^2 cancels catastrophically in float32 when
            # |mean| >> std, which un-normalised conv outputs can reach.
            var = jnp.mean(jnp.square(x - mean), axis=axes)
            if not self.is_initializing():
                n = x.size // c
                unbiased = var * (n / max(n - 1, 1))
                m = self.momentum
                ra_mean.value = m * ra_mean.value + (1.0 - m) * jax.lax.stop_gradient(mean)
                ra_var.value = m * ra_var.value + (1.0 - m) * jax.lax.stop_gradient(unbiased)
        else:
            mean, var = ra_mean.value, ra_var.value
        # One multiply-add per element: fold the normalisation into the affine transform.
        mul = scale * jax.lax.rsqrt(var + self.epsilon)
        return x * mul + (bias - mean * mul)
