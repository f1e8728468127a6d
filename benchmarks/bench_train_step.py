"""The full jitted train step (`jaxdepth.training.step.make_train_step`) of each method.

  .venv/bin/python benchmarks/bench_train_step.py [--quick] [--out DIR]
      [--configs monodepth2:1,monodepth2:4,vdn:1 ...] [--skip_batch12] [--cpu_devices N]

Per configuration, in a fresh process (so peak RSS is that configuration's): the method from
`jaxdepth.methods.get(cfg)` (ResNet-18 depth and pose nets, frames 0 / -1 / +1,
4 scales, Adam), its state from `step.init_state`, the step from `make_train_step` on the
one-axis data mesh, AOT-compiled on a synthetic batch (random frames; the network and the
loss cost the same whatever the pixels are). Reported: seconds per step (median, min, max
over the timed steps after 2 warm-up steps, the PyTorch reference's protocol), images / s,
init and compile seconds, peak RSS, XLA's flop count for one step and the GFLOP/s it
implies, against the best of 5 jitted 2048^3 fp32 matmuls measured in the same process
right after the steps (the machine's peak under the load of that moment).

Methods: monodepth2; vdn (S = 10, the default VampPrior with K = 20 pseudo-images at the
training size); vdn_fixed (S = 10, the fixed TN(0.5, 2) prior: the sample path alone, the
cost the PyTorch "VDN-style" reference measures); vdn_fixed_remat (the same with
--sample_batch 1: `lax.map` over the rematerialised per-sample loss); planes (4-channel input, Normal-to-Depth
head, continuous superpixel smoothness, normal loss; superpixels a grid of 16x16 blocks).
A method that `methods.available()` does not list is skipped with a note.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import common

FULL = ["monodepth2:1", "monodepth2:2", "monodepth2:4", "monodepth2:12",
        "vdn_fixed:1", "vdn_fixed:2", "vdn_fixed:4", "vdn:1", "planes:1", "planes:4"]
QUICK = ["monodepth2:1", "monodepth2:2", "vdn_fixed:1", "vdn:1", "planes:1"]
# method label -> (registered method, config overrides)
METHODS = {
    "monodepth2": ("monodepth2", {}),
    "vdn": ("vdn", {"vdn": {"num_samples": 10, "prior": "vamp"}}),
    "vdn_fixed": ("vdn", {"vdn": {"num_samples": 10, "prior": "fixed"}}),
    "vdn_fixed_remat": ("vdn", {"vdn": {"num_samples": 10, "prior": "fixed",
                                        "sample_batch": 1}}),
    "planes": ("planes", {}),
}


def make_config(label, batch, height, width):
    """The method's config; a label ending in "+kernel" (e.g. monodepth2+kernel) also sets
    --conv_weight_grad=kernel."""
    from jaxdepth import config

    base, _, extra = label.partition("+")
    name, overrides = METHODS[base]
    if extra == "kernel":
        overrides = {**overrides, "model": {"conv_weight_grad": "kernel"}}
    cfg = config.replace(config.Config(), data=dict(dataset="synthetic", height=height,
                                                    width=width),
                         optim=dict(batch_size=batch), loss=dict(method=name))
    if overrides:
        cfg = config.replace(cfg, **overrides)
    return config.validate(cfg)


def synthetic_batch(cfg, seed=0):
    """A Batch of the loader's shapes: 3 frames, 3-level pyramid, K, grid superpixels."""
    import cv2
    import numpy as np

    from jaxdepth.data.batch import Batch
    from jaxdepth.data.calib import normalised_intrinsics

    b, h, w = cfg.optim.batch_size, cfg.data.height, cfg.data.width
    f = len(cfg.data.frame_ids)
    rng = np.random.default_rng(seed)
    images = rng.random((b, f, h, w, 3), dtype=np.float32)
    pyramid, level = [], images[:, 0]
    for _ in range(3):
        level = np.stack([cv2.resize(x, (x.shape[1] // 2, x.shape[0] // 2),
                                     interpolation=cv2.INTER_AREA) for x in level])
        pyramid.append(level)
    K = np.broadcast_to(normalised_intrinsics(w, h).astype(np.float32), (b, 3, 3)).copy()
    fields = dict(images=images, images_aug=images.copy(), K=K, pyramid=tuple(pyramid))
    if cfg.loss.method == "planes":
        yy, xx = np.mgrid[0:h, 0:w]
        ids = (yy // 16) * ((w + 15) // 16) + xx // 16
        fields["superpixels"] = np.broadcast_to(ids.astype(np.int32), (b, h, w)).copy()
    return Batch(**fields)


def filled_state(model, optimizer, batch, mesh):
    """A state of exactly `step.abstract_state`'s structure, shapes and shardings, filled by
    `common.fill_like` (no `model.init` compile) with Adam's state from `optimizer.init`.
    --real_init uses `step.init_state` instead; the step's cost is the same."""
    import jax
    import jax.numpy as jnp

    from jaxdepth.training import step

    abstract = step.abstract_state(model, optimizer, batch, mesh)
    params = common.fill_like(abstract["params"])
    stats = common.fill_like(abstract["batch_stats"])
    repl = step.shardings(mesh)[0]
    opt_state = jax.jit(optimizer.init, out_shardings=repl)(params)
    return {"params": params, "batch_stats": stats, "opt_state": opt_state,
            "step": jax.device_put(jnp.zeros((), jnp.int32), repl)}


def compiled_step_call(cfg):
    """(one_step, compiled, compile info): the method's train step compiled for a filled state,
    one device-resident synthetic batch and a fixed key; each one_step() runs it once, carrying
    the state, and returns the metrics (what profile_step.py and compare_pytorch.py time)."""
    import jax

    from jaxdepth.training import step
    from jaxdepth import methods

    method = methods.get(cfg)
    optimizer, _ = methods.make_optimizer(cfg, steps_per_epoch=1000)
    mesh = step.make_mesh()
    batch = step.put_batch(synthetic_batch(cfg), mesh)
    key = jax.random.key(0)
    holder = {"state": filled_state(method.model, optimizer, batch, mesh)}
    train_step = step.make_train_step(method.model, method.objective, optimizer, mesh,
                                      conv_weight_grad=cfg.model.conv_weight_grad == "kernel")
    compiled, info = common.compile_timed(train_step, holder["state"], batch, key)

    def one_step():
        holder["state"], metrics = compiled(holder["state"], batch, key)
        return metrics

    return one_step, compiled, info


def child(args):
    common.setup_jax()
    import jax
    import jax.numpy as jnp

    if args.cpu_devices > 1:   # before the first device query: the mesh spans them all
        jax.config.update("jax_num_cpu_devices", args.cpu_devices)

    from jaxdepth.training import step
    from jaxdepth import methods

    label, batch_size = args.config.split(":")
    row = {"config": args.config, "method": label, "batch": int(batch_size),
           "image": f"{args.width}x{args.height}", "cpu_devices": args.cpu_devices}
    name = METHODS[label.partition("+")[0]][0]
    if name not in methods.available():
        row["skipped"] = f"method {name!r} not registered (available: {methods.available()})"
        return common.child_result({"row": row, "env": common.environment()})
    cfg = make_config(label, int(batch_size), args.height, args.width)
    method = methods.get(cfg)
    optimizer, _ = methods.make_optimizer(cfg, steps_per_epoch=1000)
    mesh = step.make_mesh()
    batch = step.put_batch(synthetic_batch(cfg), mesh)
    key = jax.random.key(0)
    t0 = time.perf_counter()
    if args.real_init:
        state = step.init_state(method.model, optimizer, key, batch, mesh)
    else:
        state = filled_state(method.model, optimizer, batch, mesh)
    row["init_s"] = time.perf_counter() - t0
    row["init"] = "step.init_state" if args.real_init else "filled abstract_state"
    train_step = step.make_train_step(method.model, method.objective, optimizer, mesh,
                                      conv_weight_grad=cfg.model.conv_weight_grad == "kernel")
    compiled, info = common.compile_timed(train_step, state, batch, key)
    row.update(compile_s=info["lower_s"] + info["compile_s"], xla_flops=info["xla_flops"],
               xla_temp_gib=common.gib(info["xla_temp_bytes"]))
    available = None
    try:
        import psutil
        available = psutil.virtual_memory().available
    except ImportError:
        pass
    if available and info["xla_temp_bytes"] and info["xla_temp_bytes"] > 0.8 * available:
        row["skipped"] = (f"XLA temp {common.gib(info['xla_temp_bytes']):.1f} GiB > 80% of "
                          f"the {common.gib(available):.1f} GiB available")
        return common.child_result({"row": row, "env": common.environment()})
    holder = {"state": state}
    del state

    def one_step():
        holder["state"], metrics = compiled(holder["state"], batch, key)
        return metrics

    t = common.time_calls(one_step, warmup=2, repeats=args.repeats, budget_s=args.budget_s)
    metrics = jax.device_get(one_step())
    row.update(t)
    row["images_per_s"] = row["batch"] / t["median_s"]
    row["loss_finite"] = bool(jnp.isfinite(metrics["loss"]))
    row["peak_rss_gib"] = common.gib(common.peak_rss_bytes())
    row["device_peak_gib"] = common.gib(common.device_peak_bytes())   # GPU; None on CPU
    peak = common.matmul_peak()
    row["matmul_peak_gflops"] = peak["gflops_best"]
    if info["xla_flops"]:
        # XLA counts the flops of one device's share of a sharded step
        flops = info["xla_flops"] * args.cpu_devices
        row["gflops_per_step"] = flops / 1e9
        row["achieved_gflops"] = flops / t["median_s"] / 1e9
        row["fraction_of_peak"] = row["achieved_gflops"] / peak["gflops_best"]
    common.child_result({"row": row, "env": common.environment()})


def add_child_arguments(ap):
    """The hidden arguments the parent passes to each configuration's child process."""
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--config", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--height", type=int, default=192, help=argparse.SUPPRESS)
    ap.add_argument("--width", type=int, default=640, help=argparse.SUPPRESS)


def select_configs(spec, default):
    """--configs 'method:batch,...' (or the default list), each method checked."""
    configs = spec.split(",") if spec else list(default)
    for c in configs:
        if c.split(":")[0].partition("+")[0] not in METHODS:
            raise SystemExit(f"--configs: unknown method in {c!r} (use {', '.join(METHODS)})")
    return configs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="64x192, batch 1 and 2")
    ap.add_argument("--out", default=None)
    ap.add_argument("--configs", default=None,
                    help=f"comma list of method:batch (methods: {', '.join(METHODS)})")
    ap.add_argument("--skip_batch12", action="store_true")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--budget_s", type=float, default=60.0,
                    help="stop timing a configuration after this many seconds of steps")
    ap.add_argument("--timeout_s", type=float, default=1200.0, help="per configuration")
    ap.add_argument("--real_init", action="store_true",
                    help="initialise with step.init_state (compiles model.init: slow)")
    ap.add_argument("--cpu_devices", type=int, default=1,
                    help="split the host into this many CPU devices; the step's batch is "
                         "sharded over them (data parallel, as on several GPUs)")
    add_child_arguments(ap)
    args = ap.parse_args(argv)
    if args.child:
        return child(args)

    t_start = time.perf_counter()
    h, w = (64, 192) if args.quick else (192, 640)
    configs = select_configs(args.configs, QUICK if args.quick else FULL)
    if args.skip_batch12:
        configs = [c for c in configs if not c.endswith(":12")]
    uneven = [c for c in configs if int(c.split(":")[1]) % max(args.cpu_devices, 1)]
    if args.cpu_devices < 1 or uneven:
        raise SystemExit(f"--cpu_devices={args.cpu_devices}: must be >= 1 and divide every "
                         f"batch size" + (f" (not: {', '.join(uneven)})" if uneven else ""))
    repeats = args.repeats or (3 if args.quick else 5)
    rows, env, notes = [], None, []
    for c in configs:
        res = common.run_isolated(os.path.abspath(__file__), [
            "--config", c, "--height", str(h), "--width", str(w), "--repeats", str(repeats),
            "--budget_s", str(args.budget_s), "--cpu_devices", str(args.cpu_devices)]
            + (["--real_init"] if args.real_init else []),
            timeout_s=args.timeout_s)
        if "error" in res:
            rows.append({"config": c, "skipped": res["error"]})
            print(f"  {c}: {res['error']}", flush=True)
            continue
        env = env or res.get("env")
        rows.append(res["row"])
        print(f"  {c}: done in {res['process_wall_s']:.0f} s", flush=True)
    ref = {r["batch"]: r for r in rows if r.get("method") == "monodepth2" and "median_s" in r}
    for r in rows:
        m = ref.get(r.get("batch"))
        if m and "median_s" in r:
            r["time_vs_monodepth2"] = r["median_s"] / m["median_s"]
            r["rss_vs_monodepth2"] = r["peak_rss_gib"] / m["peak_rss_gib"]
        if r.get("skipped"):
            notes.append(f"{r['config']}: {r['skipped']}")
    if args.skip_batch12:
        notes.append("batch-12 configurations skipped (--skip_batch12)")
    payload = {"benchmark": "train_step", "quick": args.quick,
               "env": env or common.environment(jax_info=False), "image": [h, w],
               "columns": ["config", "median_s", "min_s", "max_s", "images_per_s", "compile_s",
                           "init_s", "peak_rss_gib", "gflops_per_step", "achieved_gflops",
                           "matmul_peak_gflops", "fraction_of_peak", "time_vs_monodepth2",
                           "rss_vs_monodepth2", "skipped"],
               "rows": rows, "notes": notes, "wall_s": time.perf_counter() - t_start}
    print(f"train step (fwd + bwd + Adam), {w}x{h}")
    print(common.format_table(payload["columns"], rows))
    print("wrote", common.write_result("train_step", payload, args.out))
    return 0 if any("median_s" in r for r in rows) or not rows else 1


if __name__ == "__main__":
    sys.exit(main())
