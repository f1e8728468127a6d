"""The VDN sampling hot path, forward + backward, and how its time and memory grow with S.

  .venv/bin/python benchmarks/bench_vdn_hotpath.py [--quick] [--out DIR]
      [--batches 1,4] [--samples 1,2,5,10,20] [--variants vmap,lax.map,remat]

One differentiated function of the posterior maps (loc, scale) (B, H, W, 1), built from the
core only:

    x = truncnorm.sample(key, loc, scale, 1/100, 1/0.1, S)              (S, B, H, W, 1)
    per sample: depth = 1 / x; for the two sources: geometry.warp -> photometric.
    reprojection_error (SSIM + L1); photometric.min_reprojection with the identity errors of
    the unwarped sources (computed once, outside the sample axis); mean over pixels
    loss = mean over samples;   jax.value_and_grad w.r.t. (loc, scale)

Variants of the sample axis: `vmap` (all S at once), `lax.map` (a loop; the backward pass
still stores every iteration's residuals) and `remat` (`lax.map` over the
`jax.checkpoint`-ed per-sample loss: only the samples are stored, each iteration's warps and
SSIM maps are recomputed in the backward pass; this is `objectives.vdn.map_samples` with
sample_batch = 1).

Memory: `xla_temp` is XLA's buffer assignment for one call (exact and noise-free: the
intermediates kept for the backward pass); `peak_rss` is the process high-water mark. Each
(variant, batch) runs in its own process with S ascending; memory never decreases with S, so
the high-water mark after a configuration is that configuration's peak. A configuration whose
XLA estimate exceeds --max_gib is compiled but not run.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import common

LOW, HIGH = 1.0 / 100.0, 1.0 / 0.1
VARIANTS = ("vmap", "lax.map", "remat")


def kitti_K(batch, height, width):
    """(B, 3, 3) float32: Monodepth2's normalised KITTI intrinsics at this size."""
    import numpy as np

    from jaxdepth.data.calib import normalised_intrinsics

    K = normalised_intrinsics(width, height).astype(np.float32)
    return np.broadcast_to(K, (batch, 3, 3)).copy()


def make_inputs(batch, height, width, seed=0):
    """Smooth random frames (a source is the target shifted by a few pixels), posterior maps
    and small forward motions; numpy arrays."""
    import numpy as np
    import cv2

    rng = np.random.default_rng(seed)
    base = rng.random((batch, height + 16, width + 16, 3)).astype(np.float32)
    base = np.stack([cv2.GaussianBlur(b, (0, 0), 2.0) for b in base])
    target = base[:, 8:8 + height, 8:8 + width]
    sources = np.stack([base[:, 8:8 + height, 5:5 + width], base[:, 8:8 + height, 11:11 + width]],
                       axis=1)                                      # (B, 2, H, W, 3)
    loc = rng.uniform(0.05, 2.0, (batch, height, width, 1)).astype(np.float32)
    scale = rng.uniform(0.01, 0.3, (batch, height, width, 1)).astype(np.float32)
    T = np.tile(np.eye(4, dtype=np.float32), (batch, 2, 1, 1))
    T[:, 0, 2, 3], T[:, 1, 2, 3] = -0.5, 0.5                       # +-0.5 m along the axis
    T[:, 0, 0, 3], T[:, 1, 0, 3] = 0.02, -0.02
    return dict(loc=loc, scale=scale, target=target, sources=sources,
                K=kitti_K(batch, height, width), T=T)


def make_loss(num_samples, variant):
    import jax
    import jax.numpy as jnp

    from jaxdepth import geometry, photometric, truncnorm

    def loss(loc, scale, key, target, sources, K, T, identity):
        x = truncnorm.sample(key, loc, scale, LOW, HIGH, num_samples)

        def per_sample(xi):
            depth = 1.0 / xi
            errs = []
            for j in range(sources.shape[1]):
                warped, _ = geometry.warp(sources[:, j], depth, K, T[:, j])
                errs.append(photometric.reprojection_error(warped, target))
            per_pixel, _ = photometric.min_reprojection(jnp.concatenate(errs, -1), identity)
            return jnp.mean(per_pixel)

        if variant == "vmap":
            terms = jax.vmap(per_sample)(x)
        elif variant == "lax.map":
            terms = jax.lax.map(per_sample, x)
        elif variant == "remat":
            terms = jax.lax.map(jax.checkpoint(per_sample), x)
        else:
            raise ValueError(f"--variants: unknown variant {variant!r} (use {VARIANTS})")
        return jnp.mean(terms)

    return jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))


def child(args):
    """One (variant, batch) group, S ascending, in this process."""
    common.setup_jax()
    import jax
    import jax.numpy as jnp

    from jaxdepth import photometric

    inputs = {k: jnp.asarray(v) for k, v in make_inputs(args.batch, args.height,
                                                        args.width).items()}
    identity = jnp.concatenate(
        [photometric.reprojection_error(inputs["sources"][:, j], inputs["target"])
         for j in range(2)], -1)
    key = jax.random.key(0)
    call_args = (inputs["loc"], inputs["scale"], key, inputs["target"], inputs["sources"],
                 inputs["K"], inputs["T"], identity)
    rows = []
    for s in sorted(args.samples):
        row = {"variant": args.variant, "batch": args.batch, "S": s}
        compiled, info = common.compile_timed(make_loss(s, args.variant), *call_args)
        row.update(compile_s=info["compile_s"], xla_temp_gib=common.gib(info["xla_temp_bytes"]),
                   xla_flops=info["xla_flops"])
        if info["xla_temp_bytes"] and info["xla_temp_bytes"] > args.max_gib * 2 ** 30:
            row["skipped"] = f"XLA temp {common.gib(info['xla_temp_bytes']):.1f} GiB > " \
                             f"--max_gib {args.max_gib}"
            rows.append(row)
            continue
        t = common.time_calls(lambda: compiled(*call_args), warmup=1, repeats=args.repeats,
                              budget_s=args.budget_s)
        value, grads = compiled(*call_args)
        finite = bool(jnp.isfinite(value) & jnp.all(jnp.isfinite(grads[0]))
                      & jnp.all(jnp.isfinite(grads[1])))
        row.update(**t, peak_rss_gib=common.gib(common.peak_rss_bytes()), finite=finite,
                   device_peak_gib=common.gib(common.device_peak_bytes()),
                   loss=float(value))
        rows.append(row)
        del compiled, value, grads
        common.release()
    common.child_result({"rows": rows, "env": common.environment()})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="160x48, batch 1, S = 1, 2, 5, 3 repeats")
    ap.add_argument("--out", default=None)
    ap.add_argument("--batches", default=None, help="comma list (default 1,4)")
    ap.add_argument("--samples", default=None, help="comma list (default 1,2,5,10,20)")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--grid", default=None,
                    help="instead of batches x variants x samples: 'variant@batch:S,S;...', "
                         "e.g. 'vmap@1:1,2,5,10,20;remat@4:10'")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--budget_s", type=float, default=30.0,
                    help="stop repeating a configuration after this many timed seconds")
    ap.add_argument("--max_gib", type=float, default=6.0,
                    help="do not run configurations whose XLA temp buffers exceed this")
    ap.add_argument("--timeout_s", type=float, default=1800.0, help="per (variant, batch)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--variant", default="vmap", help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--height", type=int, default=192, help=argparse.SUPPRESS)
    ap.add_argument("--width", type=int, default=640, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        args.samples = [int(v) for v in args.samples.split(",")]
        return child(args)

    t_start = time.perf_counter()
    h, w = (48, 160) if args.quick else (192, 640)
    batches = args.batches or ("1" if args.quick else "1,4")
    samples = args.samples or ("1,2,5" if args.quick else "1,2,5,10,20")
    repeats = args.repeats or (3 if args.quick else 5)
    if args.grid:
        groups = []
        for item in args.grid.split(";"):
            head, _, svals = item.partition(":")
            variant, _, b = head.partition("@")
            if variant not in VARIANTS or not b.isdigit() or not svals:
                raise SystemExit(f"--grid: cannot read {item!r} (want variant@batch:S,S)")
            groups.append((int(b), variant, svals))
    else:
        groups = [(int(b), v, samples) for b in batches.split(",")
                  for v in args.variants.split(",")]
    rows, errors, env = [], [], None
    for b, variant, svals in groups:
        res = common.run_isolated(os.path.abspath(__file__), [
            "--variant", variant, "--batch", str(b), "--samples", svals,
            "--height", str(h), "--width", str(w), "--repeats", str(repeats),
            "--budget_s", str(args.budget_s), "--max_gib", str(args.max_gib)],
            timeout_s=args.timeout_s)
        if "error" in res:
            errors.append(f"{variant} batch {b}: {res['error']}")
            rows.append({"variant": variant, "batch": b, "skipped": res["error"]})
            continue
        rows.extend(res["rows"])
        env = env or res["env"]
        print(f"  {variant} batch {b}: done in {res['process_wall_s']:.0f} s", flush=True)
    # Ratios of the same (batch, S) against vmap: the comparison that survives machine load.
    by_key = {(r["batch"], r.get("S"), r["variant"]): r for r in rows}
    for r in rows:
        ref = by_key.get((r["batch"], r.get("S"), "vmap"))
        if ref and "median_s" in r and "median_s" in ref:
            r["time_vs_vmap"] = r["median_s"] / ref["median_s"]
            r["rss_vs_vmap"] = r["peak_rss_gib"] / ref["peak_rss_gib"]
        if ref and r.get("xla_temp_gib") and ref.get("xla_temp_gib"):
            r["temp_vs_vmap"] = r["xla_temp_gib"] / ref["xla_temp_gib"]
        one = by_key.get((r["batch"], 1, r["variant"]))
        if one and "median_s" in r and "median_s" in one:
            r["time_vs_S1"] = r["median_s"] / one["median_s"]
    payload = {"benchmark": "vdn_hotpath", "quick": args.quick,
               "env": env or common.environment(jax_info=False), "image": [h, w], "sources": 2,
               "columns": ["variant", "batch", "S", "median_s", "min_s", "max_s", "compile_s",
                           "xla_temp_gib", "peak_rss_gib", "time_vs_vmap", "temp_vs_vmap",
                           "time_vs_S1", "skipped"],
               "rows": rows, "errors": errors,
               "notes": ["time_vs_vmap / temp_vs_vmap: same batch and S, vmap = 1",
                         "time_vs_S1: same variant and batch, S = 1 = 1",
                         "peak_rss_gib: process high-water mark (S ascending per process)"],
               "wall_s": time.perf_counter() - t_start}
    print(f"VDN hot path fwd+bwd, {w}x{h}, 2 sources")
    print(common.format_table(payload["columns"], rows))
    print("wrote", common.write_result("vdn_hotpath", payload, args.out))
    return 1 if errors and not any("median_s" in r for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
