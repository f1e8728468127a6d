"""TSDF integration frames / s (`jaxdepth.recon.tsdf`) on exact depth maps of a box room.

  .venv/bin/python benchmarks/bench_tsdf.py [--quick] [--out DIR] [--frames 60]

Scene: the inside of a 6 x 5 x 3 m box (ScanNet-sized room), depth rendered analytically
(ray-box exit distance, z-depth) at 640x480 with ScanNet-like intrinsics from a camera
1.5 m up that walks a circle and turns. Fused at 5 cm voxels, 20 cm truncation (VDN §4.1)
into a fixed-bounds grid (so warm-up and timed runs share one compiled update). Rows:
`tsdf_integrate` (all frames; frames / s), `extract_mesh` (marching cubes over observed
cubes) and `fuse` end to end. Medians over repeats after one warm-up.
"""
from __future__ import annotations

import argparse
import sys
import time

import common

ROOM = (6.0, 5.0, 3.0)


def room_frames(n, width, height):
    """(depths (N, H, W) metres, poses (N, 4, 4) camera-to-world, K (3, 3))."""
    import numpy as np

    fx = fy = 577.0 * width / 640.0
    K = np.array([[fx, 0, (width - 1) / 2], [0, fy, (height - 1) / 2], [0, 0, 1.0]])
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    rays = np.stack([(u - K[0, 2]) / fx, (v - K[1, 2]) / fy, np.ones_like(u, float)], -1)
    lo, hi = np.zeros(3), np.array(ROOM)
    depths, poses = [], []
    for i in range(n):
        a = 2 * np.pi * i / n
        centre = np.array([3.0 + 1.2 * np.cos(a), 2.5 + 1.0 * np.sin(a), 1.5])
        yaw = a + 0.6 * np.sin(3 * a)
        fwd = np.array([np.cos(yaw), np.sin(yaw), -0.1])
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        R = np.stack([right, down, fwd], 1)            # camera axes (x right, y down, z fwd)
        d = rays @ R.T                                 # world direction per unit z-depth
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d > 0, (hi - centre) / d, np.where(d < 0, (lo - centre) / d, np.inf))
        depths.append(t.min(-1).astype(np.float32))   # exit distance in units of z: z-depth
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = R, centre
        poses.append(pose)
    return np.stack(depths), np.stack(poses), K


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="8 frames at 160x120, 2 repeats")
    ap.add_argument("--out", default=None)
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=None)
    args = ap.parse_args(argv)
    common.setup_jax()
    t_start = time.perf_counter()
    import numpy as np

    from jaxdepth.recon import tsdf

    w, h = (160, 120) if args.quick else (640, 480)
    n = args.frames or (8 if args.quick else 60)
    repeats = args.repeats or (2 if args.quick else 3)
    depths, poses, K = room_frames(n, w, h)
    bounds = np.array([[-0.3, -0.3, -0.3], [ROOM[0] + 0.3, ROOM[1] + 0.3, ROOM[2] + 0.3]])
    t0 = time.perf_counter()
    tsdf.tsdf_integrate(depths[:1], poses[:1], K, bounds=bounds)   # compiles the update
    first_s = time.perf_counter() - t0
    integ = common.time_calls(lambda: tsdf.tsdf_integrate(depths, poses, K, bounds=bounds),
                              warmup=0, repeats=repeats)
    volume = tsdf.tsdf_integrate(depths, poses, K, bounds=bounds)
    mesh_t = common.time_calls(lambda: tsdf.extract_mesh(volume), warmup=0, repeats=repeats)
    mesh = tsdf.extract_mesh(volume)
    fuse_t = common.time_calls(lambda: tsdf.fuse(depths, poses, K, bounds=bounds), warmup=0,
                               repeats=repeats)
    voxels = int(np.prod(volume.tsdf.shape))
    rows = [{"what": "tsdf_integrate", "frames": n, **integ, "frames_per_s": n / integ["median_s"]},
            {"what": "extract_mesh", "frames": None, **mesh_t, "faces": len(mesh.faces)},
            {"what": "fuse (integrate + mesh)", "frames": n, **fuse_t,
             "frames_per_s": n / fuse_t["median_s"]}]
    payload = {"benchmark": "tsdf", "quick": args.quick, "env": common.environment(),
               "depth_size": [h, w], "grid": list(volume.tsdf.shape), "voxels": voxels,
               "voxel_size": 0.05, "truncation": 0.20,
               "first_frame_with_compile_s": first_s,
               "columns": ["what", "frames", "median_s", "min_s", "max_s", "frames_per_s",
                           "faces"],
               "rows": rows, "wall_s": time.perf_counter() - t_start,
               "peak_rss_bytes": common.peak_rss_bytes()}
    print(f"TSDF fusion, {n} frames {w}x{h}, grid {volume.tsdf.shape} = {voxels:,} voxels "
          f"(5 cm); first frame incl. compile {first_s:.2f} s")
    print(common.format_table(payload["columns"], rows))
    print("wrote", common.write_result("tsdf", payload, args.out))


if __name__ == "__main__":
    sys.exit(main())
