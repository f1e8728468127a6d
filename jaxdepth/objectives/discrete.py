"""Discrete-disparity baseline (Johnston & Carneiro, CVPR 2020).

The decoder head at every scale outputs N logits (N = 128 by default); a softmax over them is
a distribution over N bin centres c_k = k / (N - 1), k = 0..N-1, spaced uniformly in the
sigmoid-disparity space [0, 1] that Monodepth2's sigmoid head spans (so the expectation
covers exactly Monodepth2's scaled-disparity range). The head's activation
`moments_head` reduces the volume at once to two channels,

    E[c] = sum_k p_k c_k          (used as Monodepth2's sigmoid disparity)
    Var[c] = sum_k p_k (c_k - E[c])^2   (the uncertainty, in sigmoid units)

so the full N-channel volume never leaves the decoder. The training loss is exactly
Monodepth2's on E[c]; at test time the uncertainty is reported as the variance of the scaled
disparity, Var[c] (1 / min_depth - 1 / max_depth)^2.
"""
from __future__ import annotations

import functools
from typing import Tuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdepth.objectives import monodepth2 as md2


def bin_centres(num_bins: int, dtype=jnp.float32):
    """(N,) bin centres k / (N - 1) in sigmoid-disparity units."""
    if num_bins < 2:
        raise ValueError(f"discrete: num_bins must be >= 2, got {num_bins}")
    return jnp.linspace(0.0, 1.0, num_bins, dtype=dtype)


def mean_logits(num_bins: int, mean: float) -> Tuple[float, ...]:
    """Logits l_k = lam c_k whose softmax over the bin centres c_k has expectation `mean`
    (0 < mean < 1): of all distributions over the bins with that mean, the one of maximum
    entropy. --init_depth's start for the discrete volume (its heads' initial bias), as the
    sigmoid heads start at the logit of their depth. E[c] grows strictly with lam (its
    derivative is Var[c] > 0), so lam is found by bisection in float64."""
    if not 0.0 < mean < 1.0:
        raise ValueError(f"discrete: the initial mean disparity must lie in (0, 1), got {mean}")
    c = np.arange(num_bins, dtype=np.float64) / (num_bins - 1)

    def expectation(lam):
        z = lam * c
        p = np.exp(z - z.max())
        return float(np.sum(p * c) / np.sum(p))

    lo, hi = -1.0, 1.0
    while expectation(lo) > mean:
        lo *= 2.0
    while expectation(hi) < mean:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if expectation(mid) < mean else (lo, mid)
    lam = 0.5 * (lo + hi)
    return tuple(float(v) for v in lam * c)


def disparity_moments(logits, centres):
    """Softmax over the last axis, then the mean and variance of the bin centres.

    logits: (..., N); centres: (N,). Returns (..., 2) = [E[c], Var[c]]. The variance is the
    two-pass form sum p (c - E)^2: E[c^2] - E[c]^2 cancels for peaked distributions, where
    it matters most (a negative variance would break any ranking by uncertainty).
    """
    p = jax.nn.softmax(logits, axis=-1)
    mean = jnp.sum(p * centres, axis=-1, keepdims=True)
    var = jnp.sum(p * jnp.square(centres - mean), axis=-1, keepdims=True)
    return jnp.concatenate([mean, var], axis=-1)


def moments_head(num_bins: int):
    """Decoder activation (B, h, w, N) logits -> (B, h, w, 2) [E, Var] (a picklable partial)."""
    return functools.partial(_moments_activation, num_bins=num_bins)


def _moments_activation(y, num_bins):
    if y.shape[-1] != num_bins:
        raise ValueError(f"discrete: head has {y.shape[-1]} channels, expected {num_bins}")
    return disparity_moments(y, bin_centres(num_bins, y.dtype))


def discrete_loss(outputs: md2.DepthPoseOutputs, batch, key, **md2_kwargs):
    """Monodepth2's loss on the expected sigmoid disparity. outputs.disps: tuple of
    (B, h, w, 2) [E, Var]. Returns (loss, aux) with the mean variance added to aux."""
    expected = outputs._replace(disps=tuple(d[..., :1] for d in outputs.disps))
    loss, aux = md2.monodepth2_loss(expected, batch, key, **md2_kwargs)
    return loss, {**aux, "mean_variance": jnp.mean(outputs.disps[0][..., 1])}


def make_objective(cfg):
    """Binds the config once (Monodepth2's settings)."""
    return functools.partial(discrete_loss, **md2.make_objective(cfg).keywords)
