"""Truncated-normal sampling throughput at VDN's shape: S = 10 samples of a 640x192 posterior.

  .venv/bin/python benchmarks/bench_truncnorm.py [--quick] [--out DIR]

Rows (same loc / scale maps, bounds [1/100, 1/0.1] of scaled disparity):
- `jaxdepth.truncnorm.sample` (jitted), and its value + gradient w.r.t. loc and scale (the
  reparametrised pass a training step pays);
- `jax.random.truncated_normal` on the standardised bounds, shifted and scaled (jitted);
- `scipy.stats.truncnorm.rvs` (float64 numpy, one call).
loc is uniform over the bounds and scale log-uniform in [1e-3, 3], so every branch of
jaxdepth's sampler (straddling, tail, narrow) is exercised, as in a real posterior map.
"""
from __future__ import annotations

import argparse
import sys
import time

import common

LOW, HIGH = 1.0 / 100.0, 1.0 / 0.1


def params(height, width, seed=0):
    import numpy as np

    rng = np.random.default_rng(seed)
    loc = rng.uniform(LOW, HIGH, (height, width)).astype(np.float32)
    scale = np.exp(rng.uniform(np.log(1e-3), np.log(3.0), (height, width))).astype(np.float32)
    return loc, scale


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="160x48 maps, 3 repeats")
    ap.add_argument("--out", default=None)
    ap.add_argument("--samples", type=int, default=10)
    args = ap.parse_args(argv)
    common.setup_jax()
    t_start = time.perf_counter()

    import jax
    import jax.numpy as jnp
    import numpy as np
    import scipy.stats

    from jaxdepth import truncnorm

    h, w = (48, 160) if args.quick else (192, 640)
    s = args.samples
    repeats = 3 if args.quick else 7
    loc_np, scale_np = params(h, w)
    loc, scale = jnp.asarray(loc_np), jnp.asarray(scale_np)
    key = jax.random.key(0)
    n = s * h * w

    def ours(key, loc, scale):
        return truncnorm.sample(key, loc, scale, LOW, HIGH, s)

    def ours_grad(key, loc, scale):
        f = lambda l, sc: jnp.sum(truncnorm.sample(key, l, sc, LOW, HIGH, s))  # noqa: E731
        return jax.value_and_grad(f, argnums=(0, 1))(loc, scale)

    def jax_tn(key, loc, scale):
        a, b = (LOW - loc) / scale, (HIGH - loc) / scale
        z = jax.random.truncated_normal(key, a, b, (s, h, w), jnp.float32)
        return loc + scale * z

    rows = []
    outputs = {}
    for name, fn in (("jaxdepth.truncnorm.sample", ours),
                     ("jaxdepth.truncnorm.sample value+grad", ours_grad),
                     ("jax.random.truncated_normal", jax_tn)):
        compiled, info = common.compile_timed(jax.jit(fn), key, loc, scale)
        t = common.time_calls(lambda: compiled(key, loc, scale), warmup=1, repeats=repeats)
        out = compiled(key, loc, scale)
        x = np.asarray(out[0] if isinstance(out, tuple) else out)
        if name.endswith("grad"):
            x = None
        else:
            outputs[name] = x
        rows.append({"impl": name, "samples": n, "samples_per_s": n / t["median_s"],
                     **t, "compile_s": info["compile_s"],
                     "outside_or_nonfinite": None if x is None else
                     int(np.sum(~np.isfinite(x) | (x < LOW) | (x > HIGH)))})

    a, b = (LOW - loc_np) / scale_np, (HIGH - loc_np) / scale_np
    a64, b64 = a.astype(np.float64), b.astype(np.float64)
    rng = np.random.default_rng(0)

    def scipy_call():
        return scipy.stats.truncnorm.rvs(a64, b64, loc=loc_np.astype(np.float64),
                                         scale=scale_np.astype(np.float64), size=(s, h, w),
                                         random_state=rng)

    t = common.time_calls(scipy_call, warmup=1, repeats=max(1, repeats // 2))
    x = scipy_call()
    rows.append({"impl": "scipy.stats.truncnorm.rvs (float64)", "samples": n,
                 "samples_per_s": n / t["median_s"], **t, "compile_s": None,
                 "outside_or_nonfinite": int(np.sum(~np.isfinite(x) | (x < LOW) | (x > HIGH)))})
    base = rows[0]["median_s"]
    for r in rows:
        r["time_vs_jaxdepth"] = r["median_s"] / base
    payload = {"benchmark": "truncnorm", "quick": args.quick, "env": common.environment(),
               "shape": [s, h, w], "bounds": [LOW, HIGH],
               "columns": ["impl", "samples", "samples_per_s", "median_s", "min_s", "max_s",
                           "compile_s", "time_vs_jaxdepth", "outside_or_nonfinite"],
               "rows": rows,
               "notes": ["time_vs_jaxdepth: median time / median time of "
                         "jaxdepth.truncnorm.sample in the same process (the comparable part)"],
               "wall_s": time.perf_counter() - t_start, "peak_rss_bytes": common.peak_rss_bytes()}
    print(f"truncated-normal sampling, S={s} x {h}x{w} = {n:,} samples")
    print(common.format_table(payload["columns"], rows))
    print("wrote", common.write_result("truncnorm", payload, args.out))


if __name__ == "__main__":
    sys.exit(main())
