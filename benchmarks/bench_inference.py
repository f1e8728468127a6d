"""Inference: depth for one 640x192 image, batch 1, with each method's jitted `_predict_fn`.

  .venv/bin/python benchmarks/bench_inference.py [--quick] [--out DIR] [--methods monodepth2,vdn]

Rows per method (each in its own process, so peak RSS is that method's):
- `device`: the AOT-compiled predict function on a device-resident image, outputs
  block_until_ready-ed (the network alone);
- `numpy in/out`: what `Method.predict` does for a user: numpy image in, device put, predict,
  every output map back to numpy.
monodepth2 returns disp + depth; vdn also draws `num_test_samples` = 100 posterior samples for
the per-pixel depth variance (its uncertainty) and evaluates the depth mode (VDN Eq. 8).
Parameters are filled by `common.fill_like` (timing does not depend on their values).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import common


def child(args):
    common.setup_jax()
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxdepth import config
    from jaxdepth import methods

    cfg = config.validate(config.replace(config.Config(), data=dict(height=args.height,
                                                                    width=args.width),
                                         optim=dict(batch_size=1),
                                         loss=dict(method=args.method)))
    method = methods.get(cfg)
    image = np.random.default_rng(0).random((1, args.height, args.width, 3), np.float32)
    # The variables of a trained model: those `model.init` creates from a training batch.
    from bench_train_step import synthetic_batch

    abstract = jax.eval_shape(lambda b: method.model.init(jax.random.key(0), b, train=False),
                              synthetic_batch(cfg))
    variables = common.fill_like(abstract)
    x = jnp.asarray(image)
    compiled, info = common.compile_timed(jax.jit(method._predict_fn), variables, x)
    dev = common.time_calls(lambda: compiled(variables, x), warmup=2, repeats=args.repeats)

    def end_to_end():
        out = compiled(variables, jnp.asarray(image))
        return {k: np.asarray(v) for k, v in out.items()}

    e2e = common.time_calls(end_to_end, warmup=1, repeats=args.repeats)
    rows = []
    for what, t in (("device", dev), ("numpy in/out", e2e)):
        rows.append({"method": args.method, "what": what, "image": f"{args.width}x{args.height}",
                     "batch": 1, **t, "images_per_s": 1.0 / t["median_s"],
                     "compile_s": info["lower_s"] + info["compile_s"],
                     "gflops_per_image": (info["xla_flops"] or 0) / 1e9 or None,
                     "outputs": sorted(end_to_end())})
    common.child_result({"rows": rows, "env": common.environment()})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="192x64, monodepth2 only")
    ap.add_argument("--out", default=None)
    ap.add_argument("--methods", default=None, help="comma list (default monodepth2,vdn)")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--timeout_s", type=float, default=900.0)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--method", default="monodepth2", help=argparse.SUPPRESS)
    ap.add_argument("--height", type=int, default=192, help=argparse.SUPPRESS)
    ap.add_argument("--width", type=int, default=640, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child(args)
    t_start = time.perf_counter()
    h, w = (64, 192) if args.quick else (192, 640)
    names = (args.methods or ("monodepth2" if args.quick else "monodepth2,vdn")).split(",")
    repeats = args.repeats or (5 if args.quick else 20)
    rows, env, errors = [], None, []
    for name in names:
        res = common.run_isolated(os.path.abspath(__file__), [
            "--method", name, "--height", str(h), "--width", str(w),
            "--repeats", str(repeats)], timeout_s=args.timeout_s)
        if "error" in res:
            errors.append(f"{name}: {res['error']}")
            rows.append({"method": name, "skipped": res["error"]})
            continue
        env = env or res["env"]
        for r in res["rows"]:
            r["peak_rss_gib"] = common.gib(res["peak_rss_bytes"])
        rows.extend(res["rows"])
    payload = {"benchmark": "inference", "quick": args.quick,
               "env": env or common.environment(jax_info=False), "image": [h, w],
               "columns": ["method", "what", "image", "median_s", "min_s", "max_s",
                           "images_per_s", "compile_s", "gflops_per_image", "peak_rss_gib",
                           "skipped"],
               "rows": rows, "errors": errors, "wall_s": time.perf_counter() - t_start}
    print(f"inference, batch 1, {w}x{h}")
    print(common.format_table(payload["columns"], rows))
    print("wrote", common.write_result("inference", payload, args.out))
    return 1 if errors and not any("median_s" in r for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
