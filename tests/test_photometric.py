"""jaxdepth.photometric against scipy / numpy formulations, brute-force loops and real data."""
import pathlib
import runpy

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy import ndimage

from jaxdepth import geometry, photometric

_REPO = pathlib.Path(__file__).resolve().parents[1]
_ssim = jax.jit(photometric.ssim)
_reproj = jax.jit(photometric.reprojection_error)


def ssim_scipy(x, y):
    """Float64 SSIM from scipy box filters. scipy's mode 'mirror' (d c b | a b c d | c b a) is
    numpy's / PyTorch ReflectionPad2d's 'reflect'; scipy's own 'reflect' repeats the edge."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    mean = lambda a: ndimage.uniform_filter(a, size=(1, 3, 3, 1), mode="mirror")  # noqa: E731
    mx, my = mean(x), mean(y)
    vx = mean(x * x) - mx**2
    vy = mean(y * y) - my**2
    cxy = mean(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    return (2 * mx * my + c1) * (2 * cxy + c2) / ((mx**2 + my**2 + c1) * (vx + vy + c2))


def reprojection_numpy(pred, target, alpha=0.85):
    s = np.clip((1.0 - ssim_scipy(pred, target)) / 2.0, 0.0, 1.0).mean(-1, keepdims=True)
    l1 = np.abs(np.asarray(pred, np.float64) - target).mean(-1, keepdims=True)
    return alpha * s + (1 - alpha) * l1


def test_padding_convention_is_pytorch_reflection_pad():
    """ReflectionPad2d(1) of [[0,1,2],[3,4,5],[6,7,8]] has first row [4,3,4,5,4] (PyTorch docs);
    jnp 'reflect' gives it, and it equals scipy 'mirror' box means, not scipy 'reflect'."""
    a = np.arange(9.0).reshape(3, 3)
    padded = np.asarray(jnp.pad(jnp.asarray(a), 1, mode="reflect"))
    np.testing.assert_array_equal(padded[0], [4, 3, 4, 5, 4])
    np.testing.assert_array_equal(padded[:, 0], [4, 1, 4, 7, 4])
    box = np.array([[padded[i:i + 3, j:j + 3].mean() for j in range(3)] for i in range(3)])
    np.testing.assert_allclose(ndimage.uniform_filter(a, 3, mode="mirror"), box)
    assert not np.allclose(ndimage.uniform_filter(a, 3, mode="reflect"), box)


def test_ssim_of_identical_images_is_one():
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.uniform(size=(2, 5, 7, 3)), jnp.float32)
    np.testing.assert_allclose(_ssim(x, x), 1.0, atol=1e-6)
    np.testing.assert_allclose(_ssim(jnp.zeros((1, 2, 2, 1)), jnp.zeros((1, 2, 2, 1))), 1.0)


@pytest.mark.parametrize("shape", [(2, 5, 7, 3), (1, 2, 3, 1)])
def test_ssim_matches_scipy_formulation(shape):
    rng = np.random.default_rng(1)
    x = rng.uniform(size=shape).astype(np.float32)
    y = np.clip(x + rng.normal(scale=0.2, size=shape), 0, 1).astype(np.float32)
    np.testing.assert_allclose(_ssim(jnp.asarray(x), jnp.asarray(y)), ssim_scipy(x, y),
                               atol=2e-5)
    np.testing.assert_allclose(_ssim(jnp.asarray(y), jnp.asarray(x)), ssim_scipy(x, y),
                               atol=2e-5)


def test_ssim_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="ssim"):
        photometric.ssim(jnp.ones((1, 4, 4, 3)), jnp.ones((1, 4, 5, 3)))


@pytest.mark.parametrize("alpha", [0.85, 0.0, 1.0])
def test_reprojection_error_matches_numpy(alpha):
    rng = np.random.default_rng(2)
    pred = rng.uniform(size=(2, 5, 7, 3)).astype(np.float32)
    target = rng.uniform(size=(2, 5, 7, 3)).astype(np.float32)
    out = photometric.reprojection_error(jnp.asarray(pred), jnp.asarray(target), alpha)
    assert out.shape == (2, 5, 7, 1)
    np.testing.assert_allclose(out, reprojection_numpy(pred, target, alpha), atol=2e-5)


def _brute_min(reproj, identity):
    b, h, w, s = reproj.shape
    out = np.zeros((b, h, w, 1))
    mask = np.zeros((b, h, w, 1))
    for i in range(b):
        for y in range(h):
            for x in range(w):
                best, best_is_reproj = np.inf, False
                for v in (identity[i, y, x] if identity is not None else []):
                    if v < best:
                        best, best_is_reproj = v, False
                for v in reproj[i, y, x]:
                    if v < best:
                        best, best_is_reproj = v, True
                out[i, y, x, 0], mask[i, y, x, 0] = best, best_is_reproj
    return out, mask


def test_min_reprojection_matches_brute_force():
    rng = np.random.default_rng(3)
    reproj = rng.uniform(size=(2, 4, 5, 2)).astype(np.float32)
    ident = rng.uniform(size=(2, 4, 5, 2)).astype(np.float32)
    key = jax.random.PRNGKey(7)
    noisy = ident + 1e-5 * np.asarray(jax.random.normal(key, ident.shape, jnp.float32))
    ref, ref_mask = _brute_min(reproj, noisy)
    out, mask = photometric.min_reprojection(jnp.asarray(reproj), jnp.asarray(ident), key=key)
    np.testing.assert_allclose(out, ref, atol=1e-7)
    np.testing.assert_array_equal(mask, ref_mask)
    assert mask.dtype == jnp.float32 and 0 < float(mask.mean()) < 1
    # Without a key: deterministic, no noise.
    ref, ref_mask = _brute_min(reproj, ident)
    out, mask = photometric.min_reprojection(jnp.asarray(reproj), jnp.asarray(ident))
    np.testing.assert_allclose(out, ref, atol=0)
    np.testing.assert_array_equal(mask, ref_mask)
    # Without identity terms: plain minimum, mask of ones.
    ref, _ = _brute_min(reproj, None)
    out, mask = photometric.min_reprojection(jnp.asarray(reproj))
    np.testing.assert_allclose(out, ref, atol=0)
    np.testing.assert_array_equal(mask, 1.0)


def test_automask_semantics_and_gradient():
    """A static pixel (identity error below reprojection) is masked; its loss has no gradient
    w.r.t. the reprojection errors, and the mean runs over all pixels."""
    reproj = jnp.asarray([[[[0.3, 0.5], [0.2, 0.1]]]])  # (1, 1, 2, 2)
    ident = jnp.asarray([[[[0.1, 0.4], [0.6, 0.7]]]])
    per_pixel, mask = photometric.min_reprojection(reproj, ident)
    np.testing.assert_allclose(per_pixel[0, 0, :, 0], [0.1, 0.1])
    np.testing.assert_array_equal(mask[0, 0, :, 0], [0.0, 1.0])
    g = jax.grad(lambda r: jnp.mean(photometric.min_reprojection(r, ident)[0]))(reproj)
    np.testing.assert_allclose(g[0, 0], [[0.0, 0.0], [0.0, 0.5]])
    tie, tie_mask = photometric.min_reprojection(ident, ident)
    np.testing.assert_array_equal(tie_mask, 0.0)  # exact ties go to the identity term


def test_normalize_disparity_and_smoothness_match_loops():
    rng = np.random.default_rng(4)
    disp = rng.uniform(0.01, 1.0, size=(2, 4, 5, 1))
    img = rng.uniform(size=(2, 4, 5, 3))
    norm = np.asarray(photometric.normalize_disparity(jnp.asarray(disp, jnp.float32)))
    for b in range(2):
        np.testing.assert_allclose(norm[b], disp[b] / (disp[b].mean() + 1e-7), rtol=1e-5)
    sx, nx, sy, ny = 0.0, 0, 0.0, 0
    for b in range(2):
        for y in range(4):
            for x in range(5):
                if x + 1 < 5:
                    edge = np.mean(np.abs(img[b, y, x + 1] - img[b, y, x]))
                    sx += abs(disp[b, y, x + 1, 0] - disp[b, y, x, 0]) * np.exp(-edge)
                    nx += 1
                if y + 1 < 4:
                    edge = np.mean(np.abs(img[b, y + 1, x] - img[b, y, x]))
                    sy += abs(disp[b, y + 1, x, 0] - disp[b, y, x, 0]) * np.exp(-edge)
                    ny += 1
    out = photometric.smoothness(jnp.asarray(disp, jnp.float32), jnp.asarray(img, jnp.float32))
    assert out.shape == ()
    np.testing.assert_allclose(out, sx / nx + sy / ny, rtol=1e-5)
    with pytest.raises(ValueError, match="smoothness"):
        photometric.smoothness(jnp.ones((1, 4, 4, 1)), jnp.ones((1, 4, 5, 3)))


_loss_grad = jax.jit(jax.grad(lambda p, t, d: jnp.mean(photometric.reprojection_error(p, t))
                              + photometric.smoothness(photometric.normalize_disparity(d), t),
                              argnums=(0, 1, 2)))


@given(seed=st.integers(0, 2**31 - 1), kind=st.sampled_from(["random", "equal", "constant"]))
def test_photometric_property_finite_and_bounded(seed, kind):
    rng = np.random.default_rng(seed)
    t = rng.uniform(size=(1, 4, 5, 3))
    p = {"random": rng.uniform(size=t.shape), "equal": t, "constant": np.full(t.shape, 0.5)}[kind]
    p, t = jnp.asarray(p, jnp.float32), jnp.asarray(t, jnp.float32)
    if kind == "constant":
        t = jnp.zeros_like(t)
    d = jnp.asarray(rng.uniform(0.0, 1.0, (1, 4, 5, 1)), jnp.float32)
    s = np.asarray(_ssim(p, t))
    assert np.all(np.isfinite(s)) and np.all(np.abs(s) <= 1.0 + 1e-5)
    e = np.asarray(_reproj(p, t))
    assert np.all((e >= 0.0) & (e <= 1.0))
    assert all(np.all(np.isfinite(g)) for g in _loss_grad(p, t, d))


# ---------------------------------------------------------------- real data


def test_motorcycle_true_disparity_beats_wrong_ones():
    """Middlebury motorcycle pair: right -> left warp through geometry.warp with depth = f b / d
    and an x-translation by -b; checked first against per-row np.interp, then the photometric
    error of the true disparity against a constant and a shifted one."""
    from skimage import data, transform

    f = 8
    left, right, disp = data.stereo_motorcycle()
    h, w = (disp.shape[0] // f) * f, (disp.shape[1] // f) * f
    left = transform.downscale_local_mean(left[:h, :w] / 255.0, (f, f, 1)).astype(np.float32)
    right = transform.downscale_local_mean(right[:h, :w] / 255.0, (f, f, 1)).astype(np.float32)
    disp = transform.downscale_local_mean(np.where(np.isfinite(disp[:h, :w]), disp[:h, :w],
                                                   np.nan), (f, f)) / f
    known = np.isfinite(disp)
    true = np.where(known, disp, np.median(disp[known])).astype(np.float32)
    focal, baseline = 994.978 / f, 0.193
    K = np.array([[[focal, 0, 311.193 / f], [0, focal, 254.877 / f], [0, 0, 1]]], np.float32)
    T = geometry.pose_to_matrix(jnp.zeros((1, 3)), jnp.asarray([[-baseline, 0.0, 0.0]]))

    def warp_with(d):
        depth = jnp.asarray(focal * baseline / d, jnp.float32)[None, ..., None]
        return jax.jit(geometry.warp)(jnp.asarray(right)[None], depth, jnp.asarray(K), T)

    warped, valid = warp_with(true)
    xs = np.arange(true.shape[1])
    ref = np.stack([np.stack([np.interp(xs - true[y], xs, right[y, :, c]) for c in range(3)], -1)
                    for y in range(true.shape[0])])
    np.testing.assert_allclose(warped[0], ref, atol=1e-3)

    errors = {}
    for name, d in {"true": true, "constant": np.full_like(true, np.median(true)),
                    "shifted": true + 1.5}.items():
        warped, valid = warp_with(d)
        m = np.asarray(valid[0, ..., 0]) * known
        e = np.asarray(_reproj(warped, jnp.asarray(left)[None]))[0, ..., 0]
        errors[name] = (e * m).sum() / m.sum()
    assert errors["true"] < 0.7 * errors["constant"], errors
    assert errors["true"] < 0.7 * errors["shifted"], errors


def test_demo_entry_point(capsys):
    """bin/demo_core.py's main, in-process (a subprocess would pay jax start-up and compiles
    again): it prints the three errors, true clearly lowest."""
    module = runpy.run_path(str(_REPO / "bin" / "demo_core.py"), run_name="demo_core")
    flags_ = module["flags"].FLAGS
    flags_(["demo_core", "--downsample=8", "--shift=1.5"])
    try:
        module["main"]([])
    finally:
        flags_.unparse_flags()
    out = capsys.readouterr().out
    values = {line.split()[0]: float(line.split()[-1]) for line in out.splitlines()
              if "disparity:" in line}
    assert set(values) == {"true", "constant", "shifted"}, out
    assert values["true"] < 0.7 * min(values["constant"], values["shifted"]), out
