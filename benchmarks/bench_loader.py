"""Training-loader throughput: KITTI-format JPEGs at 1242x375 -> 640x192 samples (frames
0, -1, +1, colour jitter p = 0.5, flip p = 0.5), through KITTIRawDataset + BatchLoader.

  .venv/bin/python benchmarks/bench_loader.py [--frames 40] [--batch 4] [--threads 1,2]

Data: the synthetic driving generator (jaxdepth.data.synthetic.driving) when it is available, else
frames built from scikit-image photographs (textures shifted per frame), written as JPEG
quality 92 in the KITTI raw layout. Prints a table and writes JSON to benchmarks/results/.
"""
import argparse
import importlib.metadata
import json
import os
import platform
import sys
import tempfile
import time

import cv2
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jaxdepth.data import augment, io  # noqa: E402
from jaxdepth.data.kitti import KITTIRawDataset  # noqa: E402
from jaxdepth.data.loader import BatchLoader  # noqa: E402

W0, H0 = 1242, 375
DRIVE = "2011_09_26/2011_09_26_drive_0001_sync"


def _texture_frames(root, n):
    import skimage.data as sd
    tiles = [sd.astronaut(), sd.chelsea(), sd.coffee(), sd.rocket()]
    canvas = np.concatenate([cv2.resize(t, (512, 400)) for t in tiles], axis=1)  # 2048 wide
    os.makedirs(os.path.join(root, DRIVE, "image_02", "data"), exist_ok=True)
    for i in range(n):
        frame = np.ascontiguousarray(np.roll(canvas, -9 * i, axis=1)[12:12 + H0, :W0])
        cv2.imwrite(os.path.join(root, DRIVE, "image_02", "data", f"{i:010d}.jpg"),
                    cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 92])
    P = ("7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 "
         "0 0 1 2.745884e-03")
    with open(os.path.join(root, DRIVE.split("/")[0], "calib_cam_to_cam.txt"), "w") as fh:
        fh.write(f"calib_time: 09-Jan-2012 13:57:47\nS_rect_02: {W0} {H0}\nP_rect_02: {P}\n")
    return [f"{DRIVE} {i} l" for i in range(1, n - 1)]


def make_data(root, n, source):
    if source in ("auto", "synthetic"):
        try:
            from jaxdepth.data.synthetic import driving as synthetic
            synthetic.write_driving_dataset(root, num_sequences=1, frames_per_sequence=n,
                                            width=W0, height=H0, seed=0, jpg=True,
                                            val_sequences=0, test_sequences=0,
                                            progress=False)
            with open(os.path.join(root, "splits", "train_files.txt")) as fh:
                return "synthetic", [ln for ln in fh.read().splitlines() if ln.strip()]
        except ImportError:
            if source == "synthetic":
                raise
    return "textures", _texture_frames(root, n)


def stage_times(ds, n=12):
    """Per-sample seconds of decode (3 frames), resize, jitter (always on), pyramid."""
    out = {"decode": 0.0, "resize": 0.0, "jitter": 0.0, "pyramid": 0.0}
    for i in range(n):
        line = ds.lines[i % len(ds)]
        t0 = time.perf_counter()
        frames = [io.read_rgb(ds.image_path(line, f)) for f in ds.frame_ids]
        t1 = time.perf_counter()
        imgs = np.stack([augment.resize_image(f, ds.width, ds.height) for f in frames])
        imgs = imgs.astype(np.float32) / 255
        t2 = time.perf_counter()
        p = augment.sample_color_jitter(augment.sample_rng(0, 0, i))
        augment.apply_color_jitter(imgs, p)
        t3 = time.perf_counter()
        augment.build_pyramid(imgs[0])
        t4 = time.perf_counter()
        for k, dt in zip(out, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            out[k] += dt / n
    return out


def throughput(ds, batch, threads, epochs=2):
    loader = BatchLoader(ds, batch, seed=0, num_threads=threads, prefetch=2)
    next(iter(loader.epoch(99)))                      # warm caches and the pool
    t0, count = time.perf_counter(), 0
    for e in range(epochs):
        for b in loader.epoch(e):
            count += b.images.shape[0]
    dt = time.perf_counter() - t0
    loader.close()
    return count / dt, count, dt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--source", default="auto", choices=["auto", "synthetic", "textures"])
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as root:
        source, lines = make_data(root, args.frames, args.source)
        ds = KITTIRawDataset(root, split_lines=lines, height=192, width=640,
                             frame_ids=(0, -1, 1), img_ext=".jpg", is_train=True)
        stages = stage_times(ds)
        rows = []
        for th in [int(t) for t in args.threads.split(",")]:
            sps, count, dt = throughput(ds, args.batch, th)
            rows.append({"threads": th, "samples_per_s": sps, "samples": count, "seconds": dt})
    print(f"loader throughput: {source} JPEG {W0}x{H0} -> 640x192, frames (0,-1,1), "
          f"jitter p=0.5, flip p=0.5, batch {args.batch}, {os.cpu_count()} CPUs")
    print(f"{'threads':>8} {'samples/s':>10} {'samples':>8} {'seconds':>8}")
    for r in rows:
        print(f"{r['threads']:>8} {r['samples_per_s']:>10.1f} {r['samples']:>8} "
              f"{r['seconds']:>8.2f}")
    print("per-sample stage time (one thread): " +
          ", ".join(f"{k} {1e3 * v:.1f} ms" for k, v in stages.items()))
    versions = {}
    for pkg in ("jax", "numpy", "opencv-python-headless"):
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            versions[pkg] = None
    result = {"benchmark": "loader", "source": source, "native": [W0, H0], "train": [640, 192],
              "frame_ids": [0, -1, 1], "batch": args.batch, "rows": rows,
              "stage_seconds": stages, "versions": versions, "device": "cpu (data loading)",
              "cpu_count": os.cpu_count(), "cv2_threads": cv2.getNumThreads(),
              "platform": platform.platform(), "xla_flags": os.environ.get("XLA_FLAGS", "")}
    out_dir = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, "bench_loader.json")
    with open(path, "w") as fh:
        json.dump(result, fh, indent=1)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
