"""Disparity priors for VDN and the Monte-Carlo KL (VDN Eqs. 6, 9, 10).

The posterior q(x) = TN(x; mu, sigma, 1 / max_depth, 1 / min_depth) is factorised over
pixels, so every prior here is per pixel too and every function returns per-pixel values.

Choices (the paper leaves them open):
- No stop_gradient anywhere. With the VampPrior, gradients of the KL reach the pseudo-image
  posteriors and through them the pseudo-inputs and the shared network, as in Tomczak &
  Welling's VampPrior; a caller who wants a fixed target wraps the pseudo parameters in
  `jax.lax.stop_gradient`.
- `kl_monte_carlo` returns the KL per pixel in nats. Summed over pixels it is the KL of the
  factorised posterior (the exact ELBO term); averaged over pixels it is on the scale of a
  per-pixel mean photometric loss. Which one (and the weight beta) is the objective's choice.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxdepth import truncnorm

FIXED_PRIOR_LOC = 0.5    # VDN's fixed-prior ablation: TN(0.5, 2.0) on the posterior interval
FIXED_PRIOR_SCALE = 2.0


class TruncNormPrior(NamedTuple):
    """A truncated-normal prior (a pytree, so it can cross jit boundaries)."""
    loc: jax.Array
    scale: jax.Array
    low: jax.Array
    high: jax.Array

    def log_prob(self, x):
        """log p(x), broadcasting x against the parameters."""
        return truncnorm.log_prob(x, self.loc, self.scale, self.low, self.high)


def fixed_prior(low, high, loc=FIXED_PRIOR_LOC, scale=FIXED_PRIOR_SCALE):
    """The fixed prior TN(loc, scale; low, high); pass `.log_prob` to `kl_monte_carlo`."""
    return TruncNormPrior(*(jnp.asarray(v, jnp.result_type(float, v))
                            for v in (loc, scale, low, high)))


def fixed_prior_log_prob(x, low, high, loc=FIXED_PRIOR_LOC, scale=FIXED_PRIOR_SCALE):
    """log TN(x; loc, scale, low, high) of the fixed prior; x any shape."""
    return truncnorm.log_prob(x, loc, scale, low, high)


def vamp_prior_log_prob(x, pseudo_loc, pseudo_scale, low, high):
    """VampPrior log density per pixel (VDN Eq. 10).

    x: (..., B, H, W, 1) disparity samples (any leading axes; the trailing axes broadcast
    against the pseudo parameters' (H, W, 1)). pseudo_loc, pseudo_scale: (K, H, W, 1), the
    posterior the network predicts at each pixel for each of the K pseudo-images.
    Returns (..., B, H, W, 1): log (1/K) sum_k TN(x; loc_k, scale_k, low, high), the mixture
    taken pixel by pixel, with logsumexp so that far-out samples do not underflow to log 0.
    """
    x = jnp.asarray(x)
    pseudo_loc, pseudo_scale = jnp.asarray(pseudo_loc), jnp.asarray(pseudo_scale)
    if pseudo_loc.shape != pseudo_scale.shape:
        raise ValueError(f"vamp_prior_log_prob: pseudo_loc {pseudo_loc.shape} and "
                         f"pseudo_scale {pseudo_scale.shape} must have the same shape")
    if pseudo_loc.ndim < 1 or pseudo_loc.shape[0] < 1:
        raise ValueError("vamp_prior_log_prob: pseudo_loc needs a leading K >= 1 axis, got "
                         f"shape {pseudo_loc.shape}")
    pixel_ndim = pseudo_loc.ndim - 1
    if x.ndim < pixel_ndim:
        raise ValueError(f"vamp_prior_log_prob: x {x.shape} has fewer axes than the "
                         f"per-pixel shape {pseudo_loc.shape[1:]} of pseudo_loc")
    num = pseudo_loc.shape[0]
    # (K, 1, ..., 1, H, W, 1): the normalisers are then computed once per (k, pixel) and
    # only the quadratic term is broadcast over the samples.
    expand = (num,) + (1,) * (x.ndim - pixel_ndim) + pseudo_loc.shape[1:]
    log_k = truncnorm.log_prob(x[None], pseudo_loc.reshape(expand),
                               pseudo_scale.reshape(expand), low, high)
    return jax.nn.logsumexp(log_k, axis=0) - math.log(num)


def kl_monte_carlo(samples, q_loc, q_scale, low, high,
                   prior_log_prob_fn: Callable[[jax.Array], jax.Array]):
    """Per-pixel Monte-Carlo KL(q || p) = mean_s [log q(x_s) - log p(x_s)] (VDN Eq. 6).

    samples: (S, ...) reparametrised draws from q (e.g. `truncnorm.sample`, the same draws
    the photometric term uses); q_loc, q_scale: broadcastable to samples.shape[1:];
    prior_log_prob_fn: x (S, ...) -> log p(x), e.g. `fixed_prior(low, high).log_prob` or
    `functools.partial(vamp_prior_log_prob, pseudo_loc=..., pseudo_scale=..., low=...,
    high=...)`. Returns samples.shape[1:]. Unbiased for every S; gradients flow to q through
    both the samples (pathwise) and log q, and to the prior's parameters.
    """
    samples = jnp.asarray(samples)
    if samples.ndim < 1:
        raise ValueError("kl_monte_carlo: samples needs a leading sample axis (S, ...)")
    log_q = truncnorm.log_prob(samples, q_loc, q_scale, low, high)
    return jnp.mean(log_q - prior_log_prob_fn(samples), axis=0)
