"""Layer-level formulations of the train step's convolutions and max pooling, timed side by
side in one process (interleaved calls, medians), each checked against XLA's own result.

  .venv/bin/python benchmarks/bench_layers.py [--quick] [--out DIR]
      [--sections pool,weight_grad,conv_matmul,step,step_kernel] [--reps 9] [--step_reps 8]

Sections:
- **pool**: ResNet's 3x3 / 2 max pooling, forward + backward: `flax.linen.max_pool` (XLA's
  select-and-scatter gradient, which its CPU backend expands into a variadic reduce-window
  with four int32 index maps and a scatter) against `jaxdepth.models.layers.max_pool` (the
  gradient tap by tap). The gradients must be equal bit for bit.
- **weight_grad**: the kernel gradient of one convolution: XLA's (a convolution whose
  "batch" is the input channels and whose contraction depth per tap is the batch size)
  against im2col, the kh * kw strided slices of the padded input concatenated into patches
  and one dot with the output gradient, and against `jaxdepth.kernels.conv_weight_grad`
  (the native kernel of ``--conv_weight_grad=kernel``; layers with a multiple of 16 output
  channels, when the kernel can be built). Must agree to float32 rounding (1e-4 relative).
- **conv_matmul**: a whole convolution, forward and both gradients: XLA's convolution against
  patches @ kernel (what `layers.small_input_conv` does below the kernel's area), whose
  backward pass is two dots and the slices' transposes.
- **step**: the Monodepth2 train step of bench_train_step.py (ResNet-18 depth and pose
  encoders, three max pools) compiled twice in this process, with `nn.max_pool` and with
  `layers.max_pool`, called alternately; the ratio per pair.
- **step_kernel**: the same step compiled with XLA's kernel gradients and with
  ``--conv_weight_grad=kernel``, called alternately; the ratio per pair.

Shapes: the step's layers at 64x192, batch 8 (`--quick`, the demo's size) or 640x192,
batch 4. Reported as milliseconds and ratios against XLA's formulation; nothing is asserted
beyond the agreement checks (exit 1 when one fails).
"""
from __future__ import annotations

import argparse
import sys
import time

import common

# (input NHWC, kernel, stride, padding, output channels): encoder stem and stages, and the
# decoder's reflection-padded 3x3 convolutions (padding 0 on the padded map).
LAYERS_QUICK = [
    ((8, 64, 192, 6), 7, 2, 3, 64), ((8, 16, 48, 64), 3, 1, 1, 64),
    ((8, 16, 48, 64), 3, 2, 1, 128), ((8, 8, 24, 128), 3, 1, 1, 128),
    ((8, 4, 12, 256), 3, 1, 1, 256), ((8, 2, 6, 512), 3, 1, 1, 512),
    ((8, 6, 14, 512), 3, 1, 0, 256), ((8, 34, 98, 96), 3, 1, 0, 32),
    ((8, 66, 194, 32), 3, 1, 0, 16),
]
LAYERS_FULL = [
    ((4, 192, 640, 6), 7, 2, 3, 64), ((4, 48, 160, 64), 3, 1, 1, 64),
    ((4, 48, 160, 64), 3, 2, 1, 128), ((4, 24, 80, 128), 3, 1, 1, 128),
    ((4, 12, 40, 256), 3, 1, 1, 256), ((4, 6, 20, 512), 3, 1, 1, 512),
    ((4, 14, 42, 512), 3, 1, 0, 256), ((4, 98, 322, 96), 3, 1, 0, 32),
    ((4, 194, 642, 32), 3, 1, 0, 16),
]
POOL_QUICK = [(8, 32, 96, 64)]
POOL_FULL = [(4, 96, 320, 64)]


def _interleaved(calls, reps):
    """{name: [seconds]}: each call once per repetition, in turn, after one warm-up each."""
    import jax

    for f in calls.values():
        jax.block_until_ready(f())
    times = {name: [] for name in calls}
    for _ in range(reps):
        for name, f in calls.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f())
            times[name].append(time.perf_counter() - t0)
    return times


def _row(label, times, base):
    import numpy as np

    med = {k: float(np.median(v)) for k, v in times.items()}
    row = {"case": label}
    for k, v in med.items():
        row[f"{k}_ms"] = 1e3 * v
        if k != base:
            row[f"{k}_vs_{base}"] = v / med[base]
    return row


def xla_max_pool(x, size=3, stride=2, pad=1):
    """`flax.linen.max_pool` with `layers.max_pool`'s signature (XLA's select-and-scatter
    gradient)."""
    from flax import linen as nn

    return nn.max_pool(x, (size, size), strides=(stride, stride),
                       padding=((pad, pad), (pad, pad)))


def _conv_fns(kernel, stride, pad):
    import jax
    import jax.numpy as jnp
    from jax import lax

    from jaxdepth import kernels
    from jaxdepth.models.layers import conv_patches, patch_matmul_conv

    dn = ("NHWC", "HWIO", "NHWC")

    def xla_conv(x, w):
        return lax.conv_general_dilated(x, w, (stride, stride), ((pad, pad), (pad, pad)),
                                        dimension_numbers=dn)

    def patch_conv(x, w):
        return patch_matmul_conv(x, w, (stride, stride), ((pad, pad), (pad, pad)))

    def wgrad_xla(x, w, dy):
        return jax.vjp(lambda k: xla_conv(x, k), w)[1](dy)[0]

    def wgrad_im2col(x, w, dy):
        p = conv_patches(x, (kernel, kernel), (stride, stride), ((pad, pad), (pad, pad)))
        return lax.dot_general(p, dy, (((0, 1, 2), (0, 1, 2)), ((), ()))).reshape(w.shape)

    def wgrad_kernel(x, w, dy):
        return kernels.conv_weight_grad(x, dy, (kernel, kernel), (stride, stride), (pad, pad))

    def full(conv):
        def value_and_grads(x, w):
            y, vjp = jax.vjp(conv, x, w)
            return vjp(jnp.sin(y))
        return value_and_grads

    return (xla_conv, wgrad_xla, wgrad_im2col, wgrad_kernel, full(xla_conv),
            full(patch_conv))


def _rel_err(a, b):
    import numpy as np

    a, b = np.asarray(a), np.asarray(b)
    return float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-30))


def section_pool(shapes, reps):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxdepth.models.layers import max_pool

    rows, ok = [], True
    for shape in shapes:
        rng = np.random.default_rng(0)
        x = jnp.asarray(np.maximum(rng.standard_normal(shape), 0), jnp.float32)  # ReLU ties
        g = jnp.asarray(rng.standard_normal(jax.eval_shape(xla_max_pool, x).shape),
                        jnp.float32)
        fns = {name: jax.jit(lambda v, g, f=f: jax.vjp(f, v)[1](g)[0])
               for name, f in (("xla", xla_max_pool), ("tapwise", max_pool))}
        equal = bool(np.array_equal(fns["xla"](x, g), fns["tapwise"](x, g)))
        ok &= equal
        row = _row("x".join(map(str, shape)),
                   _interleaved({k: (lambda f=f: f(x, g)) for k, f in fns.items()}, reps),
                   "xla")
        row["grads_bit_equal"] = equal
        rows.append(row)
    return rows, ok


def section_convs(layers, reps, which):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxdepth import kernels

    rows, ok = [], True
    with_kernel = kernels.load()
    if which == "weight_grad" and not with_kernel:
        print(f"  weight_grad: no kernel column ({kernels.load_error()})", flush=True)
    for shape, kernel, stride, pad, cout in layers:
        rng = np.random.default_rng(0)
        x = jnp.asarray(rng.standard_normal(shape), jnp.float32)
        w = jnp.asarray(rng.standard_normal((kernel, kernel, shape[-1], cout)) * 0.05,
                        jnp.float32)
        conv, wg_xla, wg_im2col, wg_kernel, full_xla, full_patch = _conv_fns(kernel, stride,
                                                                              pad)
        label = f"{'x'.join(map(str, shape))} k{kernel} s{stride} p{pad} -> {cout}"
        if which == "weight_grad":
            dy = jnp.asarray(rng.standard_normal(jax.eval_shape(conv, x, w).shape),
                             jnp.float32)
            fns = {"xla": jax.jit(wg_xla), "im2col": jax.jit(wg_im2col)}
            if with_kernel and cout % 16 == 0:
                fns["kernel"] = jax.jit(wg_kernel)
            ref = fns["xla"](x, w, dy)
            err = max(_rel_err(ref, f(x, w, dy)) for f in fns.values())
            fwd = jax.jit(conv)
            calls = {k: (lambda f=f: f(x, w, dy)) for k, f in fns.items()}
            calls["forward"] = lambda: fwd(x, w)
        else:
            fns = {"xla": jax.jit(full_xla), "patch_matmul": jax.jit(full_patch)}
            err = max(_rel_err(a, b) for a, b in zip(fns["xla"](x, w),
                                                     fns["patch_matmul"](x, w)))
            calls = {k: (lambda f=f: f(x, w)) for k, f in fns.items()}
        row = _row(label, _interleaved(calls, reps), "xla")
        row["max_rel_err"] = err
        ok &= err < 1e-4
        rows.append(row)
        print(f"  {which}: {label} done", flush=True)
    return rows, ok


def section_step(height, width, batch, reps):
    import numpy as np

    import bench_train_step as bts
    import jaxdepth.models.resnet as resnet

    tapwise = resnet.max_pool
    calls = {}
    try:
        for name, pool in (("xla", xla_max_pool), ("tapwise", tapwise)):
            resnet.max_pool = pool
            calls[name] = bts.compiled_step_call(
                bts.make_config("monodepth2", batch, height, width))[0]
    finally:
        resnet.max_pool = tapwise
    return [_step_pair_row(calls, "tapwise", height, width, batch, reps)]


def section_step_kernel(height, width, batch, reps):
    import bench_train_step as bts

    calls = {name: bts.compiled_step_call(bts.make_config(label, batch, height, width))[0]
             for name, label in (("xla", "monodepth2"), ("kernel", "monodepth2+kernel"))}
    return [_step_pair_row(calls, "kernel", height, width, batch, reps)]


def _step_pair_row(calls, other, height, width, batch, reps):
    """The row of two compiled steps ("xla" and `other`) called alternately `reps` times:
    medians and the per-pair ratio other / xla."""
    import numpy as np

    times = _interleaved(calls, reps)
    ratios = [a / b for a, b in zip(times[other], times["xla"])]
    row = _row(f"monodepth2 step {width}x{height} batch {batch}", times, "xla")
    row.update(pair_ratio_median=float(np.median(ratios)), pair_ratio_min=min(ratios),
               pair_ratio_max=max(ratios))
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="64x192, batch 8 (the demo's size)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--sections", default="pool,weight_grad,conv_matmul,step")
    ap.add_argument("--reps", type=int, default=9)
    ap.add_argument("--step_reps", type=int, default=8)
    args = ap.parse_args(argv)
    common.setup_jax()
    t_start = time.perf_counter()
    layers = LAYERS_QUICK if args.quick else LAYERS_FULL
    height, width, batch = (64, 192, 8) if args.quick else (192, 640, 4)
    sections = args.sections.split(",")
    unknown = set(sections) - {"pool", "weight_grad", "conv_matmul", "step", "step_kernel"}
    if unknown:
        ap.error(f"--sections: unknown {sorted(unknown)}")
    results, ok = {}, True
    peak_before = common.matmul_peak()
    for name in sections:
        if name == "pool":
            rows, good = section_pool(POOL_QUICK if args.quick else POOL_FULL, args.reps)
        elif name == "step":
            rows, good = section_step(height, width, batch, args.step_reps), True
        elif name == "step_kernel":
            rows, good = section_step_kernel(height, width, batch, args.step_reps), True
        else:
            rows, good = section_convs(layers, args.reps, name)
        ok &= good
        results[name] = rows
        print(f"\n{name}:")
        print(common.format_table(sorted({k for r in rows for k in r},
                                         key=lambda k: (k != "case", k)), rows))
    payload = {"benchmark": "layers", "quick": args.quick, "env": common.environment(),
               "matmul_peak_before": peak_before, "matmul_peak_after": common.matmul_peak(),
               "sections": results, "agree": ok, "wall_s": time.perf_counter() - t_start}
    print("wrote", common.write_result("layers", payload, args.out))
    if not ok:
        print("bench_layers: a formulation disagreed with XLA's result (see the table)",
              file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
