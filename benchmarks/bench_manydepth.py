"""ManyDepth (--method manydepth) next to Monodepth2: train step and 2-frame inference.

  .venv/bin/python benchmarks/bench_manydepth.py [--quick] [--out DIR] [--batch 1,2]
      [--num_depth_bins 96]

Rows, each configuration in a fresh process (peak RSS per configuration):
- `train_step`: the full jitted step of `make_train_step` (fwd + bwd + optimiser) for
  monodepth2 and manydepth at each batch size (frames 0 / -1 / +1, 4 scales, ResNet-18;
  manydepth adds the multi-frame network with its D-hypothesis cost volume, the teacher and
  the consistency loss; its optimiser is the method's own, Adam + the freeze mask).
- `inference`: depth for one image, batch 1: monodepth2's single-frame `_predict_fn`,
  manydepth's single-frame teacher (`_predict_fn`, the sequence-start fallback) and its
  2-frame `_predict_multi_fn` (pose net + cost volume + multi-frame network), device-resident
  inputs, outputs block_until_ready-ed.
State and variables are filled by `common.fill_like` (the adaptive range set to the
initial 0.1 .. 10 m); timings do not depend on the values. Compile time is reported apart.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import common


def make_config(method, batch, height, width, num_depth_bins):
    from jaxdepth import config

    return config.validate(config.replace(
        config.Config(), data=dict(dataset="synthetic", height=height, width=width),
        optim=dict(batch_size=batch), loss=dict(method=method),
        multiframe=dict(num_depth_bins=num_depth_bins)))


def _fix_bins(batch_stats):
    """fill_like draws the adaptive range at random; use the initial one."""
    import jax.numpy as jnp

    if "min_depth_bin" in batch_stats:
        batch_stats = {**batch_stats, "min_depth_bin": jnp.float32(0.1),
                       "max_depth_bin": jnp.float32(10.0),
                       "num_updates": jnp.zeros((), jnp.int32)}
    return batch_stats


def child_train(args):
    common.setup_jax()
    import jax

    from bench_train_step import filled_state, synthetic_batch
    from jaxdepth.training import step
    from jaxdepth import methods

    cfg = make_config(args.method, args.batch, args.height, args.width, args.num_depth_bins)
    method = methods.get(cfg)
    optimizer, _ = method.make_optimizer(cfg, steps_per_epoch=1000)
    mesh = step.make_mesh()
    batch = step.put_batch(synthetic_batch(cfg), mesh)
    state = filled_state(method.model, optimizer, batch, mesh)
    state["batch_stats"] = jax.device_put(_fix_bins(state["batch_stats"]),
                                          step.shardings(mesh)[0])
    fn = step.make_train_step(method.model, method.objective, optimizer, mesh)
    key = jax.random.key(0)
    compiled, info = common.compile_timed(fn, state, batch, key)
    holder = {"state": state}

    def one():
        holder["state"], metrics = compiled(holder["state"], batch, key)
        return metrics

    t = common.time_calls(one, warmup=2, repeats=args.repeats, budget_s=args.budget_s)
    row = {"what": "train_step", "method": args.method, "batch": args.batch,
           "image": f"{args.width}x{args.height}", **t,
           "images_per_s": args.batch / t["median_s"],
           "compile_s": info["lower_s"] + info["compile_s"],
           "gflops": (info["xla_flops"] or 0) / 1e9 or None,
           "peak_rss_gib": common.gib(common.peak_rss_bytes()),
           "device_peak_gib": common.gib(common.device_peak_bytes())}
    common.child_result({"rows": [row], "env": common.environment()})


def inference_calls(method_name, height, width, num_depth_bins):
    """[(label, jitted fn, args)] of batch-1 inference with filled variables: '1 frame'
    (`_predict_fn`) and, for a multi-frame method, '2 frames' (`_predict_multi_fn`)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from bench_train_step import synthetic_batch
    from jaxdepth import methods

    cfg = make_config(method_name, 1, height, width, num_depth_bins)
    method = methods.get(cfg)
    batch = synthetic_batch(cfg)
    abstract = jax.eval_shape(lambda b: method.model.init(jax.random.key(0), b, train=False),
                              batch)
    variables = common.fill_like(abstract)
    variables["batch_stats"] = _fix_bins(variables["batch_stats"])
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.random((1, height, width, 3), np.float32))
    prev = jnp.asarray(rng.random((1, height, width, 3), np.float32))
    fns = [("1 frame", jax.jit(method._predict_fn), (variables, x))]
    if getattr(method, "multiframe", False):
        fns.append(("2 frames", jax.jit(method._predict_multi_fn),
                    (variables, x, prev, jnp.asarray(batch.K))))
    return fns


def child_infer(args):
    common.setup_jax()
    rows = []
    for label, fn, fargs in inference_calls(args.method, args.height, args.width,
                                            args.num_depth_bins):
        compiled, info = common.compile_timed(fn, *fargs)
        t = common.time_calls(lambda: compiled(*fargs), warmup=2, repeats=args.repeats)
        rows.append({"what": f"inference, {label}", "method": args.method, "batch": 1,
                     "image": f"{args.width}x{args.height}", **t,
                     "images_per_s": 1.0 / t["median_s"],
                     "compile_s": info["lower_s"] + info["compile_s"],
                     "gflops": (info["xla_flops"] or 0) / 1e9 or None,
                     "peak_rss_gib": common.gib(common.peak_rss_bytes())})
    common.child_result({"rows": rows, "env": common.environment()})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="64x192, batch 1, 16 hypotheses")
    ap.add_argument("--out", default=None)
    ap.add_argument("--batch", default=None, help="comma list of train batch sizes")
    ap.add_argument("--num_depth_bins", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--budget_s", type=float, default=60.0)
    ap.add_argument("--timeout_s", type=float, default=1500.0, help="per configuration")
    ap.add_argument("--child", default="", help=argparse.SUPPRESS)
    ap.add_argument("--method", default="manydepth", help=argparse.SUPPRESS)
    ap.add_argument("--height", type=int, default=192, help=argparse.SUPPRESS)
    ap.add_argument("--width", type=int, default=640, help=argparse.SUPPRESS)
    ap.add_argument("--batch_size", type=int, default=1, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        args.batch = args.batch_size
        return child_train(args) if args.child == "train" else child_infer(args)

    t_start = time.perf_counter()
    h, w = (64, 192) if args.quick else (192, 640)
    bins = args.num_depth_bins or (16 if args.quick else 96)
    batches = [int(b) for b in (args.batch or ("1" if args.quick else "1,4")).split(",")]
    repeats = args.repeats or (3 if args.quick else 5)
    jobs = [("infer", m, 1) for m in ("monodepth2", "manydepth")]
    jobs += [("train", m, b) for b in batches for m in ("monodepth2", "manydepth")]
    rows, env, notes = [], None, []
    for kind, method, b in jobs:
        res = common.run_isolated(os.path.abspath(__file__), [
            kind, "--method", method, "--height", str(h), "--width", str(w),
            "--batch_size", str(b), "--num_depth_bins", str(bins), "--repeats", str(repeats),
            "--budget_s", str(args.budget_s)], timeout_s=args.timeout_s)
        if "error" in res:
            rows.append({"what": kind, "method": method, "batch": b, "skipped": res["error"]})
            notes.append(f"{kind} {method}:{b}: {res['error']}")
            continue
        env = env or res.get("env")
        rows.extend(res["rows"])
        print(f"  {kind} {method}:{b}: done in {res['process_wall_s']:.0f} s", flush=True)
    ref = {(r["what"].split(",")[0], r["batch"]): r for r in rows
           if r.get("method") == "monodepth2" and "median_s" in r}
    for r in rows:
        m = ref.get((r.get("what", "").split(",")[0], r.get("batch")))
        if m and "median_s" in r:
            r["time_vs_monodepth2"] = r["median_s"] / m["median_s"]
    payload = {"benchmark": "manydepth", "quick": args.quick, "num_depth_bins": bins,
               "env": env or common.environment(jax_info=False), "image": [h, w],
               "columns": ["what", "method", "batch", "image", "median_s", "min_s", "max_s",
                           "images_per_s", "time_vs_monodepth2", "compile_s", "gflops",
                           "peak_rss_gib", "skipped"],
               "rows": rows, "notes": notes, "wall_s": time.perf_counter() - t_start}
    print(f"manydepth ({bins} hypotheses) vs monodepth2, {w}x{h}")
    print(common.format_table(payload["columns"], rows))
    print("wrote", common.write_result("manydepth", payload, args.out))
    return 0 if any("median_s" in r for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
