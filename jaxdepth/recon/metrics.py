"""Cloud-to-mesh distances and the reconstruction precision / recall / F-score of VDN Eq. 11.

acc(M, M') is the fraction of vertices of M whose Euclidean distance to the nearest *face*
of M' is below eps (point-to-triangle, not point-to-vertex: a vertex lying on a large face
of M' far from its corners is at distance 0). Precision = acc(M_pred, M_gt), recall =
acc(M_gt, M_pred), F = 2PR / (P + R).

Exact distances at the scale of full ScanNet meshes (10^5-10^6 faces and query points) come
from a KD-tree over triangle centroids with a certified stopping rule: a triangle whose
centroid c is at distance |p - c| from the query p, and whose vertices lie within r of c,
is no closer than |p - c| - r. Triangles are grouped by r (powers of two), each group with
its own tree and bound R = max r, and the k nearest centroids are examined with k growing
until the k-th centroid is farther than (best distance so far + R). With a cut-off
`max_distance` (eps for P / R) the search also stops at max_distance + R, so points far from
the surface cost one tree query. The exact point-triangle distances of the candidates are a
vectorised numpy kernel. benchmarks/bench_mesh_metrics.py compares this with
trimesh.proximity.closest_point.
"""
from __future__ import annotations

import os
from typing import Optional

import numpy as np
from scipy.spatial import cKDTree

# Candidate pairs per call of the exact kernel: bounds the kernel's float64 temporaries
# (about 30 arrays of this length) to a few tens of MiB.
_PAIR_CHUNK = 1 << 18
_K0 = 16
_K0_STOP = 1
_WORKERS = min(os.cpu_count() or 1, 8)


def point_triangle_distance(p, a, b, c):
    """Exact Euclidean distance from points to triangles, pairwise.

    p, a, b, c: (M, 3) float -> (M,) float64. Inside the triangle's prism the distance is
    the distance to its plane; otherwise the nearest point lies on an edge. Degenerate
    (zero-area) triangles and zero-length edges reduce to the segment / point cases instead
    of dividing by zero.
    """
    p, a, b, c = (np.asarray(x, np.float64) for x in (p, a, b, c))
    ab, bc, ca = b - a, c - b, a - c
    ap, bp, cp = p - a, p - b, p - c
    n = np.cross(ab, -ca)
    nn = np.einsum("ij,ij->i", n, n)
    # Projection of p inside the triangle <=> p is on the inner side of all three edges.
    s0 = np.einsum("ij,ij->i", np.cross(ab, ap), n)
    s1 = np.einsum("ij,ij->i", np.cross(bc, bp), n)
    s2 = np.einsum("ij,ij->i", np.cross(ca, cp), n)
    # Slivers with sin(angle) < 1e-6 take the edge path: their plane normal is mostly
    # rounding error, and the edge distance is then within 1e-6 of an edge length.
    sliver = 1e-12 * np.einsum("ij,ij->i", ab, ab) * np.einsum("ij,ij->i", ca, ca)
    inside = (s0 >= 0) & (s1 >= 0) & (s2 >= 0) & (nn > sliver)
    plane = np.einsum("ij,ij->i", ap, n) ** 2 / np.where(inside, nn, 1.0)
    edge = np.minimum(np.minimum(_segment_sq(ap, ab), _segment_sq(bp, bc)), _segment_sq(cp, ca))
    return np.sqrt(np.where(inside, plane, edge))


def _segment_sq(ap, ab):
    """Squared distance from p to segment [a, a + ab] given ap = p - a; (M,)."""
    ll = np.einsum("ij,ij->i", ab, ab)
    t = np.einsum("ij,ij->i", ap, ab) / np.where(ll > 0, ll, 1.0)  # zero-length edge
    t = np.clip(t, 0.0, 1.0)
    d = ap - t[:, None] * ab
    return np.einsum("ij,ij->i", d, d)


def _mesh_arrays(mesh):
    if isinstance(mesh, tuple):
        vertices, faces = mesh
    else:
        vertices, faces = mesh.vertices, mesh.faces
    vertices = np.asarray(vertices, np.float64).reshape(-1, 3)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(f"mesh faces index outside [0, {len(vertices)})")
    return vertices, faces


class TriangleIndex:
    """A mesh prepared for repeated exact point-to-surface queries.

    mesh: a trimesh.Trimesh (or anything with .vertices / .faces) or a (vertices (V, 3),
    faces (F, 3)) tuple. Build once and reuse, e.g. for the ground truth across a sweep.
    """

    def __init__(self, mesh):
        self.vertices, self.faces = _mesh_arrays(mesh)
        tri = self.vertices[self.faces]                       # (F, 3, 3)
        self._a, self._b, self._c = (np.ascontiguousarray(tri[:, i]) for i in range(3))
        centroid = tri.mean(1)
        radius = np.linalg.norm(tri - centroid[:, None], axis=-1).max(1)
        self._groups = []
        if len(self.faces) == 0:
            return
        # Power-of-two radius bins above twice the median keep one sliver or one huge face
        # from inflating the search radius of all the small ones.
        base = max(2.0 * float(np.median(radius)), 1e-12)
        level = np.ceil(np.log2(np.maximum(radius, base) / base)).astype(np.int64)
        for lv in np.unique(level):
            ids = np.flatnonzero(level == lv)
            self._groups.append((cKDTree(centroid[ids]), ids, float(radius[ids].max())))

    def distance(self, points, max_distance: Optional[float] = None) -> np.ndarray:
        """Exact distance from each point to the nearest face; points (P, 3) -> (P,) float64.

        With max_distance, distances are exact below it and np.inf where no face is closer
        than max_distance (much cheaper for points far from the surface). Without it, a
        point nearly equidistant from much of the surface (the centre of a sphere) has to
        examine most faces.
        """
        points = np.asarray(points, np.float64).reshape(-1, 3)
        cut = np.inf if max_distance is None else float(max_distance)
        best = np.full(len(points), np.inf)
        for group in self._groups:
            self._search(points, np.arange(len(points)), best, group, cut, stop_below=False)
        if max_distance is not None:
            best[best >= cut] = np.inf
        return best

    def within(self, points, eps: float) -> np.ndarray:
        """Exact test distance(point, surface) < eps; points (P, 3) -> (P,) bool.

        Stops at the first face closer than eps, so a point near the surface usually costs
        one candidate; a point with no face within eps costs one bounded tree query.
        """
        points = np.asarray(points, np.float64).reshape(-1, 3)
        best = np.full(len(points), np.inf)
        for group in self._groups:
            todo = np.flatnonzero(best >= eps)
            self._search(points, todo, best, group, float(eps), stop_below=True)
        return best < eps

    def _search(self, points, active, best, group, cut, stop_below):
        """Lower best[active] to the exact distance to this group's faces (below cut).

        stop_below: a point is finished once some face is closer than cut.
        """
        tree, ids, r_max = group
        n = len(ids)
        done_k, k = 0, min(_K0_STOP if stop_below else _K0, n)
        while active.size:
            d, j = tree.query(points[active], k=list(range(done_k + 1, k + 1)),
                              distance_upper_bound=cut + r_max, workers=_WORKERS)
            rows, cols = np.nonzero(j < n)
            if rows.size:
                dist = self._pair_distance(points[active[rows]], ids[j[rows, cols]])
                # np.nonzero is row-major, so each point's candidates are contiguous.
                starts = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
                hit = active[rows[starts]]
                best[hit] = np.minimum(best[hit], np.minimum.reduceat(dist, starts))
            if k >= n:
                return
            # The k-th centroid bounds every unexamined face of this group from below.
            last = d[:, -1]
            b = best[active]
            finished = (~np.isfinite(last)) | (last - r_max >= np.minimum(b, cut))
            if stop_below:
                finished |= b < cut
            active = active[~finished]
            done_k, k = k, min(4 * k, n)

    def _pair_distance(self, p, tri):
        out = np.empty(len(tri))
        for s in range(0, len(tri), _PAIR_CHUNK):
            t = tri[s:s + _PAIR_CHUNK]
            out[s:s + _PAIR_CHUNK] = point_triangle_distance(
                p[s:s + _PAIR_CHUNK], self._a[t], self._b[t], self._c[t])
        return out


def _index(mesh) -> TriangleIndex:
    return mesh if isinstance(mesh, TriangleIndex) else TriangleIndex(mesh)


def point_to_mesh_distance(points, mesh, max_distance: Optional[float] = None) -> np.ndarray:
    """Exact point-to-triangle distance from each point to a mesh; (P, 3) -> (P,) float64.

    mesh: trimesh.Trimesh, (vertices, faces) or a prebuilt TriangleIndex. With max_distance,
    exact below it and np.inf beyond. An empty mesh gives np.inf everywhere.
    """
    return _index(mesh).distance(points, max_distance)


def accuracy(src_vertices, target_mesh, eps: float = 0.05) -> float:
    """VDN Eq. 11: fraction of src_vertices (V, 3) closer than eps to target_mesh's surface.

    0.0 when there are no vertices (an empty reconstruction has no accurate points).
    """
    src_vertices = np.asarray(src_vertices, np.float64).reshape(-1, 3)
    if len(src_vertices) == 0:
        return 0.0
    return float(np.mean(_index(target_mesh).within(src_vertices, eps)))


def mesh_prf(pred_mesh, gt_mesh, eps: float = 0.05):
    """(precision, recall, fscore) of a predicted mesh against the ground truth (VDN Eq. 11).

    precision = acc(pred vertices -> gt faces), recall = acc(gt vertices -> pred faces),
    fscore = 2PR / (P + R), 0 when both are 0. Either mesh may be a prebuilt TriangleIndex.
    """
    pred, gt = _index(pred_mesh), _index(gt_mesh)
    precision = accuracy(pred.vertices, gt, eps)
    recall = accuracy(gt.vertices, pred, eps)
    total = precision + recall
    fscore = 2.0 * precision * recall / total if total > 0 else 0.0
    return precision, recall, fscore
