"""jaxdepth.truncnorm against scipy (float64), mpmath quadrature deep in the tails, finite
differences, and finiteness of gradients at the extremes."""
import jax
import jax.numpy as jnp
import mpmath as mp
import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy import stats

from jaxdepth import truncnorm as tn

F32 = np.float32
LOW, HIGH = float(F32(0.01)), 10.0  # float32-representable, so references see jax's bounds
ONE_MINUS = np.nextafter(F32(1), F32(0))  # largest float32 below 1

# Compiling these graphs dominates the run time, so every forward check goes through one
# jitted function at one padded size, and the gradient checks run eagerly (op by op) at one
# size, grad of a sum standing in for vmap(grad) (all functions are elementwise).
_N = 1024
_N_GRAD = 2048
_N_DRAWS = 20000


@jax.jit
def _forward(x, q, l, s, lo, hi):
    return (tn.mean(l, s, lo, hi), tn.variance(l, s, lo, hi), tn.cdf(x, l, s, lo, hi),
            tn.log_prob(x, l, s, lo, hi), tn.ppf(q, l, s, lo, hi))


def forward(x, q, l, s, lo, hi):
    """(mean, variance, cdf(x), log_prob(x), ppf(q)) as float64 numpy, any broadcastable
    inputs up to _N elements."""
    args = np.broadcast_arrays(*(np.asarray(v, F32) for v in (x, q, l, s, lo, hi)))
    shape, n = args[0].shape, args[0].size
    assert n <= _N
    padded = [np.pad(a.ravel(), (0, _N - n), mode="edge") for a in args]
    return [np.asarray(v, np.float64)[:n].reshape(shape) for v in _forward(*padded)]


_draw = jax.jit(tn._sample_from_uniform)


def draws(key, l, s, lo, hi):
    """_N_DRAWS samples of one TN (scalar parameters), through one compiled function."""
    u = jax.random.uniform(key, (_N_DRAWS,), jnp.float32)
    return np.asarray(_draw(u, F32(l), F32(s), F32(lo), F32(hi)), np.float64)


def grads(fn, *args):
    """d fn / d(args) elementwise, eagerly, for 1-D inputs of up to _N_GRAD elements."""
    args = np.broadcast_arrays(*(np.asarray(v, F32) for v in args))
    n = args[0].size
    padded = [jnp.asarray(np.pad(a.ravel(), (0, _N_GRAD - n), mode="edge")) for a in args]
    g = jax.grad(lambda *p: jnp.sum(fn(*p)), argnums=tuple(range(len(args))))(*padded)
    return [np.asarray(v, np.float64)[:n] for v in g]


# ---------------------------------------------------------------- mpmath reference


def mp_reference(loc, scale, low, high, xs=()):
    """Mean, variance, and log pdf / cdf at xs, by 30-digit quadrature.

    The integrand exp(-(z^2 - r^2) / 2) is taken relative to the bound r nearest the mean
    (0 if the interval straddles it), with break points at multiples of the tail's spread
    next to r, so that nothing underflows at z ~ 1e7.
    """
    mp.mp.dps = 30
    loc, scale, low, high = (mp.mpf(float(v)) for v in (loc, scale, low, high))
    a, b = (low - loc) / scale, (high - loc) / scale
    r = a if a > 0 else (b if b < 0 else mp.mpf(0))
    spread = 1 / max(abs(r), mp.mpf(1))
    pts = sorted({a, b, r} | {r + sgn * k * spread for k in (1, 4, 16, 64) for sgn in (-1, 1)
                              if a < r + sgn * k * spread < b})
    g = lambda z: mp.exp(-(z - r) * (z + r) / 2)
    zint = mp.quad(g, pts)
    m = mp.quad(lambda z: z * g(z), pts) / zint
    v = mp.quad(lambda z: (z - m) ** 2 * g(z), pts) / zint
    out = {"mean": float(loc + scale * m), "var": float(scale**2 * v), "logpdf": [], "cdf": []}
    for x in xs:
        z = (mp.mpf(float(x)) - loc) / scale
        out["logpdf"].append(float(-(z - r) * (z + r) / 2 - mp.log(zint) - mp.log(scale)))
        out["cdf"].append(float(mp.quad(g, [p for p in pts if p < z] + [z]) / zint))
    return out


# Deep tails where scipy's float64 formulas lose digits and jax.random.truncated_normal
# returns one value for every draw; plus narrow intervals where CDF differences cancel.
DEEP = [(10.0, 1.0, 0.0, 2.0), (0.0, 1.0, 8.0, 9.0), (0.0, 1.0, 20.0, 21.0),
        (-5.0, 0.1, LOW, HIGH), (-2.0, 1e-3, LOW, HIGH), (12.0, 1e-3, LOW, HIGH),
        (-2.0, 1e-6, LOW, HIGH), (0.0, 1.0, 0.5, 0.5001), (0.0, 1.0, -1e-3, 1e-3),
        (0.0, 1.0, 8.0, 8.2), (5.0, 3.0, LOW, HIGH)]


def test_deep_tail_moments_log_prob_cdf_vs_mpmath():
    params = np.array(DEEP, F32)
    mean, var, _, _, _ = forward(0.0, 0.5, *params.T)
    x = mean.astype(F32)  # log_prob and cdf at the mean
    _, _, cdf, lp, _ = forward(x, 0.5, *params.T)
    for i, (l, s, lo, hi) in enumerate(params):
        ref = mp_reference(l, s, lo, hi, xs=[x[i]])
        np.testing.assert_allclose(mean[i], ref["mean"], rtol=2e-6,
                                   atol=float(np.spacing(np.abs(hi))))
        np.testing.assert_allclose(var[i], ref["var"], rtol=1e-5)
        np.testing.assert_allclose(lp[i], ref["logpdf"][0], rtol=2e-6, atol=2e-6)
        np.testing.assert_allclose(cdf[i], ref["cdf"][0], rtol=1e-5, atol=1.2e-7)


def test_mills_moments_vs_mpmath():
    """J_n(t) = int_0^inf y^n exp(-t y - y^2/2) dy, the building block of the tail formulas."""
    ts = np.array([0.0, 0.7, 2.0, 3.3, 8.0, 100.0, 2e3, 1e5, 1e7], F32)
    j = np.stack([np.asarray(v, np.float64) for v in jax.jit(tn._mills_moments)(ts)])
    mp.mp.dps = 60
    for i, t in enumerate(ts):
        t = mp.mpf(float(t))
        j0 = mp.sqrt(mp.pi / 2) * mp.erfc(t / mp.sqrt(2)) * mp.exp(t * t / 2)
        j1 = 1 - t * j0
        ref = [j0, j1, j0 - t * j1]
        np.testing.assert_allclose(j[:, i], [float(v) for v in ref], rtol=1e-6)


# ---------------------------------------------------------------- scipy grid


def _scipy_grid():
    locs = np.concatenate([np.linspace(LOW, HIGH, 9), [-0.5, 0.0, 10.5, 12.0]])
    scales = np.geomspace(1e-3, 3.0, 9)
    l, s = (v.ravel() for v in np.meshgrid(locs, scales, indexing="ij"))
    l, s = np.append(l, -5.0), np.append(s, 0.1)
    # scipy's float64 variance loses ~eps c^4 when the interval is c sd from the mean.
    c = np.maximum(np.maximum(LOW - l, l - HIGH), 0) / s
    keep = c <= 20
    return l[keep].astype(F32).astype(np.float64), s[keep].astype(F32).astype(np.float64)


def test_against_scipy_on_grid():
    l, s = _scipy_grid()
    dist = stats.truncnorm((LOW - l) / s, (HIGH - l) / s, loc=l, scale=s)
    qs = np.array([1e-4, 0.01, 0.25, 0.5, 0.75, 0.99, 1 - 1e-4], F32)[:, None].astype(np.float64)
    x = dist.ppf(qs).astype(F32).astype(np.float64)   # (7, P): points where cdf / pdf are checked
    mean, var, cdf, lp, ppf = forward(x, qs, l, s, LOW, HIGH)
    np.testing.assert_allclose(mean[0], dist.mean(), rtol=1e-5)
    np.testing.assert_allclose(var[0], dist.var(), rtol=1e-5)
    c_ref = dist.cdf(x)
    np.testing.assert_array_less(np.abs(cdf - c_ref), 1e-5 * c_ref + 1.2e-7)
    lp_ref = dist.logpdf(x)
    np.testing.assert_array_less(np.abs(lp - lp_ref), 1e-5 * np.maximum(1, np.abs(lp_ref)))
    x_ref = dist.ppf(qs)
    tol = 1e-5 * np.sqrt(dist.var()) + 2 * np.spacing(np.abs(x_ref).astype(F32))
    np.testing.assert_array_less(np.abs(ppf - x_ref), tol)


@given(loc=st.floats(-3, 13), log_scale=st.floats(-6, np.log10(3)),
       low=st.floats(-1, 5), log_width=st.floats(-3, 1.5), q=st.floats(0, 1))
def test_properties(loc, log_scale, low, log_width, q):
    """Variance in [0, width^2 / 4], mean inside, cdf(ppf(q)) = q, all finite."""
    loc, scale, low = F32(loc), F32(10.0**log_scale), F32(low)
    high = F32(low + F32(10.0**log_width))
    if not high > low:
        return
    mean, var, _, _, x = (v.item() for v in forward(0.0, q, loc, scale, low, high))
    assert low <= mean <= high
    assert 0.0 <= var <= (float(high) - float(low)) ** 2 / 4 * (1 + 1e-5)
    assert low <= x <= high
    _, _, cdf, lp, _ = (v.item() for v in forward(x, q, loc, scale, low, high))
    assert np.isfinite(lp)
    # cdf(ppf(q)) = q up to the float32 rounding of x itself.
    dens = np.exp(lp) * float(np.spacing(np.abs(F32(x))) + np.spacing(np.abs(high)))
    assert abs(cdf - F32(q)) <= 2e-5 + 2 * dens


# ---------------------------------------------------------------- sampler


def test_sample_shape_dtype_and_determinism():
    key = jax.random.PRNGKey(3)
    loc, scale = jnp.full((2, 1), 0.5, jnp.float32), jnp.full((3,), 0.2, jnp.float32)
    sample = jax.jit(tn.sample, static_argnums=5)
    x = sample(key, loc, scale, LOW, HIGH, 5)
    assert x.shape == (5, 2, 3) and x.dtype == jnp.float32
    np.testing.assert_array_equal(x, sample(key, loc, scale, LOW, HIGH, 5))
    assert bool(jnp.all((x >= F32(LOW)) & (x <= F32(HIGH))))
    assert not np.allclose(x[0], x[1])


@pytest.mark.parametrize("loc,scale", [(0.5, 0.3), (3.0, 2.0), (0.02, 0.05), (-0.5, 0.4),
                                       (9.9, 3.0), (0.3, 1e-3)])
def test_sampler_ks_vs_scipy(loc, scale):
    loc, scale = float(F32(loc)), float(F32(scale))
    x = draws(jax.random.PRNGKey(7), loc, scale, LOW, HIGH)[:4000]
    dist = stats.truncnorm((LOW - loc) / scale, (HIGH - loc) / scale, loc=loc, scale=scale)
    assert stats.kstest(x, dist.cdf).pvalue > 1e-3


def test_sampler_moments_deep_in_the_tails():
    """jax.random.truncated_normal returns 8.999999 for every draw on [8, 9]; ours matches
    the mpmath moments (sample spread >> float32 resolution in all these cases)."""
    for i, (l, s, lo, hi) in enumerate(DEEP[:5]):
        x = draws(jax.random.PRNGKey(i), l, s, lo, hi)
        ref = mp_reference(F32(l), F32(s), F32(lo), F32(hi))
        sd = np.sqrt(ref["var"])
        assert abs(x.mean() - ref["mean"]) < 5 * sd / np.sqrt(x.size)
        assert abs(x.std() / sd - 1) < 0.03


def _extreme_grid():
    l, s = np.meshgrid(np.linspace(-2, 3, 21), [1e-6, 1e-4, 1e-2, 0.3, 1.0, 3.0], indexing="ij")
    return l.ravel().astype(F32), s.ravel().astype(F32)


def test_sampler_extreme_uniforms_finite_values_and_grads():
    """u = 0 (jax.random.uniform can return it) and u = 1 - 2^-24 must give finite samples
    and finite d sample / d(loc, scale), for loc in and around [low, high], scale 1e-6..3."""
    l, s = _extreme_grid()
    xs = []
    for u in (0.0, 0.5, ONE_MINUS):
        xs.append(forward(0.0, u, l, s, LOW, HIGH)[4])
        g_loc, g_scale = grads(lambda uu, a, b: tn._sample_from_uniform(uu, a, b, LOW, HIGH),
                               np.full_like(l, u), l, s)[1:]
        assert np.all(np.isfinite(g_loc)) and np.all(np.isfinite(g_scale))
    x = np.stack(xs)
    assert np.all(np.isfinite(x)) and np.all((x >= F32(LOW)) & (x <= F32(HIGH)))
    assert np.all(x[0] <= x[1]) and np.all(x[1] <= x[2])


def test_grad_of_expected_sample_finite_at_extremes():
    """d E[sample] / d(loc, scale), E over 16 draws per parameter pair: the mean of the
    pathwise gradients (grad of the sum over pairs = vmap(grad), pairs being independent)."""
    l, s = _extreme_grid()
    u = np.asarray(jax.random.uniform(jax.random.PRNGKey(0), (16, l.size)))
    ll, ss = np.broadcast_to(l, u.shape), np.broadcast_to(s, u.shape)
    _, g_loc, g_scale = grads(lambda uu, a, b: tn._sample_from_uniform(uu, a, b, LOW, HIGH),
                              u.ravel(), ll.ravel(), ss.ravel())
    g_loc, g_scale = g_loc.reshape(u.shape).mean(0), g_scale.reshape(u.shape).mean(0)
    assert np.all(np.isfinite(g_loc)) and np.all(np.isfinite(g_scale))
    # Far inside [low, high] with a tiny scale the truncation does not matter: d E / d loc = 1;
    # deep below low the samples sit on the bound: d E / d loc = scale^2 / (low - loc)^2 ~ 0.
    inside = (l > 0.5) & (l < 3) & (s <= 1e-4)
    np.testing.assert_allclose(g_loc[inside], 1.0, atol=1e-3)
    below = (l < -0.5) & (s <= 1e-2)
    np.testing.assert_allclose(g_loc[below], 0.0, atol=1e-3)


def test_pathwise_gradient_vs_finite_differences_of_scipy_ppf():
    cases = [(0.3, 0.5, 0.8), (0.5, 2.0, 0.1), (-0.4, 0.3, 0.6), (9.0, 1.0, 0.95),
             (2.0, 0.01, 0.3), (-1.0, 1.0, 0.5)]
    l, s, u = (np.array(v, F32) for v in zip(*cases))
    _, g_loc, g_scale = grads(lambda uu, a, b: tn._sample_from_uniform(uu, a, b, LOW, HIGH),
                              u, l, s)
    for i in range(len(cases)):
        lc, sc, uc = float(l[i]), float(s[i]), float(u[i])
        ppf = lambda m, t: stats.truncnorm.ppf(uc, (LOW - m) / t, (HIGH - m) / t, loc=m, scale=t)
        h = 1e-5 * sc
        fd_loc = (ppf(lc + h, sc) - ppf(lc - h, sc)) / (2 * h)
        fd_scale = (ppf(lc, sc + h) - ppf(lc, sc - h)) / (2 * h)
        np.testing.assert_allclose(g_loc[i], fd_loc, rtol=2e-3, atol=1e-4)
        np.testing.assert_allclose(g_scale[i], fd_scale, rtol=2e-3, atol=1e-4)


def _all_moments(a, b, x):
    return (tn.mean(a, b, LOW, HIGH) + 2 * tn.variance(a, b, LOW, HIGH)
            + 3 * tn.log_prob(x, a, b, LOW, HIGH) + 4 * tn.cdf(x, a, b, LOW, HIGH))


def test_moment_and_log_prob_gradients_finite_at_extremes():
    l, s = _extreme_grid()
    for x in (F32(LOW), 0.5, 9.0):
        g_loc, g_scale = grads(_all_moments, l, s, np.full_like(l, x))[:2]
        assert np.all(np.isfinite(g_loc)) and np.all(np.isfinite(g_scale))


def test_moment_gradients_vs_finite_differences():
    l, s = np.array([0.3, -0.5, 4.0, 11.0], F32), np.array([0.5, 0.2, 3.0, 0.5], F32)
    x = np.array([0.5, 0.05, 6.0, 9.8], F32)
    g_loc, g_scale, _ = grads(_all_moments, l, s, x)
    mp.mp.dps = 30

    def ref(m, t, xx):
        r = mp_reference(m, t, LOW, HIGH, xs=[xx])
        return r["mean"] + 2 * r["var"] + 3 * r["logpdf"][0] + 4 * r["cdf"][0]

    for i in range(l.size):
        m, t, xx, h = float(l[i]), float(s[i]), float(x[i]), 1e-4
        fd_loc = (ref(m + h, t, xx) - ref(m - h, t, xx)) / (2 * h)
        fd_scale = (ref(m, t + h, xx) - ref(m, t - h, xx)) / (2 * h)
        np.testing.assert_allclose([g_loc[i], g_scale[i]], [fd_loc, fd_scale], rtol=1e-4,
                                   atol=1e-4)


# ---------------------------------------------------------------- depth_mode (VDN Eq. 8)


def _mode_reference(mu, sigma, dmin, dmax):
    """argmax of the density of D = 1/X on [dmin, dmax], log p_D = log p_X(1/d) - 2 log d,
    by repeated grid refinement in float64 (the log density is unimodal in d)."""
    lo, hi = dmin, dmax
    for _ in range(12):
        d = np.linspace(lo, hi, 401)
        logp = -((1 / d - mu) ** 2) / (2 * sigma**2) - 2 * np.log(d)
        i = int(np.argmax(logp))
        lo, hi = d[max(i - 1, 0)], d[min(i + 1, d.size - 1)]
    return d[i]


_depth_mode = jax.jit(tn.depth_mode)


def test_depth_mode_is_the_argmax_of_the_depth_density():
    dmin, dmax = 0.1, 100.0
    mus = [1e-4, 0.009, 0.01, 0.05, 0.3, 1.0, 5.0, 9.9, -0.5]
    sigmas = [1e-6, 1e-4, 1e-2, 0.3, 1.0, 3.0]
    mu, sigma = (np.array(v, F32).ravel() for v in np.meshgrid(mus, sigmas, indexing="ij"))
    got = np.asarray(_depth_mode(mu, sigma, dmin, dmax), np.float64)
    ref = np.array([_mode_reference(float(m), float(s), dmin, dmax) for m, s in zip(mu, sigma)])
    np.testing.assert_allclose(got, ref, rtol=3e-6)


def test_depth_mode_stable_where_literal_eq8_cancels():
    mu, sigma = np.array([0.5, 2.0, 0.05], F32), np.array([1e-6, 1e-5, 1e-6], F32)
    s2 = sigma**2
    literal = np.clip((np.sqrt(mu**2 + 8 * s2) - mu) / (4 * s2), 0.1, 100.0)  # float32 Eq. 8
    ref = np.array([_mode_reference(float(m), float(s), 0.1, 100.0) for m, s in zip(mu, sigma)])
    assert np.all(np.abs(literal - ref) / ref > 0.1)  # the literal formula fails here ...
    got = np.asarray(_depth_mode(mu, sigma, 0.1, 100.0), np.float64)
    np.testing.assert_allclose(got, ref, rtol=1e-6)  # ... the conjugate form does not


def test_depth_mode_grads_finite():
    mu, sigma = (v.ravel().astype(F32) for v in np.meshgrid([-0.5, 0.0, 1e-4, 0.01, 0.5, 10.0],
                                                             [1e-6, 1e-3, 0.3, 3.0]))
    g = grads(lambda m, t: tn.depth_mode(m, t, 0.1, 100.0), mu, sigma)
    assert all(np.all(np.isfinite(v)) for v in g)


def test_depth_median_is_one_over_the_scipy_disparity_median():
    """The median of D = 1 / X is 1 / the median of X (1 / x decreasing): against scipy's
    truncnorm ppf in float64, for locations inside and outside [1 / dmax, 1 / dmin]."""
    dmin, dmax = 0.1, 10.0
    lo, hi = 1.0 / dmax, 1.0 / dmin
    mus = [0.1, 0.3, 1.0, 4.0, 9.9, -0.5, 12.0]
    sigmas = [1e-4, 1e-2, 0.3, 1.0, 3.0]
    mu, sigma = (np.array(v, F32).ravel() for v in np.meshgrid(mus, sigmas, indexing="ij"))
    got = np.asarray(jax.jit(tn.depth_median, static_argnums=(2, 3))(mu, sigma, dmin, dmax),
                     np.float64)
    m, s = mu.astype(np.float64), sigma.astype(np.float64)
    ref = 1.0 / stats.truncnorm.ppf(0.5, (lo - m) / s, (hi - m) / s, loc=m, scale=s)
    np.testing.assert_allclose(got, ref, rtol=2e-5)
    # a narrow posterior inside the interval: median, mode and 1 / loc agree
    inside = (s < 1e-3) & (m - lo > 10 * s) & (hi - m > 10 * s)
    np.testing.assert_allclose(got[inside], 1.0 / m[inside], rtol=1e-4)
    mode = np.asarray(tn.depth_mode(mu, sigma, dmin, dmax), np.float64)
    np.testing.assert_allclose(mode[inside], got[inside], rtol=1e-4)
    # a wide one: the mode moves toward the camera, the median less so
    wide = (s >= 1.0) & (m > lo) & (m < hi)
    assert np.all(mode[wide] < got[wide])
    at = np.asarray(tn.depth_at_location(mu, sigma, dmin, dmax), np.float64)
    np.testing.assert_allclose(at, 1.0 / np.clip(m, lo, hi), rtol=1e-6)
    assert set(tn.DEPTH_POINT_ESTIMATES) == {"mode", "median", "location"}


def test_ndtri_exp_fallback_for_older_jax():
    """The ndtri_exp used on jax < 0.12 (which lacks it) against mpmath, value and slope."""
    import mpmath

    from jaxdepth.truncnorm import _ndtri_exp_fallback

    ys = np.array([-0.5, -0.7, -2.0, -10.0, -59.0, -61.0, -200.0, -1e3, -1e4], np.float32)
    got = np.asarray(_ndtri_exp_fallback(jnp.asarray(ys)))
    for y, x in zip(ys, got):
        mpmath.mp.dps = 40
        ref = float(mpmath.findroot(lambda t: mpmath.log(mpmath.ncdf(t)) - mpmath.mpf(float(y)),
                                    float(x)))
        assert abs(x - ref) <= 2e-6 * max(1.0, abs(ref)), (y, x, ref)
    g = np.asarray(jax.vmap(jax.grad(_ndtri_exp_fallback))(jnp.asarray(ys)))
    for y, x, slope in zip(ys, got, g):
        # implicit derivative of log Phi(x) = y: dx/dy = Phi(x) / phi(x), in mpmath
        ref = float(mpmath.ncdf(float(x)) / mpmath.npdf(float(x)))
        # float32 exp of an argument of size x^2 / 2 = |y|: relative error ~ |y| * 1e-7
        assert np.isfinite(slope) and abs(slope - ref) <= 1e-3 * ref, (y, slope, ref)
