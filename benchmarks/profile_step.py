"""Where the train step's time goes: a `jax.profiler` trace of the compiled step, broken
down by kind of XLA operation and by the part of the model or loss that emitted it.

  .venv/bin/python benchmarks/profile_step.py [--quick] [--out DIR]
      [--configs monodepth2:4,vdn_fixed_remat:1 ...] [--steps 3] [--trace_dir DIR]
  .venv/bin/python benchmarks/profile_step.py --infer monodepth2,manydepth [...]

Per configuration, in a fresh process: the step of `bench_train_step.py` (same method,
state and synthetic batch), compiled ahead of time and warmed up, then `--steps` steps under
`jax.profiler.trace`. The trace (`*.xplane.pb`, readable by TensorBoard's profile plugin or
xprof; kept under --trace_dir) holds one event per executed XLA thunk on the CPU worker
threads. Each event is matched to its instruction in the compiled module's HLO text, which
gives
- the kind of operation, from the opcodes inside the fusion: convolution, dot, gather,
  scatter, reduce-window / select-and-scatter (pooling), reduce, transpose / copy (layout
  changes only), other elementwise fusions, while loops, other;
- forward / backward / update: backward when the op name has `transpose(` (JAX's name for
  the VJP), update when it comes from optax; else forward;
- the component: the Flax module path (`depth/encoder`, `depth/decoder`, `pose/...`) for
  network ops, else the innermost jaxdepth function on the op's stack trace
  (`photometric.py:ssim`, `geometry.py:bilinear_sample`, ...).

Reported: the traced wall time per step, the summed thunk time per step (across the worker
threads, so it can exceed the wall time when thunks run in parallel), and the share of thunk
time per kind, per phase and per component (top rows). Nothing is asserted.

`--infer METHODS` profiles inference instead, batch 1, with `bench_manydepth.py`'s
inputs and filled variables: the method's single-frame `_predict_fn`, or for a multi-frame
method (manydepth) its 2-frame `_predict_multi_fn` (pose, cost volume, network).
"""
from __future__ import annotations

import argparse
import collections
import glob
import os
import re
import sys
import tempfile
import time

import bench_train_step as bts
import common

QUICK = ["monodepth2:1"]
FULL = ["monodepth2:1", "monodepth2:4", "vdn_fixed_remat:1"]
# Thunk-executor bookkeeping on the worker threads, not work.
_WRAPPERS = ("ThunkExecutor::", "SlinkyThreadPool::")
KIND_ORDER = ["convolution", "dot", "scatter", "gather", "pooling", "reduce",
              "transpose/copy", "elementwise", "while", "other"]


# ---------------------------------------------------------------- HLO text

def _section(text, name):
    m = re.search(r"^" + name + r"\n(.*?)\n\s*\n", text, re.S | re.M)
    return m.group(1).splitlines() if m else []


def stack_frames(text):
    """frame id -> [(file, line, function), ...] innermost first, from the module's
    FileNames / FunctionNames / FileLocations / StackFrames tables (parent ids are printed
    one higher than the frame ids; 0 means none)."""
    def table(name):
        out = {}
        for line in _section(text, name):
            head, _, rest = line.strip().partition(" ")
            if head.isdigit():
                out[int(head)] = rest
        return out

    files = {k: v.strip('"') for k, v in table("FileNames").items()}
    funcs = {k: v.strip('"') for k, v in table("FunctionNames").items()}
    locs = {k: dict(re.findall(r"(\w+)=(\d+)", v)) for k, v in table("FileLocations").items()}
    frames = {k: dict(re.findall(r"(\w+)=(\d+)", v)) for k, v in table("StackFrames").items()}

    def chain(fid):
        out, seen = [], set()
        while fid in frames and fid not in seen:
            seen.add(fid)
            loc = locs.get(int(frames[fid].get("file_location_id", 0)), {})
            out.append((files.get(int(loc.get("file_name_id", 0)), "?"),
                        int(loc.get("line", 0)),
                        funcs.get(int(loc.get("function_name_id", 0)), "?")))
            fid = int(frames[fid].get("parent_frame_id", 0)) - 1
        return out

    return chain


_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")
_COMP = re.compile(r"^\s*(?:ENTRY\s+)?%?([\w.\-]+)\s*(?:\(.*\))?.*\{\s*$")


def parse_hlo(text):
    """{instruction name: {"opcode", "calls", "op_name", "frame"}} over all computations,
    and {computation name: set of opcodes in it (following nested calls)}."""
    instrs, comps, current, meta = {}, collections.defaultdict(set), None, {}
    conv_shape = {}
    calls_of = collections.defaultdict(set)
    for line in text.splitlines():
        if line.startswith(("HloModule", "FileNames", "FunctionNames", "FileLocations",
                            "StackFrames")):
            continue
        if line[:1] not in ("", " ") and line.rstrip().endswith("{"):   # a header
            mc = _COMP.match(line)
            current = mc.group(1) if mc else None
            continue
        mi = _INSTR.match(line)
        if not mi or current is None:
            continue
        name, rhs = mi.groups()
        # rhs: "<shape> opcode(operands), attrs"; the shape may hold spaces and braces.
        mo = re.search(r"\s([a-z][\w\-]*)\(", " " + rhs)
        opcode = mo.group(1) if mo else "?"
        called = re.findall(r"(?:calls|to_apply|body|condition|branch_computations)="
                            r"\{?%?([\w.\-]+)", rhs)
        op_name = re.search(r'op_name="([^"]*)"', rhs)
        frame = re.search(r"stack_frame_id=(\d+)", rhs)
        instrs[name] = {"opcode": opcode, "calls": called,
                        "op_name": op_name.group(1) if op_name else "",
                        "frame": int(frame.group(1)) if frame else None}
        comps[current].add(opcode)
        calls_of[current].update(called)
        if opcode == "convolution":
            instrs[name]["conv"] = conv_shape[current] = _conv_areas(rhs)
        if instrs[name]["op_name"] and (current not in meta or line.lstrip().startswith("ROOT")):
            meta[current] = (instrs[name]["op_name"], instrs[name]["frame"])
    # A fusion's own line often has no metadata; its root (or first) instruction's stands in.
    for ins in instrs.values():
        if "conv" not in ins:
            ins["conv"] = next((conv_shape[c] for c in ins["calls"] if c in conv_shape), None)
        if not ins["op_name"]:
            for c in ins["calls"]:
                if c in meta:
                    ins["op_name"], ins["frame"] = meta[c]
                    break

    def closure(comp, seen=None):
        seen = seen if seen is not None else set()
        if comp in seen:
            return set()
        seen.add(comp)
        ops = set(comps.get(comp, ()))
        for c in calls_of.get(comp, ()):
            ops |= closure(c, seen)
        return ops

    return instrs, {c: closure(c) for c in comps}


def _conv_areas(rhs):
    """(output spatial area, window area) of an HLO convolution's text."""
    shape = re.match(r"\s*\w+\[([\d,]*)\]", rhs)
    window = re.search(r"window=\{size=([\dx]+)", rhs)
    labels = re.search(r"dim_labels=\w+_\w+->(\w+)", rhs)
    if not (shape and labels):
        return None
    dims = [int(d) for d in shape.group(1).split(",") if d]
    out = 1
    for i, label in enumerate(labels.group(1)):
        if label.isdigit() and i < len(dims):
            out *= dims[i]
    win = 1
    for d in (window.group(1).split("x") if window else ()):
        win *= int(d)
    return out, win


def conv_role(instr):
    """forward / input gradient / weight gradient for a convolution thunk. JAX's VJP of a
    convolution is two convolutions: the input's gradient slides the (reversed) kernel over
    the output's gradient, so its window is the kernel and its output the input map; the
    kernel's gradient slides the output's gradient over the input, so its window is the
    feature map and its output the kernel's few taps (XLA's layout pass drops that one's
    op name, so the window decides)."""
    if instr.get("conv") and instr["conv"][1] > instr["conv"][0]:
        return "weight gradient"
    return "input gradient" if "transpose(" in instr["op_name"] else "forward"


def kind_of(instr, comp_ops):
    ops = {instr["opcode"]} - {"fusion", "call"}
    for c in instr["calls"]:
        ops |= comp_ops.get(c, set())
    if instr["opcode"] == "while":
        return "while"
    for op, kind in (("convolution", "convolution"), ("dot", "dot"), ("scatter", "scatter"),
                     ("gather", "gather"), ("select-and-scatter", "pooling"),
                     ("reduce-window", "pooling"), ("reduce", "reduce")):
        if op in ops:
            return kind
    layout = {"transpose", "copy", "bitcast", "parameter", "reshape", "broadcast", "slice",
              "concatenate", "pad", "tuple", "get-tuple-element", "reverse", "constant",
              "dynamic-slice", "dynamic-update-slice"}
    if ops <= layout:
        return "transpose/copy" if ops & {"transpose", "copy", "reverse"} else "other"
    if instr["opcode"] == "fusion" or ops & {"add", "multiply", "subtract", "divide",
                                                 "exponential", "log", "maximum", "select"}:
        return "elementwise"
    return "other"


def phase_of(instr, frames):
    name = instr["op_name"]
    files = [f for f, _, _ in frames]
    if any("optax" in f for f in files):
        return "update"
    return "backward" if "transpose(" in name else "forward"


def component_of(instr, frames):
    name = instr["op_name"]
    m = re.search(r"Net\)+/(\w+)(?:/(\w+))?", name)
    if m:
        return "/".join(p for p in m.groups() if p)
    if any("optax" in f for f, _, _ in frames):
        return "optimizer"
    for f, line, func in frames:
        if "/jaxdepth/" in f and "/training/" not in f:
            return f"{os.path.basename(f)}:{func}"
    return "other"


# ---------------------------------------------------------------- trace

def thunk_events(xplane_path):
    """[(name, duration_ns)] of the XLA thunks on the host worker threads, and the wall
    span (ns) of all of them."""
    import jax

    data = jax.profiler.ProfileData.from_file(xplane_path)
    events, first, last = [], None, None
    for plane in data.planes:
        if not plane.name.startswith("/host:CPU"):
            continue
        for line in plane.lines:
            if not line.name.startswith("tf_XLA"):
                continue
            for e in line.events:
                if any(w in e.name for w in _WRAPPERS):
                    continue
                events.append((e.name, e.duration_ns))
                first = e.start_ns if first is None else min(first, e.start_ns)
                last = max(last or 0, e.start_ns + e.duration_ns)
    return events, (last - first) if events else 0


def breakdown(events, instrs, comp_ops, chain, steps):
    by = {k: collections.Counter()
          for k in ("kind", "phase", "component", "conv_role", "thunk")}
    unmatched = 0
    for name, ns in events:
        ins = instrs.get(name)
        if ins is None:
            unmatched += ns
            by["kind"]["other"] += ns
            by["phase"]["?"] += ns
            by["component"]["(unmatched)"] += ns
            continue
        frames = chain(ins["frame"]) if ins["frame"] else []
        kind = kind_of(ins, comp_ops)
        phase = phase_of(ins, frames)
        by["kind"][kind] += ns
        by["phase"][phase] += ns
        if kind == "convolution":
            by["conv_role"][conv_role(ins)] += ns
        by["component"][component_of(ins, frames)] += ns
        by["thunk"][f"{name} ({kind}, {phase})"] += ns
    total = sum(ns for _, ns in events) or 1
    out = {"thunk_ms_per_step": total / 1e6 / steps, "unmatched_fraction": unmatched / total}
    for key, counter in by.items():
        out[key] = [{"name": n, "ms_per_step": ns / 1e6 / steps, "fraction": ns / total}
                    for n, ns in counter.most_common()]
    return out


def profile_compiled(compiled, call, steps, trace_dir):
    """Traces `steps` calls of `call()` and breaks the thunk time down (see module doc)."""
    import jax

    os.makedirs(trace_dir, exist_ok=True)
    t0 = time.perf_counter()
    with jax.profiler.trace(trace_dir):
        for _ in range(steps):
            jax.block_until_ready(call())
    wall = (time.perf_counter() - t0) / steps
    paths = sorted(glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True),
                   key=os.path.getmtime)
    events, span = thunk_events(paths[-1])
    text = compiled.as_text()
    instrs, comp_ops = parse_hlo(text)
    res = breakdown(events, instrs, comp_ops, stack_frames(text), steps)
    res.update(traced_wall_s_per_step=wall, thunk_span_s_per_step=span / 1e9 / steps,
               xplane=paths[-1], num_thunk_events=len(events))
    return res


def child_infer(args):
    common.setup_jax()
    import bench_manydepth as bmd

    # the last call: the 2-frame path of a multi-frame method, else the single frame
    _, fn, fargs = bmd.inference_calls(args.config.split(":", 1)[1], args.height, args.width,
                                       96)[-1]
    compiled, info = common.compile_timed(fn, *fargs)
    untraced = common.time_calls(lambda: compiled(*fargs), warmup=2, repeats=args.steps,
                                 budget_s=1e9)
    trace_dir = os.path.join(args.trace_dir, args.config.replace(":", "_"))
    res = profile_compiled(compiled, lambda: compiled(*fargs), args.steps, trace_dir)
    res.update(config=args.config, image=f"{args.width}x{args.height}",
               untraced_median_s=untraced["median_s"], xla_flops=info["xla_flops"],
               compile_s=info["lower_s"] + info["compile_s"])
    common.child_result({"row": res, "env": common.environment()})


def child(args):
    if args.config.startswith("infer:"):
        return child_infer(args)
    common.setup_jax()
    label, batch_size = args.config.split(":")
    cfg = bts.make_config(label, int(batch_size), args.height, args.width)
    one_step, compiled, info = bts.compiled_step_call(cfg)

    untraced = common.time_calls(one_step, warmup=2, repeats=args.steps, budget_s=1e9)
    trace_dir = os.path.join(args.trace_dir, args.config.replace(":", "_b"))
    res = profile_compiled(compiled, one_step, args.steps, trace_dir)
    res.update(config=args.config, image=f"{args.width}x{args.height}",
               untraced_median_s=untraced["median_s"], xla_flops=info["xla_flops"],
               compile_s=info["lower_s"] + info["compile_s"])
    common.child_result({"row": res, "env": common.environment()})


def markdown_rows(res, top=8):
    lines = []
    for key in ("kind", "phase", "component", "conv_role"):
        parts = [f"{r['name']} {100 * r['fraction']:.1f} %" for r in res[key][:top]
                 if r["fraction"] >= 0.005]
        lines.append(f"- by {key}: " + ", ".join(parts))
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="64x192, monodepth2 batch 1")
    ap.add_argument("--out", default=None)
    ap.add_argument("--configs", default=None,
                    help="comma list of method:batch as in bench_train_step.py")
    ap.add_argument("--infer", default=None,
                    help="comma list of methods: profile their batch-1 inference instead")
    ap.add_argument("--steps", type=int, default=3, help="traced steps per configuration")
    ap.add_argument("--trace_dir", default=None,
                    help="where the xplane traces are kept (default: a temporary folder)")
    ap.add_argument("--timeout_s", type=float, default=1800.0, help="per configuration")
    bts.add_child_arguments(ap)
    args = ap.parse_args(argv)
    if args.child:
        return child(args)

    t_start = time.perf_counter()
    h, w = (64, 192) if args.quick else (192, 640)
    if args.infer:
        configs = [f"infer:{m}" for m in args.infer.split(",")]
    else:
        configs = bts.select_configs(args.configs, QUICK if args.quick else FULL)
    trace_dir = args.trace_dir or tempfile.mkdtemp(prefix="jaxdepth_profile_")
    rows, env, md = [], None, []
    for c in configs:
        res = common.run_isolated(os.path.abspath(__file__), [
            "--config", c, "--height", str(h), "--width", str(w), "--steps", str(args.steps),
            "--trace_dir", trace_dir], timeout_s=args.timeout_s)
        if "error" in res:
            rows.append({"config": c, "skipped": res["error"]})
            print(f"  {c}: {res['error']}", flush=True)
            continue
        env = env or res.get("env")
        row = res["row"]
        rows.append(row)
        print(f"\n{c} at {w}x{h}: {row['traced_wall_s_per_step']:.3f} s / step traced, "
              f"{row['untraced_median_s']:.3f} s untraced; thunk time "
              f"{row['thunk_ms_per_step']:.0f} ms / step over the worker threads")
        for key in ("kind", "phase", "component", "conv_role"):
            print(common.format_table(["name", "ms_per_step", "fraction"], row[key][:12]))
        print("top thunks:")
        print(common.format_table(["name", "ms_per_step", "fraction"], row["thunk"][:10]))
        md += [f"**{c}**, {w}x{h}: {row['untraced_median_s']:.3f} s / step untraced, "
               f"{row['traced_wall_s_per_step']:.3f} s traced, thunk time "
               f"{row['thunk_ms_per_step']:.0f} ms / step"] + markdown_rows(row) + [""]
    payload = {"benchmark": "profile", "quick": args.quick,
               "env": env or common.environment(jax_info=False), "image": [h, w],
               "columns": ["config", "untraced_median_s", "traced_wall_s_per_step",
                           "thunk_ms_per_step", "unmatched_fraction", "skipped"],
               "rows": rows, "markdown": "\n".join(md), "trace_dir": trace_dir,
               "wall_s": time.perf_counter() - t_start}
    print("wrote", common.write_result("profile", payload, args.out))
    return 0 if any("kind" in r for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
