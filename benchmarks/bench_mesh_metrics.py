"""Cloud-to-mesh distance at ScanNet scale: ~300k-face meshes, ~150k query points.

  .venv/bin/python benchmarks/bench_mesh_metrics.py [--points 150000] [--trimesh_points 500]
      [--brute_points 256] [--meshes sphere,grid]

Meshes: an icosphere (7 subdivisions, radius 2 m: 327,680 faces, edges ~1.6 cm) and a noisy
height-field grid (388 x 388 vertices over 8 x 8 m: 299,538 faces). Queries: 90% near the
surface (normal offset ~ N(0, 3 cm)), 10% outliers offset 10-50 cm. Rows:

- jaxdepth `TriangleIndex` (centroid KD-tree + certified exact kernel): build, the threshold
  test `within(eps)` that precision / recall use, distances exact below eps, exact distances
  everywhere, and `mesh_prf` of a perturbed copy against the mesh (both directions, builds
  included);
- `trimesh.proximity.closest_point` (rtree broad phase) and a jitted JAX brute force over all
  faces, both on a subset and extrapolated linearly to all points; each checked against the
  exact distances of the same points.

Prints a table and writes JSON (versions, machine, shapes, seconds) to benchmarks/results/.
"""
import argparse
import importlib.metadata
import json
import os
import platform
import sys
import time

import numpy as np
import trimesh

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jaxdepth.recon import metrics  # noqa: E402

EPS = 0.05


def sphere_mesh():
    return trimesh.creation.icosphere(subdivisions=7, radius=2.0)


def grid_mesh(n=388, size=8.0, seed=0):
    rng = np.random.default_rng(seed)
    xs = np.linspace(0, size, n)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    gz = 0.3 * np.sin(gx) * np.cos(0.7 * gy) + rng.normal(scale=0.01, size=gx.shape)
    idx = np.arange(n * n).reshape(n, n)
    q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    faces = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return trimesh.Trimesh(np.stack([gx.ravel(), gy.ravel(), gz.ravel()], 1), faces,
                           process=False)


def query_points(mesh, n, seed=1):
    rng = np.random.default_rng(seed)
    pts, fid = trimesh.sample.sample_surface(mesh, n, seed=seed)
    offset = rng.normal(scale=0.03, size=n)
    far = rng.random(n) < 0.1
    offset[far] = rng.choice([-1, 1], far.sum()) * rng.uniform(0.1, 0.5, far.sum())
    return pts + offset[:, None] * mesh.face_normals[fid]


def perturbed_copy(mesh, seed=2):
    rng = np.random.default_rng(seed)
    return trimesh.Trimesh(mesh.vertices + rng.normal(scale=0.02, size=mesh.vertices.shape),
                           mesh.faces, process=False)


def jax_brute_force(points, mesh, chunk=64):
    """min over all faces of the exact distance, jitted; points chunked by `chunk`."""
    import jax
    import jax.numpy as jnp

    tri = jnp.asarray(mesh.triangles, jnp.float32)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]

    def dot(x, y):
        return jnp.sum(x * y, -1)

    def seg(ap, ab):
        t = jnp.clip(dot(ap, ab) / jnp.maximum(dot(ab, ab), 1e-30), 0, 1)
        d = ap - t[..., None] * ab
        return dot(d, d)

    def one_chunk(p):                       # p: (chunk, 3) -> (chunk,)
        p = p[:, None]
        ab, bc, ca = b - a, c - b, a - c
        ap, bp, cp = p - a, p - b, p - c
        n = jnp.cross(ab, -ca)
        nn = dot(n, n)
        inside = ((dot(jnp.cross(ab, ap), n) >= 0) & (dot(jnp.cross(bc, bp), n) >= 0)
                  & (dot(jnp.cross(ca, cp), n) >= 0) & (nn > 0))
        plane = dot(ap, n) ** 2 / jnp.where(inside, nn, 1.0)
        edge = jnp.minimum(jnp.minimum(seg(ap, ab), seg(bp, bc)), seg(cp, ca))
        return jnp.sqrt(jnp.min(jnp.where(inside, plane, edge), axis=1))

    pad = (-len(points)) % chunk
    p = jnp.asarray(np.concatenate([points, np.zeros((pad, 3))]), jnp.float32)
    run = jax.jit(lambda q: jax.lax.map(one_chunk, q.reshape(-1, chunk, 3)).reshape(-1))
    run = run.lower(p).compile()  # compile outside the timing
    t0 = time.perf_counter()
    out = run(p).block_until_ready()
    return np.asarray(out)[:len(points)], time.perf_counter() - t0


def timed(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0


def bench_mesh(name, mesh, args):
    pts = query_points(mesh, args.points)
    rows = []
    index, t_build = timed(metrics.TriangleIndex, mesh)
    rows.append(("TriangleIndex build", len(mesh.faces), t_build, None))
    inside, t = timed(index.within, pts, EPS)
    rows.append((f"within(eps={EPS}) [P/R test]", len(pts), t, None))
    bounded, t = timed(index.distance, pts, EPS)
    rows.append((f"distance(max_distance={EPS})", len(pts), t, None))
    exact, t = timed(index.distance, pts)
    rows.append(("distance() exact everywhere", len(pts), t, None))
    assert np.array_equal(inside, exact < EPS) and np.array_equal(np.isfinite(bounded), inside)
    pred = perturbed_copy(mesh)
    prf, t = timed(metrics.mesh_prf, pred, mesh, EPS)
    rows.append(("mesh_prf(perturbed copy, mesh) incl. 2 builds",
                 len(pred.vertices) + len(mesh.vertices), t, None))

    sub = pts[:args.trimesh_points]
    (_, d_tm, _), t = timed(trimesh.proximity.closest_point, mesh, sub)
    rows.append((f"trimesh.proximity.closest_point ({len(sub)} pts)", len(sub), t,
                 float(np.abs(d_tm - exact[:len(sub)]).max())))
    rows.append(("  trimesh extrapolated to all points", len(pts),
                 t * len(pts) / len(sub), None))
    sub = pts[:args.brute_points]
    d_bf, t = jax_brute_force(sub, mesh)
    rows.append((f"JAX jit brute force ({len(sub)} pts, float32)", len(sub), t,
                 float(np.abs(d_bf - exact[:len(sub)]).max())))
    rows.append(("  brute force extrapolated to all points", len(pts),
                 t * len(pts) / len(sub), None))
    info = {"faces": int(len(mesh.faces)), "vertices": int(len(mesh.vertices)),
            "points": int(len(pts)), "fraction_within_eps": float(inside.mean()),
            "prf_perturbed": [float(v) for v in prf],
            "groups": [(int(len(g[1])), float(g[2])) for g in index._groups]}
    return rows, info


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=150_000)
    ap.add_argument("--trimesh_points", type=int, default=500)
    ap.add_argument("--brute_points", type=int, default=256)
    ap.add_argument("--meshes", default="sphere,grid")
    args = ap.parse_args()
    import jax
    makers = {"sphere": sphere_mesh, "grid": grid_mesh}
    results = {}
    for name in args.meshes.split(","):
        mesh = makers[name]()
        rows, info = bench_mesh(name, mesh, args)
        results[name] = {"info": info, "rows": [
            {"what": w, "n": n, "seconds": s, "max_abs_diff_vs_exact": d}
            for w, n, s, d in rows]}
        print(f"\n{name}: {info['faces']:,} faces, {info['vertices']:,} vertices, "
              f"{info['points']:,} query points ({100 * info['fraction_within_eps']:.1f}% "
              f"within {EPS} m); {os.cpu_count()} CPUs")
        print(f"{'what':<50} {'n':>9} {'seconds':>9} {'max |d - exact|':>16}")
        for w, n, s, d in rows:
            print(f"{w:<50} {n:>9,} {s:>9.3f} {'' if d is None else f'{d:.2e}':>16}")
    versions = {}
    for pkg in ("jax", "numpy", "scipy", "trimesh", "rtree"):
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            versions[pkg] = None
    out = {"benchmark": "mesh_metrics", "versions": versions,
           "machine": {"platform": platform.platform(), "processor": platform.processor(),
                       "cpu_count": os.cpu_count(), "jax_devices": [str(d) for d in
                                                                    jax.devices()],
                       "load_average": os.getloadavg()},
           "xla_flags": os.environ.get("XLA_FLAGS", ""), "eps": EPS, "args": vars(args),
           "results": results}
    os.makedirs(os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"),
                exist_ok=True)
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                        "bench_mesh_metrics.json")
    with open(path, "w") as fh:
        json.dump(out, fh, indent=1)
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
