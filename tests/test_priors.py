"""jaxdepth.priors against scipy log densities, a brute-force mixture loop and float64
numerical integration of KL(q || p) on a 1-D grid."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.special import logsumexp

from jaxdepth import priors, truncnorm

F32 = np.float32
LOW, HIGH = float(F32(0.01)), 10.0  # float32-representable, so references see jax's bounds


def tn64(loc, scale):
    """scipy's float64 truncated normal on [LOW, HIGH]."""
    loc, scale = np.asarray(loc, np.float64), np.asarray(scale, np.float64)
    return stats.truncnorm((LOW - loc) / scale, (HIGH - loc) / scale, loc=loc, scale=scale)


def test_fixed_prior_matches_scipy():
    x = np.array([LOW, 0.02, 0.5, 3.0, 9.99, HIGH], F32)
    ref = tn64(0.5, 2.0).logpdf(x.astype(np.float64))
    np.testing.assert_allclose(priors.fixed_prior_log_prob(x, LOW, HIGH), ref, rtol=2e-6)
    prior = priors.fixed_prior(LOW, HIGH)
    np.testing.assert_allclose(prior.log_prob(x), ref, rtol=2e-6)
    assert float(prior.loc) == 0.5 and float(prior.scale) == 2.0
    outside = priors.fixed_prior_log_prob(np.array([0.0, 10.5], F32), LOW, HIGH)
    assert np.all(np.isneginf(outside))


def test_vamp_prior_matches_brute_force_loop():
    rng = np.random.default_rng(0)
    k, s, b, h, w = 4, 3, 2, 2, 3
    p_loc = rng.uniform(LOW, 3.0, (k, h, w, 1)).astype(F32)
    p_scale = np.exp(rng.uniform(np.log(1e-3), np.log(3.0), (k, h, w, 1))).astype(F32)
    x = rng.uniform(LOW, 4.0, (s, b, h, w, 1)).astype(F32)
    got = np.asarray(jax.jit(priors.vamp_prior_log_prob)(x, p_loc, p_scale, LOW, HIGH))
    assert got.shape == x.shape
    ref = np.empty(x.shape)
    for idx in np.ndindex(*x.shape):  # each pixel's own mixture of the K pseudo-posteriors
        _, _, i, j, c = idx
        comps = [tn64(p_loc[kk, i, j, c], p_scale[kk, i, j, c]).logpdf(float(x[idx]))
                 for kk in range(k)]
        ref[idx] = logsumexp(comps) - np.log(k)
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)


def test_vamp_prior_single_component_is_that_truncnorm():
    x = np.linspace(0.05, 5.0, 6, dtype=F32).reshape(1, 1, 2, 3, 1)
    loc, scale = np.full((1, 2, 3, 1), 0.7, F32), np.full((1, 2, 3, 1), 0.4, F32)
    np.testing.assert_allclose(priors.vamp_prior_log_prob(x, loc, scale, LOW, HIGH),
                               truncnorm.log_prob(x, loc[0], scale[0], LOW, HIGH), rtol=1e-6)


def test_vamp_prior_rejects_bad_shapes():
    loc = np.ones((3, 2, 2, 1), F32)
    with pytest.raises(ValueError, match="pseudo_scale"):
        priors.vamp_prior_log_prob(np.ones((2, 2, 1), F32), loc, loc[:2], LOW, HIGH)
    with pytest.raises(ValueError, match="fewer axes"):
        priors.vamp_prior_log_prob(np.ones((2, 1), F32), loc, loc, LOW, HIGH)


def _kl_grid(q_loc, q_scale, log_p):
    """KL(q || p) = int q log(q / p) by float64 trapezoids on a grid that resolves q."""
    sd = tn64(q_loc, q_scale).std()
    lo = max(LOW, tn64(q_loc, q_scale).ppf(1e-12) - sd)
    hi = min(HIGH, tn64(q_loc, q_scale).ppf(1 - 1e-12) + sd)
    x = np.linspace(lo, hi, 200001)
    log_q = tn64(q_loc, q_scale).logpdf(x)
    return np.trapezoid(np.exp(log_q) * (log_q - log_p(x)), x)


# (q_loc, q_scale) per pixel: wide, narrow, against the lower bound, above the interval.
Q_PARAMS = np.array([[0.5, 0.3], [2.0, 0.05], [0.02, 0.01], [3.0, 2.0], [11.0, 1.0]], F32)
# Three pseudo-posteriors per pixel for the VampPrior.
PSEUDO_LOC = np.array([[0.3, 1.0, 4.0], [1.5, 2.5, 0.2], [0.05, 0.5, 8.0], [0.01, 6.0, 2.0],
                       [9.0, 9.9, 5.0]], F32).T[..., None]           # (K=3, P=5, 1)
PSEUDO_SCALE = np.array([[0.2, 1.0, 2.0], [0.3, 0.1, 0.5], [0.02, 0.4, 3.0], [0.5, 1.0, 0.05],
                         [1.0, 0.3, 2.0]], F32).T[..., None]


def _vamp64(p):
    def log_p(x):
        comps = [tn64(PSEUDO_LOC[k, p, 0], PSEUDO_SCALE[k, p, 0]).logpdf(x) for k in range(3)]
        return logsumexp(comps, axis=0) - np.log(3)
    return log_p


@pytest.mark.parametrize("prior", ["fixed", "vamp"])
def test_kl_monte_carlo_matches_numerical_integration(prior):
    q_loc, q_scale = Q_PARAMS[:, :1], Q_PARAMS[:, 1:]          # (P=5, 1)
    if prior == "fixed":
        log_p_fn = priors.fixed_prior(LOW, HIGH).log_prob
        refs = [_kl_grid(l, s, tn64(0.5, 2.0).logpdf) for l, s in Q_PARAMS]
    else:
        log_p_fn = functools.partial(priors.vamp_prior_log_prob, pseudo_loc=PSEUDO_LOC,
                                     pseudo_scale=PSEUDO_SCALE, low=LOW, high=HIGH)
        refs = [_kl_grid(l, s, _vamp64(p)) for p, (l, s) in enumerate(Q_PARAMS)]

    @jax.jit
    def estimate(key):
        samples = truncnorm.sample(key, q_loc, q_scale, LOW, HIGH, 40000)   # (S, P, 1)
        per_sample = (truncnorm.log_prob(samples, q_loc, q_scale, LOW, HIGH)
                      - log_p_fn(samples))
        kl = priors.kl_monte_carlo(samples, q_loc, q_scale, LOW, HIGH, log_p_fn)
        return kl, per_sample.std(0) / np.sqrt(samples.shape[0])

    kl, stderr = (np.asarray(v, np.float64) for v in estimate(jax.random.PRNGKey(1)))
    refs = np.array(refs)
    assert np.all(refs >= 0)
    # Unbiased and converging: within 4 standard errors (shrinking as 1/sqrt(S)) of the
    # integral, and the error bar itself is small against the KL.
    np.testing.assert_array_less(np.abs(kl[:, 0] - refs), 4 * stderr[:, 0] + 1e-4)
    np.testing.assert_array_less(stderr[:, 0], 0.01 * refs + 2e-3)


def test_kl_gradients_finite_at_extremes():
    """d KL / d(q and pseudo parameters) with reparametrised samples, incl. scale 1e-6 and 3
    and locations on and outside the bounds."""
    q_loc = jnp.array([LOW, 0.5, 9.99, -1.0, 12.0, 0.3], jnp.float32)[:, None]
    q_scale = jnp.array([1e-6, 3.0, 1e-3, 0.5, 1e-6, 1e-2], jnp.float32)[:, None]
    p_loc = jnp.array([[LOW, 5.0, 0.3, 9.99, 0.1, 2.0], [10.0, 0.01, 1.0, 0.5, 3.0, 0.02]],
                      jnp.float32)[..., None]
    p_scale = jnp.array([[1e-6, 3.0, 0.1, 1e-3, 1.0, 1e-6], [2.0, 1e-4, 0.5, 3.0, 1e-6, 0.1]],
                        jnp.float32)[..., None]

    def loss(q_loc, q_scale, p_loc, p_scale):
        samples = truncnorm.sample(jax.random.PRNGKey(0), q_loc, q_scale, LOW, HIGH, 10)
        fixed = priors.kl_monte_carlo(samples, q_loc, q_scale, LOW, HIGH,
                                      priors.fixed_prior(LOW, HIGH).log_prob)
        vamp = priors.kl_monte_carlo(
            samples, q_loc, q_scale, LOW, HIGH,
            lambda x: priors.vamp_prior_log_prob(x, p_loc, p_scale, LOW, HIGH))
        return jnp.sum(fixed) + jnp.sum(vamp)

    value, g = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2, 3)))(q_loc, q_scale, p_loc,
                                                                      p_scale)
    assert np.isfinite(float(value))
    assert all(np.all(np.isfinite(np.asarray(v))) for v in g)
    assert float(jnp.abs(g[2]).sum()) > 0  # the pseudo-posteriors receive gradient


def test_kl_rejects_missing_sample_axis():
    with pytest.raises(ValueError, match="sample axis"):
        priors.kl_monte_carlo(jnp.float32(0.5), 0.5, 0.1, LOW, HIGH,
                              priors.fixed_prior(LOW, HIGH).log_prob)
