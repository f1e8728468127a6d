"""Truncated normals whose location lies inside their interval: the fast path of VDN's step.

Every distribution VDN evaluates per pixel and per sample (the posterior, the VampPrior's
components) has its location in [low, high], because the location head is a sigmoid mapped
onto the interval. Then alpha = (low - mu) / sigma <= 0 <= beta = (high - mu) / sigma, and

    Z = Phi(beta) - Phi(alpha) = (erf(beta / sqrt 2) + erf(-alpha / sqrt 2)) / 2

is a sum of two non-negative terms: no cancellation for any sigma (the tail and
narrow-interval cases that `jaxdepth.truncnorm` handles for arbitrary locations never
arise). These functions use that, with every per-(distribution, pixel) constant computed
once and only a quadratic (or one inverse CDF) per sample. `truncnorm.sample` /
`truncnorm.log_prob` evaluate all of their branches on every element instead; at VDN's
sizes they were over half of a training step (measured: 3.9 M samples + log densities,
forward and backward, 8.8 s of a 14.6 s objective at 64 x 192, batch 8, S = 10). Results
agree with `jaxdepth.truncnorm` to float32 rounding in this domain (tests/test_vdn.py).
Outside it (loc outside [low, high]) they are not valid; use `jaxdepth.truncnorm`.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax.scipy.special import erf, erfc, ndtri

_SQRT_HALF = math.sqrt(0.5)
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
# Smallest inverse-CDF argument: ndtri is finite down to ~1e-30 in float32 but returns -inf
# in the denormal range (~1e-38), and a clip's zero gradient times inf is NaN.
_P_MIN = 1e-30


def log_normaliser(loc, scale, low, high):
    """log(sigma sqrt(2 pi) Z) for low <= loc <= high; shapes broadcast."""
    alpha, beta = (low - loc) / scale, (high - loc) / scale
    z = 0.5 * (erf(beta * _SQRT_HALF) + erf(-alpha * _SQRT_HALF))
    return jnp.log(scale) + _LOG_SQRT_2PI + jnp.log(z)


def log_prob(x, loc, scale, low, high):
    """log TN(x; loc, scale, low, high) for x and loc in [low, high]; shapes broadcast."""
    z = (x - loc) / scale
    return -0.5 * z * z - log_normaliser(loc, scale, low, high)


def quantile(u, loc, scale, low, high):
    """Inverse CDF F^-1(u) for low <= loc <= high (reparametrised: differentiable in loc,
    scale). u is kept in [tiny, 1 - 2^-24] (jax.random.uniform can return exactly 0).

    x = mu + sigma Phi^-1(p) with p = Phi(alpha) + u Z, inverted on the side of the median
    where the sample lies: Phi^-1(p) for p <= 1/2, else -Phi^-1(q) with
    q = 1 - p = Phi(-beta) + (1 - u) Z, both sums of non-negatives, so the ndtri argument
    never approaches 1 (where float32 would cap samples at 5.3 sigma).
    """
    dtype = jnp.result_type(float, u, loc, scale, low, high)
    fi = jnp.finfo(dtype)
    u = jnp.clip(jnp.asarray(u, dtype), fi.tiny, 1.0 - fi.epsneg)
    alpha, beta = (low - loc) / scale, (high - loc) / scale
    mass = 0.5 * (erf(beta * _SQRT_HALF) + erf(-alpha * _SQRT_HALF))
    p = 0.5 * erfc(-alpha * _SQRT_HALF) + u * mass          # Phi(alpha) + u Z
    q = 0.5 * erfc(beta * _SQRT_HALF) + (1.0 - u) * mass    # Phi(-beta) + (1 - u) Z
    lower = p <= q
    z = jnp.where(lower, ndtri(jnp.maximum(jnp.where(lower, p, 0.5), _P_MIN)),
                  -ndtri(jnp.maximum(jnp.where(lower, 0.5, q), _P_MIN)))
    return jnp.clip(loc + scale * z, low, high)


def sample(key, loc, scale, low, high, num_samples):
    """Reparametrised samples (num_samples, *broadcast shape), low <= loc <= high.

    Draws u ~ U(0, 1) exactly as `truncnorm.sample` does (same key, same shape), so the two
    return the same samples up to rounding; x = `quantile(u, ...)`.
    """
    dtype = jnp.result_type(float, loc, scale, low, high)
    shape = jnp.broadcast_shapes(*(jnp.shape(v) for v in (loc, scale, low, high)))
    u = jax.random.uniform(key, (num_samples, *shape), dtype)
    return quantile(u, loc, scale, low, high)


def mixture_log_prob(x, locs, scales, low, high):
    """log (1/K) sum_k TN(x; locs[k], scales[k], low, high), per pixel (VDN Eq. 10).

    x: (..., B, H, W, 1) inside [low, high]; locs, scales: (K, H, W, 1) with locs inside
    [low, high]. The normalisers are computed once per (k, pixel); per sample and component
    only -z^2 / 2 remains, fused into the logsumexp (which keeps far-out samples from
    underflowing to log 0). The component axis is moved last, so the logsumexp is a
    contiguous row reduction (measured 2.7x faster, forward + backward, than reducing a
    leading K axis on CPU). Returns x's shape.
    """
    num = locs.shape[0]
    locs_t, scales_t = jnp.moveaxis(locs, 0, -1), jnp.moveaxis(scales, 0, -1)  # (H, W, 1, K)
    const = -log_normaliser(locs_t, scales_t, low, high)
    z = (x[..., None] - locs_t) / scales_t
    return jax.nn.logsumexp(const - 0.5 * z * z, axis=-1) - math.log(num)
