"""Cloud-to-mesh distance and VDN Eq. 11 precision / recall / F-score against references:
a closed-form point-triangle distance written independently (Voronoi regions of the
triangle, scalar Python), a brute-force loop over all faces, scipy.optimize over barycentric
coordinates, and analytic cases (planes shifted off and along themselves)."""
import numpy as np
import pytest
import trimesh
from scipy.optimize import minimize

from jaxdepth.recon import metrics


def ref_point_triangle(p, a, b, c):
    """Distance via the Voronoi region of the closest feature (vertex, edge or face)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = ab @ ap, ac @ ap
    if d1 <= 0 and d2 <= 0:
        return np.linalg.norm(p - a)
    bp = p - b
    d3, d4 = ab @ bp, ac @ bp
    if d3 >= 0 and d4 <= d3:
        return np.linalg.norm(p - b)
    vc = d1 * d4 - d3 * d2
    if vc <= 0 and d1 >= 0 and d3 <= 0:
        return np.linalg.norm(p - (a + d1 / (d1 - d3) * ab))
    cp = p - c
    d5, d6 = ab @ cp, ac @ cp
    if d6 >= 0 and d5 <= d6:
        return np.linalg.norm(p - c)
    vb = d5 * d2 - d1 * d6
    if vb <= 0 and d2 >= 0 and d6 <= 0:
        return np.linalg.norm(p - (a + d2 / (d2 - d6) * ac))
    va = d3 * d6 - d5 * d4
    if va <= 0 and d4 - d3 >= 0 and d5 - d6 >= 0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return np.linalg.norm(p - (b + w * (c - b)))
    denom = va + vb + vc
    return np.linalg.norm(p - (a + ab * (vb / denom) + ac * (vc / denom)))


def brute_force(points, vertices, faces):
    tri = vertices[faces]
    return np.array([min(ref_point_triangle(p, *t) for t in tri) for p in points])


def random_soup(rng, n_small=60):
    """Small triangles on a unit sphere, a few slivers, and one huge face."""
    centres = rng.normal(size=(n_small, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    tris = centres[:, None] + rng.normal(scale=0.08, size=(n_small, 3, 3))
    sliver = np.array([[0, 0, -1.5], [1.0, 0, -1.5], [0.5, 1e-4, -1.5]])
    huge = np.array([[-6.0, -6.0, 2.0], [6.0, -6.0, 2.5], [0.0, 7.0, 2.2]])
    tris = np.concatenate([tris, sliver[None], huge[None]])
    return tris.reshape(-1, 3), np.arange(3 * len(tris)).reshape(-1, 3)


def test_pairwise_distance_matches_region_formula():
    rng = np.random.default_rng(0)
    n = 400
    a, b, c, p = (rng.normal(size=(n, 3)) for _ in range(4))
    b[:20] = a[:20]                                   # repeated vertex
    c[20:40] = a[20:40] + 0.3 * (b[20:40] - a[20:40])  # collinear
    got = metrics.point_triangle_distance(p, a, b, c)
    want = [ref_point_triangle(*x) for x in zip(p[40:], a[40:], b[40:], c[40:])]
    np.testing.assert_allclose(got[40:], want, rtol=1e-10, atol=1e-12)
    # Degenerate triangles are segments: compare with a dense sampling of the segment.
    for i in range(40):
        ends = [(a[i], b[i]), (a[i], c[i]), (b[i], c[i])]
        t = np.linspace(0, 1, 20001)[:, None]
        dense = min(np.linalg.norm(u + t * (v - u) - p[i], axis=1).min() for u, v in ends)
        assert got[i] <= dense + 1e-12 and got[i] >= dense - 1e-4


def test_distance_agrees_with_scipy_optimize_on_barycentrics():
    rng = np.random.default_rng(1)
    for _ in range(6):
        a, b, c, p = (rng.normal(size=3) for _ in range(4))
        f = lambda st: np.sum((a + st[0] * (b - a) + st[1] * (c - a) - p) ** 2)  # noqa: E731
        res = minimize(f, [1 / 3, 1 / 3], method="SLSQP", bounds=[(0, 1), (0, 1)],
                       constraints=[{"type": "ineq", "fun": lambda st: 1 - st[0] - st[1]}],
                       options={"ftol": 1e-14, "maxiter": 200})
        got = metrics.point_triangle_distance(p[None], a[None], b[None], c[None])[0]
        np.testing.assert_allclose(got, np.sqrt(res.fun), rtol=1e-6, atol=1e-8)


def test_point_to_mesh_distance_matches_brute_force():
    rng = np.random.default_rng(2)
    vertices, faces = random_soup(rng)
    points = np.concatenate([rng.normal(scale=1.2, size=(150, 3)),
                             rng.uniform(-8, 8, size=(40, 3))])
    want = brute_force(points, vertices, faces)
    got = metrics.point_to_mesh_distance(points, (vertices, faces))
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
    index = metrics.TriangleIndex(trimesh.Trimesh(vertices, faces, process=False))
    for cut in (0.05, 0.3):
        bounded = index.distance(points, max_distance=cut)
        near = want < cut
        assert near.any() and (~near).any()
        np.testing.assert_allclose(bounded[near], want[near], rtol=1e-10, atol=1e-12)
        assert np.all(np.isinf(bounded[~near]))
        np.testing.assert_array_equal(index.within(points, cut), near)


def test_nearest_point_inside_a_large_face_far_from_vertices():
    a, b, c = np.array([0.0, 0, 0]), np.array([10.0, 0, 0]), np.array([0.0, 10.0, 0])
    mesh = trimesh.Trimesh([a, b, c], [[0, 1, 2]], process=False)
    centre = (a + b + c) / 3
    heights = np.array([0.0, 0.01, 0.04, 0.5, 2.0])
    points = centre + heights[:, None] * np.array([0, 0, 1.0])
    got = metrics.point_to_mesh_distance(points, mesh)
    np.testing.assert_allclose(got, heights, atol=1e-12)
    to_vertex = np.linalg.norm(points[:, None] - mesh.vertices[None], axis=-1).min(1)
    assert to_vertex.min() > 4.0  # what a point-to-vertex metric would report
    assert metrics.accuracy(points, mesh, eps=0.05) == pytest.approx(3 / 5)


def plane_grid(n=51, size=1.0):
    """Square [0, size]^2 at z = 0 as a triangulated grid; vertex spacing size / (n - 1)."""
    xs = np.linspace(0, size, n)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    vertices = np.stack([gx.ravel(), gy.ravel(), np.zeros(n * n)], 1)
    idx = np.arange(n * n).reshape(n, n)
    q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    faces = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return trimesh.Trimesh(vertices, faces, process=False)


def test_prf_of_a_mesh_with_itself_is_one():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.5)
    assert metrics.mesh_prf(mesh, mesh, eps=0.05) == (1.0, 1.0, 1.0)


@pytest.mark.parametrize("dz, expected", [(0.03, 1.0), (0.049, 1.0), (0.06, 0.0), (0.5, 0.0)])
def test_prf_of_a_plane_shifted_along_its_normal(dz, expected):
    gt = plane_grid()
    pred = gt.copy()
    pred.apply_translation([0, 0, dz])
    assert metrics.mesh_prf(pred, gt, eps=0.05) == (expected, expected, expected)


def test_prf_of_a_plane_shifted_along_and_off_itself():
    """Shift by (sx, 0, dz): a vertex at in-plane overhang o from the other square is at
    distance sqrt(dz^2 + max(o, 0)^2), so the accuracies are counts over the grid."""
    eps, sx, dz, n = 0.05, 0.31, 0.03, 51
    gt = plane_grid(n)
    pred = gt.copy()
    pred.apply_translation([sx, 0, dz])
    xs = np.linspace(0, 1, n)
    # Per grid column; every column has n vertices, so fractions over columns suffice.
    prec = np.mean(np.sqrt(dz ** 2 + np.maximum(xs + sx - 1.0, 0) ** 2) < eps)
    rec = np.mean(np.sqrt(dz ** 2 + np.maximum(sx - xs, 0) ** 2) < eps)
    p, r, f = metrics.mesh_prf(pred, gt, eps)
    assert 0.5 < prec < 0.9 and 0.5 < rec < 0.9
    assert p == pytest.approx(prec, abs=1e-12) and r == pytest.approx(rec, abs=1e-12)
    assert f == pytest.approx(2 * prec * rec / (prec + rec))


def test_empty_meshes_score_zero():
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), process=False)
    gt = plane_grid(5)
    assert metrics.mesh_prf(empty, gt) == (0.0, 0.0, 0.0)
    assert np.all(np.isinf(metrics.point_to_mesh_distance(gt.vertices, empty)))


def test_bad_faces_are_rejected():
    with pytest.raises(ValueError, match="faces index"):
        metrics.TriangleIndex((np.zeros((3, 3)), np.array([[0, 1, 3]])))


def test_recon_exports_are_pinned():
    import jaxdepth.recon as recon
    from jaxdepth.recon import tsdf
    assert recon.__all__ == sorted([
        "TSDFVolume", "TriangleIndex", "accuracy", "extract_mesh", "fuse", "grid_spec",
        "mesh_prf", "point_to_mesh_distance", "point_triangle_distance", "tsdf_integrate"])
    assert recon.fuse is tsdf.fuse and recon.mesh_prf is metrics.mesh_prf
