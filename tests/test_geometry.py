"""jaxdepth.geometry against analytic cases, scipy, finite differences and property tests."""
import contextlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy import ndimage
from scipy.spatial.transform import Rotation

from jaxdepth import geometry


@contextlib.contextmanager
def float64():
    """Local float64 mode (jax.enable_x64 on current jax; the older experimental spelling)."""
    enable = getattr(jax, "enable_x64", None)
    if enable is None:
        from jax.experimental import enable_x64 as enable  # noqa: PLC0415
    with enable(True):
        yield


def make_K(b, fx=50.0, fy=45.0, cx=3.7, cy=2.4, skew=0.0, dtype=np.float32):
    K = np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype)
    return np.broadcast_to(K, (b, 3, 3)).copy()


_warp = jax.jit(geometry.warp)  # one compilation per shape instead of one per primitive


def translation_pose(t, b=1):
    return geometry.pose_to_matrix(jnp.zeros((b, 3)), jnp.tile(jnp.asarray([t], jnp.float32),
                                                               (b, 1)))


# ---------------------------------------------------------------- disp_to_depth, poses


def test_disp_to_depth_range_and_formula():
    sig = jnp.array([0.0, 0.25, 1.0])
    disp, depth = geometry.disp_to_depth(sig, 0.1, 100.0)
    expected = 0.01 + (10.0 - 0.01) * np.array([0.0, 0.25, 1.0])
    np.testing.assert_allclose(disp, expected, rtol=1e-6)
    np.testing.assert_allclose(depth, [100.0, 1.0 / expected[1], 0.1], rtol=1e-6)


@pytest.mark.parametrize("scale", [0.0, 1e-9, 1e-4, 9.9e-3, 1.01e-2, 0.3, 2.0, 3.1])
def test_rodrigues_matches_scipy(scale):
    rng = np.random.default_rng(0)
    v = rng.normal(size=(4, 3))
    v = scale * v / np.linalg.norm(v, axis=-1, keepdims=True)
    t = rng.normal(size=(4, 3))
    m = np.asarray(geometry.pose_to_matrix(jnp.asarray(v, jnp.float32),
                                           jnp.asarray(t, jnp.float32)))
    np.testing.assert_allclose(m[:, :3, :3], Rotation.from_rotvec(v).as_matrix(), atol=2e-6)
    np.testing.assert_allclose(m[:, :3, 3], t, atol=1e-6)
    np.testing.assert_array_equal(m[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (4, 1)))


def test_pose_inverse_and_orthonormal():
    rng = np.random.default_rng(1)
    v = jnp.asarray(rng.normal(size=(6, 3)), jnp.float32)
    t = jnp.asarray(rng.normal(size=(6, 3)), jnp.float32)
    fwd = geometry.pose_to_matrix(v, t)
    inv = geometry.pose_to_matrix(v, t, invert=True)
    eye = np.broadcast_to(np.eye(4), (6, 4, 4))
    np.testing.assert_allclose(inv @ fwd, eye, atol=1e-5)
    np.testing.assert_allclose(fwd @ inv, eye, atol=1e-5)
    rot = np.asarray(fwd[:, :3, :3], np.float64)
    np.testing.assert_allclose(rot @ np.swapaxes(rot, 1, 2), eye[:, :3, :3], atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-6)
    # Independent inverse: numpy's general matrix inverse.
    np.testing.assert_allclose(inv, np.linalg.inv(np.asarray(fwd, np.float64)), atol=1e-5)


def test_pose_gradient_finite_and_exact_at_zero():
    """dR/dv_k at v = 0 is the generator [e_k]_x; vmap(grad) must be finite there."""
    zeros = jnp.zeros((2, 3))

    def entry(v, i, j):
        return geometry.pose_to_matrix(v[None], jnp.zeros((1, 3)))[0, i, j]

    grads = jax.jit(jax.vmap(jax.grad(entry), in_axes=(0, None, None)), static_argnums=(1, 2))(
        zeros, 0, 1)
    assert np.all(np.isfinite(grads))
    jac = jax.jit(jax.jacfwd(lambda v: geometry.pose_to_matrix(v, jnp.zeros((1, 3)))))(zeros[:1])
    jac = np.asarray(jac)[0, :3, :3, 0, :]  # (3, 3, k)
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1.0
        np.testing.assert_allclose(jac[..., k], np.cross(np.eye(3), e), atol=1e-7)
    jrev = jax.jit(jax.jacrev(lambda v: geometry.pose_to_matrix(v, zeros, invert=True)))(zeros)
    assert np.all(np.isfinite(np.asarray(jrev)))


_rotation_jacobian = jax.jit(jax.jacfwd(
    lambda a: geometry.pose_to_matrix(a, jnp.zeros_like(a))[0, :3, :3]))


@pytest.mark.parametrize("scale", [1e-3, 9.9e-3, 1.01e-2, 0.7, 2.5])
def test_pose_jacobian_matches_scipy_finite_differences(scale):
    """float64 Jacobian of R(v) vs central differences of scipy's from_rotvec, on both sides
    of the small-angle series switch."""
    rng = np.random.default_rng(2)
    v = rng.normal(size=3)
    v = scale * v / np.linalg.norm(v)
    h = 1e-6
    fd = np.stack([(Rotation.from_rotvec(v + h * e).as_matrix()
                    - Rotation.from_rotvec(v - h * e).as_matrix()) / (2 * h) for e in np.eye(3)],
                  axis=-1)
    with float64():
        jac = np.asarray(_rotation_jacobian(jnp.asarray(v[None])))[:, :, 0, :]
    np.testing.assert_allclose(jac, fd, atol=1e-8)


def test_pose_rejects_bad_shapes():
    with pytest.raises(ValueError, match="axisangle"):
        geometry.pose_to_matrix(jnp.zeros((3,)), jnp.zeros((3,)))
    with pytest.raises(ValueError, match="translation"):
        geometry.pose_to_matrix(jnp.zeros((2, 3)), jnp.zeros((1, 3)))


# ---------------------------------------------------------------- intrinsics, projection


def test_invert_K_matches_numpy():
    K = make_K(2, skew=0.7, dtype=np.float64)
    K[1] *= 1.0
    K[:, 2, 2] = [1.0, 2.0]
    np.testing.assert_allclose(geometry.invert_K(jnp.asarray(K, jnp.float32)), np.linalg.inv(K),
                               rtol=1e-6, atol=1e-7)


def test_pixel_grid():
    g = np.asarray(geometry.pixel_grid(2, 3))
    assert g.shape == (2, 3, 2)
    np.testing.assert_array_equal(g[..., 0], [[0, 1, 2], [0, 1, 2]])
    np.testing.assert_array_equal(g[..., 1], [[0, 0, 0], [1, 1, 1]])


def test_backproject_then_project_identity_returns_grid():
    rng = np.random.default_rng(3)
    depth = jnp.asarray(rng.uniform(0.1, 100.0, (2, 5, 7, 1)), jnp.float32)
    K = jnp.asarray(make_K(2, skew=0.3))
    pts = geometry.backproject(depth, geometry.invert_K(K))
    np.testing.assert_allclose(pts[..., 2:], depth, rtol=1e-6)
    coords, z = geometry.project(pts, K, jnp.broadcast_to(jnp.eye(4), (2, 4, 4)))
    np.testing.assert_allclose(coords, np.broadcast_to(geometry.pixel_grid(5, 7), coords.shape),
                               atol=2e-4)
    np.testing.assert_allclose(z, depth, rtol=1e-6)


def test_project_analytic_point_and_zero_depth_guard():
    K = jnp.asarray(make_K(1))
    T = translation_pose([1.0, -2.0, 3.0])
    pts = jnp.asarray([[[[2.0, 1.0, 1.0], [1.0, 1.0, -3.0]]]])  # (1, 1, 2, 3)
    coords, z = jax.jit(geometry.project)(pts, K, T)
    # First point moves to (3, -1, 4): x = 50 * 3/4 + 3.7, y = 45 * -1/4 + 2.4.
    np.testing.assert_allclose(coords[0, 0, 0], [50 * 0.75 + 3.7, -45 * 0.25 + 2.4], rtol=1e-6)
    np.testing.assert_allclose(z[0, 0, 0], [4.0])
    # Second lands on the camera plane (z = 0): finite, huge coordinates, positive sign.
    assert z[0, 0, 1, 0] == 0.0
    assert np.all(np.isfinite(coords)) and coords[0, 0, 1, 0] > 1e6
    g = jax.jit(jax.grad(lambda p: jnp.sum(geometry.project(p, K, T)[0])))(pts)
    assert np.all(np.isfinite(g))


# ---------------------------------------------------------------- sampling


def test_bilinear_sample_matches_scipy_map_coordinates():
    rng = np.random.default_rng(4)
    img = rng.uniform(size=(2, 6, 8, 3)).astype(np.float32)
    coords = rng.uniform(-3.0, 11.0, size=(2, 5, 4, 2)).astype(np.float32)
    coords[0, 0, :, 0] = [0.0, 7.0, 3.0, 7.5]  # exact integers and the right border
    out = np.asarray(geometry.bilinear_sample(jnp.asarray(img), jnp.asarray(coords)))
    ref = np.empty_like(out)
    for b in range(2):
        for c in range(3):
            ref[b, ..., c] = ndimage.map_coordinates(
                img[b, ..., c].astype(np.float64), [coords[b, ..., 1], coords[b, ..., 0]],
                order=1, mode="nearest")
    np.testing.assert_allclose(out, ref, atol=1e-6)


def test_bilinear_sample_coordinate_gradient_matches_finite_differences():
    rng = np.random.default_rng(5)
    with float64():
        img = jnp.asarray(rng.uniform(size=(1, 5, 6, 2)))
        coords = jnp.asarray(rng.uniform(0.2, 4.0, size=(1, 3, 3, 2)))
        w = jnp.asarray(rng.normal(size=(1, 3, 3, 2)))
        f = jax.jit(lambda c: jnp.sum(w * geometry.bilinear_sample(img, c)))
        g = np.asarray(jax.grad(f)(coords))
        fd = np.zeros_like(g)
        h = 1e-6
        for idx in np.ndindex(coords.shape):
            e = np.zeros(coords.shape)
            e[idx] = h
            fd[idx] = (f(coords + e) - f(coords - e)) / (2 * h)
    np.testing.assert_allclose(g, fd, atol=1e-7)


# ---------------------------------------------------------------- warp


def test_identity_pose_warps_image_onto_itself():
    rng = np.random.default_rng(6)
    src = jnp.asarray(rng.uniform(size=(2, 6, 9, 3)), jnp.float32)
    depth = jnp.asarray(rng.uniform(0.1, 100.0, (2, 6, 9, 1)), jnp.float32)
    K = jnp.asarray(make_K(2, skew=0.2))
    warped, valid = _warp(src, depth, K, geometry.pose_to_matrix(jnp.zeros((2, 3)),
                                                                         jnp.zeros((2, 3))))
    np.testing.assert_allclose(warped, src, atol=1e-4)
    np.testing.assert_array_equal(valid, 1.0)


def test_x_translation_shifts_by_f_t_over_depth_integer():
    """Constant depth 4, f = 50, t = 0.16: every pixel samples the source 2 columns right."""
    rng = np.random.default_rng(7)
    src = rng.uniform(size=(1, 5, 10, 3)).astype(np.float32)
    depth = jnp.full((1, 5, 10, 1), 4.0)
    warped, valid = _warp(jnp.asarray(src), depth, jnp.asarray(make_K(1)),
                                  translation_pose([0.16, 0.0, 0.0]))
    rolled = np.roll(src, -2, axis=2)
    np.testing.assert_allclose(np.asarray(warped)[:, :, :8], rolled[:, :, :8], atol=1e-4)
    np.testing.assert_allclose(np.asarray(warped)[:, :, 8:], src[:, :, 9:10].repeat(2, 2),
                               atol=1e-4)  # border padding beyond the right edge
    np.testing.assert_array_equal(valid[0, :, :8, 0], 1.0)
    np.testing.assert_array_equal(valid[0, :, 8:, 0], 0.0)


def test_translation_shift_per_pixel_matches_analytic_sampling():
    """Random depth, x- and y-translation: source pixel = (x + fx tx / d, y + fy ty / d)."""
    rng = np.random.default_rng(8)
    src = rng.uniform(size=(1, 7, 9, 2))
    depth = rng.uniform(2.0, 30.0, size=(1, 7, 9, 1))
    t = np.array([0.07, -0.05, 0.0])
    K = make_K(1)
    warped, valid = _warp(jnp.asarray(src, jnp.float32), jnp.asarray(depth, jnp.float32),
                                  jnp.asarray(K), translation_pose(t))
    ys, xs = np.mgrid[0:7, 0:9].astype(np.float64)
    xsrc = xs + K[0, 0, 0] * t[0] / depth[0, ..., 0]
    ysrc = ys + K[0, 1, 1] * t[1] / depth[0, ..., 0]
    for c in range(2):
        ref = ndimage.map_coordinates(src[0, ..., c], [ysrc, xsrc], order=1, mode="nearest")
        np.testing.assert_allclose(np.asarray(warped)[0, ..., c], ref, atol=2e-5)
    inside = (xsrc >= -0.5) & (xsrc <= 8.5) & (ysrc >= -0.5) & (ysrc <= 6.5)
    np.testing.assert_array_equal(np.asarray(valid)[0, ..., 0], inside.astype(np.float32))


def test_warp_marks_points_behind_the_source_invalid():
    depth = jnp.full((1, 3, 4, 1), 1.0)
    K = jnp.asarray(make_K(1, fx=2.0, fy=2.0, cx=1.5, cy=1.0))
    _, valid = _warp(jnp.ones((1, 3, 4, 3)), depth, K, translation_pose([0.0, 0.0, -2.0]))
    np.testing.assert_array_equal(valid, 0.0)


def test_warp_gradient_matches_finite_differences_float64():
    """d(loss)/d(depth, axisangle, translation) through pose_to_matrix vs central differences,
    at sample points checked to be non-integer and inside the image."""
    rng = np.random.default_rng(0)
    b, h, w = 1, 5, 6
    n_depth = b * h * w
    with float64():
        K = jnp.asarray(make_K(b, fx=6.0, fy=5.5, cx=2.6, cy=2.1, dtype=np.float64))
        src = jnp.asarray(rng.uniform(size=(b, h, w, 3)))
        depth = rng.uniform(3.0, 6.0, n_depth)
        theta = jnp.asarray(np.concatenate([depth, [0.02, -0.03, 0.01], [0.3, 0.2, -0.05]]))

        def unpack(th):  # flat (n_depth + 6,) -> depth, axisangle, translation
            return (th[:n_depth].reshape(b, h, w, 1), th[n_depth:n_depth + 3][None],
                    th[n_depth + 3:][None])

        d, aa, tr = unpack(theta)
        pts = geometry.backproject(d, geometry.invert_K(K))
        coords = np.asarray(geometry.project(pts, K, geometry.pose_to_matrix(aa, tr))[0])
        frac = np.abs(coords - np.round(coords))
        assert frac.min() > 1e-3, "test set-up: a sample point is too close to an integer"
        # Only pixels sampling strictly inside the image count (no clamp kink).
        inside = ((coords[..., 0] > 1e-2) & (coords[..., 0] < w - 1 - 1e-2)
                  & (coords[..., 1] > 1e-2) & (coords[..., 1] < h - 1 - 1e-2))
        assert inside.mean() > 0.6
        wts = jnp.asarray(rng.normal(size=(b, h, w, 3)) * inside[..., None])

        def loss(th):
            d, a, t = unpack(th)
            warped, _ = geometry.warp(src, d, K, geometry.pose_to_matrix(a, t))
            return jnp.sum(wts * warped)

        grad = np.asarray(jax.jit(jax.grad(loss))(theta))
        eps = 1e-6
        steps = eps * jnp.eye(theta.size)
        batched = jax.jit(jax.vmap(loss))
        fd = np.asarray((batched(theta + steps) - batched(theta - steps)) / (2 * eps))
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-8)
    for part in (slice(0, n_depth), slice(n_depth, n_depth + 3), slice(n_depth + 3, None)):
        assert np.abs(fd[part]).max() > 1e-3  # every block is checked on non-zero values


def test_warp_under_vmap_matches_loop():
    """A leading sample axis (VDN's posterior samples) through vmap equals a loop."""
    rng = np.random.default_rng(10)
    src = jnp.asarray(rng.uniform(size=(2, 4, 5, 3)), jnp.float32)
    depths = jnp.asarray(rng.uniform(1.0, 10.0, (3, 2, 4, 5, 1)), jnp.float32)
    K = jnp.asarray(make_K(2, fx=4.0, fy=4.0, cx=2.0, cy=1.5))
    T = geometry.pose_to_matrix(jnp.asarray([[0.05, 0.1, -0.02], [0.0, 0.0, 0.0]]),
                                jnp.asarray([[0.3, -0.1, 0.05], [0.5, 0.0, 0.0]]))
    batched = jax.jit(jax.vmap(geometry.warp, in_axes=(None, 0, None, None)))(src, depths, K, T)
    for s in range(3):
        single = _warp(src, depths[s], K, T)
        np.testing.assert_allclose(batched[0][s], single[0], atol=1e-6)
        np.testing.assert_array_equal(batched[1][s], single[1])


def test_warp_rejects_mismatched_depth():
    with pytest.raises(ValueError, match="depth"):
        geometry.warp(jnp.ones((1, 4, 4, 3)), jnp.ones((1, 4, 5, 1)), jnp.asarray(make_K(1)),
                      jnp.eye(4)[None])


# ---------------------------------------------------------------- properties
# Shapes come from a short list: every new shape is a compilation (eager mode compiles each
# primitive per shape), and the property is about values, not layouts.

_SHAPES = [(1, 3, 4), (2, 4, 5)]
_angle = st.one_of(st.just(0.0), st.floats(-3.0, 3.0, allow_subnormal=False))
_vec3 = st.lists(_angle, min_size=3, max_size=3)
_trans = st.lists(st.floats(-5.0, 5.0, allow_subnormal=False), min_size=3, max_size=3)


def _warp_loss(src, depth, K, aa, tr):
    warped, valid = geometry.warp(src, depth, K, geometry.pose_to_matrix(aa, tr))
    return jnp.sum(warped * valid) + jnp.sum(warped), (warped, valid)


_warp_grad_jit = jax.jit(jax.value_and_grad(_warp_loss, argnums=(0, 1, 3, 4), has_aux=True))


def _inputs(shape, seed, aa, tr, depth_mode):
    b, h, w = shape
    rng = np.random.default_rng(seed)
    src = jnp.asarray(rng.uniform(size=(b, h, w, 3)), jnp.float32)
    if depth_mode == "uniform":
        depth = rng.uniform(0.1, 100.0, (b, h, w, 1))
    else:
        depth = np.full((b, h, w, 1), 0.1 if depth_mode == "min" else 100.0)
    K = jnp.asarray(make_K(b, fx=w * 1.2, fy=h * 1.1, cx=(w - 1) / 2, cy=(h - 1) / 2))
    aa = jnp.tile(jnp.asarray([aa], jnp.float32), (b, 1))
    tr = jnp.tile(jnp.asarray([tr], jnp.float32), (b, 1))
    return src, jnp.asarray(depth, jnp.float32), K, aa, tr


@given(shape=st.sampled_from(_SHAPES), seed=st.integers(0, 2**31 - 1), aa=_vec3, tr=_trans,
       depth_mode=st.sampled_from(["uniform", "min", "max"]))
def test_warp_property_finite_outputs_and_gradients(shape, seed, aa, tr, depth_mode):
    (val, (warped, valid)), grads = _warp_grad_jit(*_inputs(shape, seed, aa, tr, depth_mode))
    assert np.all(np.isfinite(warped)) and set(np.unique(valid)) <= {0.0, 1.0}
    assert np.all((warped >= 0.0) & (warped <= 1.0))  # convex combinations of [0, 1] pixels
    assert np.isfinite(val) and all(np.all(np.isfinite(g)) for g in grads)


def _warp_forward(src, depth, K, aa, tr):
    return geometry.warp(src, depth, K, geometry.pose_to_matrix(aa, tr))


_warp_forward_jit = jax.jit(_warp_forward)


@given(seed=st.integers(0, 2**31 - 1), aa=_vec3, tr=_trans,
       depth_mode=st.sampled_from(["uniform", "min", "max"]))
def test_warp_property_jit_matches_eager(seed, aa, tr, depth_mode):
    """Forward values only: eager gradients would compile every primitive of the backward
    pass once more (seconds); jitted gradients are checked above and against differences."""
    args = _inputs(_SHAPES[0], seed, aa, tr, depth_mode)
    warped, valid = _warp_forward(*args)
    warped_j, valid_j = _warp_forward_jit(*args)
    np.testing.assert_allclose(warped_j, warped, atol=1e-5)
    np.testing.assert_array_equal(valid_j, valid)


@given(v=_vec3, t=_trans, invert=st.booleans())
def test_pose_property_finite_gradients_and_inverse(v, t, invert):
    v = jnp.asarray([v], jnp.float32)
    t = jnp.asarray([t], jnp.float32)
    m = _pose_jit(v, t, invert)
    other = _pose_jit(v, t, not invert)
    np.testing.assert_allclose(m @ other, np.eye(4)[None], atol=1e-4 * (1 + np.abs(t).max()))
    jac_v, jac_t = _pose_jac(v, t, invert)
    assert np.all(np.isfinite(jac_v)) and np.all(np.isfinite(jac_t))


_pose_jit = jax.jit(geometry.pose_to_matrix, static_argnums=2)
_pose_jac = jax.jit(jax.jacrev(geometry.pose_to_matrix, argnums=(0, 1)), static_argnums=2)
