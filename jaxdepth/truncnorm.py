"""Truncated normal TN(loc, scale; low, high), float32-safe deep in either tail (VDN Eq. 7).

Pure jnp; every function broadcasts over its arguments and works under jit, vmap and grad.
`scale` must be > 0 and the bounds finite with low < high; |bound - loc| / scale may be as
large as ~1e18 (the standardised square must stay finite).

Numerical scheme (why it looks unlike the textbook formulas):
- Mirror. With alpha = (low - loc) / scale, beta = (high - loc) / scale, an interval lying
  mostly above the mean (alpha + beta > 0) is mirrored below it: [a, b] = [-beta, -alpha].
  From then on b is the standardised bound nearest the mean ("near" bound) and a + b <= 0.
- Tail case (b <= 0, the whole interval on one side of the mean). Every quantity is written
  relative to the near bound, y = b - z in [0, w] with w = (high - low) / scale and c = -b:
  the density is proportional to exp(-y (2c + y) / 2), and the normaliser divided by the
  pdf at the bound is Zw = J0(c) - exp(-w (2c + w) / 2) J0(c + w) with the Mills ratio
  J0(t) = Q(t) / phi(t) = sqrt(pi / 2) erfcx(t / sqrt 2). Nothing of size c^2 is ever
  formed, so log_prob / mean / variance keep their relative accuracy at c = 1e7 where
  Phi(b) underflows and -z^2 / 2 - log Z would cancel to garbage.
- Straddling case (b > 0): log Z = log(Phi(b) - Phi(a)) from log_ndtr and a stable
  log-diff-exp; the inverse CDF always runs on the side of the median where the sample lies
  (ndtri_exp of min(p, 1 - p)), so the ndtri argument is never near 1.
- Narrow intervals and short segments (w (2|c| + w) <= 4: the density stays within e^2 of
  its value at the near bound): 12-point Gauss-Legendre integrals about the near bound,
  since every difference-of-CDFs formula cancels there.
- Sampling: tail case by Newton on the mass beyond y (all relative to phi(b)), straddling
  case by ndtri_exp as above; both are F^-1(u), so cdf(sample) is uniform and the pathwise
  gradient is exact. Only the last Newton step is differentiated (the implicit derivative).

Measured in float32 against scipy / mpmath in float64 (tests/test_truncnorm.py; loc in
[-5, 12], scale 1e-6..3, bounds [0.01, 10], tails to 5e6 sd, intervals down to 1e-4 sd):
mean and variance within 1e-6 relative, log_prob within 1.2e-6 absolute, cdf within 5e-6
relative, ppf / sample within 1.1e-6 standard deviations beyond the rounding of x (an
absolute accuracy: the distance to a bound is not resolved relative to itself).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import erf, erfcx, log_ndtr, ndtri

try:
    from jax.scipy.special import ndtri_exp
except ImportError:  # jax < 0.12 has no ndtri_exp
    ndtri_exp = None

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
_SQRT_HALF = math.sqrt(0.5)
# Gauss-Legendre nodes / weights on [0, 1].
_GL_X, _GL_W = np.polynomial.legendre.leggauss(12)
_GL_X, _GL_W = (_GL_X + 1.0) / 2.0, _GL_W / 2.0
# Beyond this distance of the near bound from the mean, the log_ndtr inverse loses ~eps c^2
# and the tail sampler starts Newton from y = 0 (the exponential-tail solution) instead.
_TAIL_START = 8.0
_NEWTON_STEPS = 4


@jax.custom_jvp
def _ndtri_exp_fallback(y):
    """ndtri(exp(y)) for y <= -0.5, for jax versions without `jax.scipy.special.ndtri_exp`.

    exp(y) underflows float32 below y ~ -87 (and ndtri loses accuracy in the denormals), so
    below y = -60 the start is the asymptotic root of log Phi(x) ~ -x^2/2 - log(-x) - log
    sqrt(2 pi); Newton steps on log_ndtr(x) = y then refine either start.
    """
    x = ndtri(jnp.exp(jnp.maximum(y, -60.0)))
    t = jnp.sqrt(jnp.maximum(-2.0 * y - 2.0 * _LOG_SQRT_2PI, 1.0))
    x = jnp.where(y > -60.0, x, -jnp.sqrt(jnp.maximum(t * t - 2.0 * jnp.log(t), 1.0)))
    for _ in range(3):
        # f(x) = log_ndtr(x) - y, f'(x) = phi(x) / Phi(x)
        slope = jnp.exp(-0.5 * x * x - _LOG_SQRT_2PI - log_ndtr(x))
        x = x - (log_ndtr(x) - y) / slope
    return x


@_ndtri_exp_fallback.defjvp
def _ndtri_exp_fallback_jvp(primals, tangents):
    (y,), (dy,) = primals, tangents
    x = _ndtri_exp_fallback(y)
    # dx/dy = Phi(x) / phi(x), from the implicit equation log Phi(x) = y
    return x, dy * jnp.exp(log_ndtr(x) + 0.5 * x * x + _LOG_SQRT_2PI)


if ndtri_exp is None:
    ndtri_exp = _ndtri_exp_fallback


def _float_dtype(*args):
    return jnp.result_type(float, *args)


def _log1mexp(d):
    """log(1 - exp(d)) for d < 0, using the branch that does not cancel (expm1 near 0)."""
    near_zero = d > -math.log(2.0)
    d1 = jnp.where(near_zero, d, -1.0)  # double-where: the unused branch sees a safe value
    d2 = jnp.where(near_zero, -1.0, d)
    return jnp.where(near_zero, jnp.log(-jnp.expm1(d1)), jnp.log1p(-jnp.exp(d2)))


def _log_diff_exp(hi, lo):
    """log(exp(hi) - exp(lo)) for hi >= lo; equal inputs give a large negative number, not
    -inf (log(0) would turn a later clip's zero gradient into NaN)."""
    tiny = jnp.finfo(_float_dtype(hi, lo)).tiny
    return hi + _log1mexp(jnp.minimum(lo - hi, -tiny))


def _mills(t):
    """J0(t) = Q(t) / phi(t) (Mills ratio), accurate for t >= 0 up to ~1e38."""
    return math.sqrt(0.5 * math.pi) * erfcx(t * _SQRT_HALF)


@jnp.vectorize
def _mills_moments(t):
    """(J0, J1, J2)(t), J_n = int_0^inf y^n exp(-t y - y^2 / 2) dy = (-d/dt)^n J0.

    J1 = 1 - t J0 and J2 = J0 - t J1 cancel like t^2 for large t; the derivatives of jax's
    erfcx (fitted directly, not via that identity) do not. Evaluated per element because
    jax's second derivative of erfcx only accepts scalars (a select with a scalar threshold).
    """
    one = jnp.ones_like(t)
    d1 = lambda s: jax.jvp(_mills, (s,), (one,))[1]
    return _mills(t), -d1(t), jax.jvp(d1, (t,), (one,))[1]


class _Canon(NamedTuple):
    """Mirrored, standardised parameters (see the module docstring)."""
    sgn: jax.Array        # +1, or -1 where mirrored; x = loc + sgn * scale * z
    near: jax.Array       # the bound nearest the mean (high, or low where mirrored)
    a: jax.Array          # far standardised bound, a < b and a + b <= 0
    b: jax.Array          # near standardised bound
    c: jax.Array          # -b, distance of the near bound below the mean in the tail case
    w: jax.Array          # (high - low) / scale
    tail: jax.Array       # b <= 0: the interval lies entirely on one side of the mean
    narrow: jax.Array     # density varies by < e^2 over the interval: Gauss-Legendre
    wide: jax.Array       # straddling and not narrow: plain Phi-difference formulas


def _canonical(loc, scale, low, high):
    dtype = _float_dtype(loc, scale, low, high)
    loc, scale, low, high = (jnp.asarray(v, dtype) for v in (loc, scale, low, high))
    alpha, beta = (low - loc) / scale, (high - loc) / scale
    mirror = alpha + beta > 0
    a, b = jnp.where(mirror, -beta, alpha), jnp.where(mirror, -alpha, beta)
    c, w = -b, (high - low) / scale
    tail = c >= 0
    narrow = _small(c, w)
    return _Canon(jnp.where(mirror, -1.0, 1.0).astype(dtype), jnp.where(mirror, low, high),
                  a, b, c, w, tail, narrow, ~tail & ~narrow)


def _gl(s, d):
    """Gauss-Legendre nodes t (..., 12) on [0, d] and weights times exp(-t (2s + t) / 2).

    Summing the weights gives int_0^d exp(-t (2s + t) / 2) dt = the normal mass of a segment
    starting at s (moving away from the mean when s >= 0) relative to phi(s); exact to
    float32 rounding while d (2|s| + d) <= 4, where CDF differences would cancel.
    """
    t = d[..., None] * _GL_X
    return t, d[..., None] * _GL_W * jnp.exp(-0.5 * t * (2 * s[..., None] + t))


def _small(s, d):
    """The exponent of the segment density varies by at most 2 over [0, d]: use _gl."""
    return d * (2 * jnp.abs(s) + d) <= 4.0


def _shifted_moments(k):
    """(Zw, E[y], Var[y]) for the tail / narrow cases; each branch sees safe inputs."""
    # Gauss-Legendre branch (narrow intervals).
    cg, wg = jnp.where(k.narrow, k.c, 0.0), jnp.where(k.narrow, k.w, 1.0)
    y, f = _gl(cg, wg)
    zg = f.sum(-1)
    mg = (f * y).sum(-1) / zg
    vg = (f * (y - mg[..., None]) ** 2).sum(-1) / zg  # two-pass: no E[y^2] - E[y]^2
    # Mills-ratio branch (tail, density falls by more than e^2 across the interval).
    use_m = k.tail & ~k.narrow
    cm, wm = jnp.where(use_m, k.c, 1.0), jnp.where(use_m, k.w, 1.0)
    j0a, j1a, j2a = _mills_moments(cm)
    j0b, j1b, j2b = _mills_moments(cm + wm)
    e = jnp.exp(-0.5 * wm * (2 * cm + wm))
    zm = j0a - e * j0b
    nm = j1a - e * (wm * j0b + j1b)
    sm = j2a - e * (wm**2 * j0b + 2 * wm * j1b + j2b)
    mm = nm / zm
    vm = sm / zm - mm**2
    return (jnp.where(k.narrow, zg, zm), jnp.where(k.narrow, mg, mm),
            jnp.where(k.narrow, vg, vm))


def _wide_log_z(k):
    """log(Phi(b) - Phi(a)) for straddling intervals (b > 0 here, so Phi(b) >= 1/2)."""
    a = jnp.where(k.tail, -1.0, k.a)
    b = jnp.where(k.tail, 0.0, k.b)
    return _log_diff_exp(log_ndtr(b), log_ndtr(a))


def log_prob(x, loc, scale, low, high):
    """log TN(x; loc, scale, low, high); -inf outside [low, high]. Shapes broadcast."""
    k = _canonical(loc, scale, low, high)
    x = jnp.asarray(x, k.a.dtype)
    zw, _, _ = _shifted_moments(k)
    y = k.sgn * (k.near - x) / scale          # distance below the near bound (tail case)
    z = k.sgn * (x - loc) / scale             # mirrored standardised x
    lp_shift = -0.5 * y * (2 * k.c + y) - jnp.log(zw)
    lp_wide = -0.5 * z**2 - _LOG_SQRT_2PI - _wide_log_z(k)
    lp = jnp.where(k.wide, lp_wide, lp_shift) - jnp.log(jnp.asarray(scale, k.a.dtype))
    return jnp.where((x >= low) & (x <= high), lp, -jnp.inf)


def _mass_shifted(k, y0, y1):
    """int_{y0}^{y1} exp(-t (2c + t) / 2) dt for 0 <= y0 <= y1 <= w (tail / narrow cases):
    Gauss-Legendre on short segments, else G(y0) - G(y1) with G(y) = exp(-y (2c + y) / 2)
    J0(c + y) (the mass beyond y), the difference taken with expm1."""
    sg, d = k.c + y0, y1 - y0
    small = _small(sg, d)
    s_safe, d_safe = jnp.where(small, sg, 0.0), jnp.where(small, d, 1.0)
    mass_gl = jnp.exp(-0.5 * y0 * (2 * k.c + y0)) * _gl(s_safe, d_safe)[1].sum(-1)
    use_m = ~small & k.tail
    cm = jnp.where(use_m, k.c, 1.0)
    m0, m1 = jnp.where(use_m, y0, 0.0), jnp.where(use_m, y1, 1.0)
    log_g = lambda y: -0.5 * y * (2 * cm + y) + jnp.log(_mills(cm + y))
    lg0 = log_g(m0)
    mass_m = jnp.exp(lg0) * -jnp.expm1(jnp.minimum(log_g(m1) - lg0, 0.0))
    return jnp.where(small, mass_gl, mass_m)


def _log_mass_wide(lo, hi, s, d):
    """log int_lo^hi phi for the wide case; d = hi - lo taken from x directly, and s the
    segment start measured away from the mean, for the Gauss-Legendre short-segment form."""
    small = _small(s, d)
    s_safe, d_safe = jnp.where(small, s, 0.0), jnp.where(small, d, 1.0)
    tiny = jnp.finfo(d.dtype).tiny  # an empty segment (x on a bound) must not give log 0
    log_gl = -0.5 * s**2 - _LOG_SQRT_2PI + jnp.log(jnp.maximum(_gl(s_safe, d_safe)[1].sum(-1),
                                                                 tiny))
    return jnp.where(small, log_gl, _log_diff_exp(log_ndtr(hi), log_ndtr(lo)))


def cdf(x, loc, scale, low, high):
    """P(X <= x) for X ~ TN(loc, scale; low, high). Shapes broadcast."""
    k = _canonical(loc, scale, low, high)
    x = jnp.asarray(x, k.a.dtype)
    # Shifted cases: mass between x and the near bound (v) and the far bound (vbar).
    ks = k._replace(c=jnp.where(k.wide, 1.0, k.c), w=jnp.where(k.wide, 1.0, k.w))
    y = jnp.where(k.wide, 0.5, jnp.clip(k.sgn * (k.near - x) / scale, 0.0, k.w))
    v, vbar = _mass_shifted(ks, jnp.zeros_like(y), y), _mass_shifted(ks, y, ks.w)
    cdf_s, sf_s = vbar / (v + vbar), v / (v + vbar)
    # Wide case: both Phi differences in log space; normalising by their sum keeps the pair
    # summing to one.
    a, b = jnp.where(k.wide, k.a, -3.0), jnp.where(k.wide, k.b, 1.0)
    far = jnp.where(k.sgn < 0, high, low)
    da = jnp.where(k.wide, jnp.clip(k.sgn * (x - far) / scale, 0.0, k.w), 1.0)  # z - a
    db = jnp.where(k.wide, jnp.clip(k.sgn * (k.near - x) / scale, 0.0, k.w), 1.0)  # b - z
    z = jnp.clip(k.sgn * (x - loc) / scale, a, b)
    la = _log_mass_wide(a, z, a, da)          # from the far bound up (a < 0 is its start)
    lb = _log_mass_wide(-b, -z, -b, db)       # from the near bound down, mirrored
    lab = jnp.logaddexp(la, lb)
    cdf_w, sf_w = jnp.exp(la - lab), jnp.exp(lb - lab)
    cdf_m = jnp.where(k.wide, cdf_w, cdf_s)   # of the mirrored variable
    sf_m = jnp.where(k.wide, sf_w, sf_s)
    out = jnp.where(k.sgn < 0, sf_m, cdf_m)
    return jnp.where(x <= low, 0.0, jnp.where(x >= high, 1.0, out))


def _newton_tail(y, c, w, log_t):
    """One Newton step on h(y) = log G(y) - log T, G(y) = exp(-y (2c + y) / 2) J0(c + y) the
    mass beyond y, h'(y) = -1 / J0(c + y); log G is concave and y stays clipped to [0, w]."""
    j0 = _mills(c + y)
    return jnp.clip(y + (-0.5 * y * (2 * c + y) + jnp.log(j0) - log_t) * j0, 0.0, w)


def _sample_from_uniform(u, loc, scale, low, high):
    """Reparametrised inverse CDF x = F^-1(u); u is kept in [tiny, 1 - 2^-24] so that
    log(u), log(1 - u) and the ndtri argument stay finite (u = 0 from jax.random.uniform)."""
    k = _canonical(loc, scale, low, high)
    fi = jnp.finfo(k.a.dtype)
    u = jnp.clip(jnp.asarray(u, k.a.dtype), fi.tiny, 1.0 - fi.epsneg)
    lu, l1u = jnp.log(u), jnp.log1p(-u)
    mirrored = k.sgn < 0
    lp = jnp.where(mirrored, l1u, lu)   # log of the target cdf of the mirrored variable
    lq = jnp.where(mirrored, lu, l1u)   # ... and of its complement
    # Straddling case: invert on the side of the median where the sample lies.
    log_z = _log_diff_exp(log_ndtr(k.b), log_ndtr(k.a))
    lcdf = jnp.logaddexp(log_ndtr(k.a), lp + log_z)    # log Phi(z)
    lsf = jnp.logaddexp(log_ndtr(-k.b), lq + log_z)    # log Phi(-z)
    lower = lcdf <= lsf
    z = jnp.where(lower, 1.0, -1.0) * ndtri_exp(jnp.minimum(jnp.where(lower, lcdf, lsf), -0.5))
    x_straddle = loc + k.sgn * scale * z
    # Tail case: solve G(y) = T in y = b - z >= 0 (all relative to phi(b), nothing of size
    # c^2), T = p J0(c) + q exp(-w (2c + w) / 2) J0(c + w), from the log_ndtr answer when c
    # is moderate, else from y = 0 (the first step is then the exponential-tail solution).
    ct, wt = jnp.where(k.tail, k.c, 1.0), jnp.where(k.tail, k.w, 1.0)
    log_t = jnp.logaddexp(lp + jnp.log(_mills(ct)),
                          lq - 0.5 * wt * (2 * ct + wt) + jnp.log(_mills(ct + wt)))
    guess = jnp.where(ct > _TAIL_START, 0.0, jnp.clip(k.b - z, 0.0, wt))
    y = jax.lax.stop_gradient(jnp.where(k.tail, guess, 0.0))
    frozen = [jax.lax.stop_gradient(v) for v in (ct, wt, log_t)]
    for _ in range(_NEWTON_STEPS - 1):
        y = _newton_tail(y, *frozen)
    # The last step alone is differentiated: at the root its derivative is the implicit one,
    # -(dh / dtheta) / h'(y), and the earlier steps would only add graph, not gradient.
    y = _newton_tail(y, ct, wt, log_t)
    x_tail = k.near - k.sgn * scale * y
    return jnp.clip(jnp.where(k.tail, x_tail, x_straddle), low, high)


def ppf(q, loc, scale, low, high):
    """Quantile function F^-1(q): low at q = 0, high at q = 1, NaN outside [0, 1]."""
    q = jnp.asarray(q)
    x = _sample_from_uniform(q, loc, scale, low, high)
    x = jnp.where(q <= 0, low, jnp.where(q >= 1, high, x))
    return jnp.where((q < 0) | (q > 1), jnp.nan, x)


def sample(key, loc, scale, low, high, num_samples):
    """Reparametrised samples (num_samples, *broadcast(loc, scale, low, high).shape).

    loc, scale: e.g. (B, H, W, 1) disparity posterior parameters; num_samples is a Python
    int (static under jit). x = F^-1(u) with u ~ U(0, 1), so jax.grad flows to loc and scale
    (and the bounds) through the inverse CDF; gradients are finite for any u that
    jax.random.uniform returns, including 0.
    """
    dtype = _float_dtype(loc, scale, low, high)
    shape = jnp.broadcast_shapes(*(jnp.shape(v) for v in (loc, scale, low, high)))
    u = jax.random.uniform(key, (num_samples, *shape), dtype)
    return _sample_from_uniform(u, loc, scale, low, high)


def _wide_moments(k):
    """E[z], Var[z] of the mirrored standard variable for straddling, non-narrow intervals."""
    a, b = jnp.where(k.wide, k.a, -3.0), jnp.where(k.wide, k.b, 1.0)
    zn = 0.5 * (erf(b * _SQRT_HALF) - erf(a * _SQRT_HALF))   # a < 0 < b: no cancellation
    p = jnp.exp(-0.5 * a**2 - _LOG_SQRT_2PI) / zn
    r = jnp.exp(-0.5 * b**2 - _LOG_SQRT_2PI) / zn
    return p - r, 1.0 + a * p - b * r - (p - r) ** 2


def mean(loc, scale, low, high):
    """E[X] for X ~ TN(loc, scale; low, high). Shapes broadcast."""
    k = _canonical(loc, scale, low, high)
    _, mean_y, _ = _shifted_moments(k)
    mean_z, _ = _wide_moments(k)
    m = jnp.where(k.wide, loc + k.sgn * scale * mean_z, k.near - k.sgn * scale * mean_y)
    return jnp.clip(m, low, high)


def variance(loc, scale, low, high):
    """Var[X] for X ~ TN(loc, scale; low, high), in [0, (high - low)^2 / 4]."""
    k = _canonical(loc, scale, low, high)
    _, _, var_y = _shifted_moments(k)
    _, var_z = _wide_moments(k)
    var = jnp.clip(jnp.where(k.wide, var_z, var_y), 0.0, 0.25 * k.w**2)
    return jnp.asarray(scale, k.a.dtype) ** 2 * var


def depth_mode(loc, scale, min_depth, max_depth):
    """Mode of depth D = 1 / X, X ~ TN(loc, scale; 1 / max_depth, 1 / min_depth) (VDN Eq. 8).

    loc, scale: disparity location / scale, e.g. (B, H, W, 1); returns depth, same shape,
    in [min_depth, max_depth].

    Derivation: p_D(d) = p_X(1 / d) / d^2, so d/dd log p_D = (1 - mu d - 2 s^2 d^2) / (s^2 d^3)
    is positive below and negative above the positive root d* of 2 s^2 d^2 + mu d - 1 = 0;
    the mode on [min_depth, max_depth] is clip(d*). Eq. 8 writes
    d* = (sqrt(mu^2 + 8 s^2) - mu) / (4 s^2), which cancels to 0 in float32 once
    8 s^2 < eps mu^2 (s ~ 1e-4 for mu ~ 1). Multiplying by (sqrt(.) + mu) / (sqrt(.) + mu)
    gives the equal d* = 2 / (mu + sqrt(mu^2 + 8 s^2)), a sum of positives for mu >= 0. For
    mu < 0 that sum cancels instead, so the disparity-space mode 1 / d* is taken as
    4 s^2 / (sqrt(mu^2 + 8 s^2) - mu) there. Clipping 1 / d* to [1 / max, 1 / min] before
    inverting avoids dividing by zero when mu < 0 and s underflows.
    """
    dtype = _float_dtype(loc, scale, min_depth, max_depth)
    mu, s2 = jnp.asarray(loc, dtype), jnp.asarray(scale, dtype) ** 2
    pos = mu >= 0
    mu_p, mu_n = jnp.where(pos, mu, 1.0), jnp.where(pos, -1.0, mu)
    s2_n = jnp.where(pos, 1.0, s2)
    inv_pos = 0.5 * (mu_p + jnp.sqrt(jnp.maximum(mu_p**2 + 8 * s2, jnp.finfo(dtype).tiny)))
    inv_neg = 4 * s2_n / (jnp.sqrt(mu_n**2 + 8 * s2_n) - mu_n)
    inv = jnp.clip(jnp.where(pos, inv_pos, inv_neg), 1.0 / max_depth, 1.0 / min_depth)
    return jnp.clip(1.0 / inv, min_depth, max_depth)


def depth_median(loc, scale, min_depth, max_depth):
    """Median of depth D = 1 / X, X ~ TN(loc, scale; 1 / max_depth, 1 / min_depth).

    1 / x is decreasing, so P(D <= 1 / m) = P(X >= m) and the median of D is 1 / the median
    of X, `ppf(0.5)`; in [min_depth, max_depth]. For a narrow posterior it is 1 / loc, as the
    mode (`depth_mode`) is; as the scale grows at a fixed location it moves toward the camera
    too, less than the mode, because the interval reaches further above loc than below."""
    dtype = _float_dtype(loc, scale, min_depth, max_depth)
    low, high = jnp.asarray(1.0 / max_depth, dtype), jnp.asarray(1.0 / min_depth, dtype)
    m = ppf(jnp.asarray(0.5, dtype), jnp.asarray(loc, dtype), jnp.asarray(scale, dtype), low,
            high)
    return jnp.clip(1.0 / jnp.clip(m, low, high), min_depth, max_depth)


def depth_at_location(loc, scale, min_depth, max_depth):
    """1 / loc clipped to [min_depth, max_depth]: the depth of the disparity mode (the mode of
    X is its location where that is inside the interval). `scale` is not used; the
    signature is `depth_mode`'s, so that the three point estimates are interchangeable."""
    del scale
    dtype = _float_dtype(loc, min_depth, max_depth)
    inv = jnp.clip(jnp.asarray(loc, dtype), 1.0 / max_depth, 1.0 / min_depth)
    return jnp.clip(1.0 / inv, min_depth, max_depth)


# VDN's point estimates of depth, by --point_estimate: the paper's mode (Eq. 8), the median,
# and the depth of the disparity mode.
DEPTH_POINT_ESTIMATES = {"mode": depth_mode, "median": depth_median,
                         "location": depth_at_location}
