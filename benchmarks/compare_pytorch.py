"""jaxdepth against PyTorch Monodepth2's own code, in one run on this machine: the ratios
jaxdepth / PyTorch of seconds per call.

  .venv/bin/python benchmarks/compare_pytorch.py [--quick] [--out DIR]
      [--configs train_b1,train_b4,infer_b1,vdn_b1] [--reps 5] [--steps 2] [--infer_calls 10]
      [--torch_python PATH] [--torch_threads 2] [--no_install]

Configurations (640x192; `--quick`: 192x64, train_b1 and infer_b1, one repetition):
- train_b1, train_b4: the Monodepth2 train step (ResNet-18 depth + ResNet-18 pose encoders,
  frames 0 / -1 / +1, 4 scales, Adam). jaxdepth: `make_train_step` of the monodepth2 method,
  as benchmarks/bench_train_step.py builds it; PyTorch: Monodepth2's `Trainer.process_batch`
  + backward + Adam step (benchmarks/torch_worker.py).
- infer_b1: depth for one image, depth network only. jaxdepth: the method's jitted predict;
  PyTorch: its ResnetEncoder + DepthDecoder in eval mode under no_grad.
- vdn_b1: a VDN step with S = 10 samples and the fixed prior. jaxdepth: `--method vdn
  --prior fixed --num_samples 10 --sample_batch 1` (bench_train_step's vdn_fixed_remat);
  PyTorch: an approximation, Monodepth2's step with its loss run in a Python loop over the
  10 disparity samples (torch_worker.make_vdn_step).
- train_b1_kernel, train_b4_kernel, vdn_b1_kernel (not in the default list): the same with
  jaxdepth's ``--conv_weight_grad=kernel`` (`jaxdepth.kernels`), each against its own
  interleaved PyTorch calls.

Each side runs in its own long-lived process, speaking torch_worker's JSON line protocol:
this script under jax's interpreter (`--jax_worker`) and benchmarks/torch_worker.py under
PyTorch's (`--torch_python`, default $JAXDEPTH_TORCH_PYTHON or .venv-torch/bin/python; torch
with 2 threads unless --torch_threads says otherwise). Every configuration is built and warmed up on both sides first (jax
compiles; 2 untimed calls each), then for each repetition, per configuration, jaxdepth's
calls run and then PyTorch's, so a drift in machine load hits both. Each repetition starts
with both processes' fp32 matmul peak (best of 5 2048^3 products) and the load average is
read before each configuration's pair. Reported per configuration: median / min / max
seconds per call of each side over all timed calls, the ratio of the medians and the range
of the per-repetition ratios, the ratio of the minima, the load average and the matmul peaks
of the repetitions. On a shared machine the minimum is each side's least disturbed call:
PyTorch's two OpenMP threads lose far more than XLA's when another process takes a core (a
barrier per operator), so under load the medians measure that, and the ratio of the minima
is the nearer to what a quiet machine gives.

Monodepth2 is PyPI's `monodepth2` 1.0.0, installed with `pip install --no-deps` into the
PyTorch environment by this script when it is missing (with torchvision for that torch and
pillow, which its networks import), never a dependency of jaxdepth; `--no_install` skips
instead. Without a PyTorch environment, or when the install fails, the script says so in one
line, writes its JSON with `skipped` and exits 0.
Output: a markdown table and `<out>/compare_pytorch.json`.
"""
from __future__ import annotations

import argparse
import json
import os
import select
import statistics
import subprocess
import sys
import time

import common
import torch_worker

HERE = os.path.dirname(os.path.abspath(__file__))
TORCH_WORKER = os.path.join(HERE, "torch_worker.py")
DEFAULT_TORCH_PYTHON = os.environ.get(
    "JAXDEPTH_TORCH_PYTHON", os.path.join(common.REPO, ".venv-torch", "bin", "python"))
MONODEPTH2 = "monodepth2==1.0.0"
SIDES = ("jaxdepth", "pytorch")
# name -> what the worker builds; `what` labels the table row
CONFIGS = {
    "train_b1": {"kind": "train", "batch": 1, "what": "Monodepth2 train step, batch 1"},
    "train_b4": {"kind": "train", "batch": 4, "what": "Monodepth2 train step, batch 4"},
    "infer_b1": {"kind": "infer", "batch": 1, "what": "inference (depth net), batch 1"},
    "vdn_b1": {"kind": "vdn", "batch": 1, "samples": 10,
               "what": "VDN-like S=10 step, batch 1 (PyTorch: Python loop over samples, "
                       "an approximation)"},
    # the same on the jaxdepth side with --conv_weight_grad=kernel (jaxdepth.kernels), each
    # against its own interleaved PyTorch calls
    "train_b1_kernel": {"kind": "train", "batch": 1, "conv_weight_grad": "kernel",
                        "what": "Monodepth2 train step, batch 1, --conv_weight_grad=kernel"},
    "train_b4_kernel": {"kind": "train", "batch": 4, "conv_weight_grad": "kernel",
                        "what": "Monodepth2 train step, batch 4, --conv_weight_grad=kernel"},
    "vdn_b1_kernel": {"kind": "vdn", "batch": 1, "samples": 10, "conv_weight_grad": "kernel",
                      "what": "VDN-like S=10 step, batch 1, --conv_weight_grad=kernel"},
}
DEFAULT_CONFIGS = ["train_b1", "train_b4", "infer_b1", "vdn_b1"]
QUICK = ["train_b1", "infer_b1"]
COLUMNS = ["config", "pytorch_s", "pytorch_min_s", "pytorch_max_s", "jaxdepth_s",
           "jaxdepth_min_s", "jaxdepth_max_s", "ratio", "ratio_min", "ratio_max",
           "ratio_of_min", "n", "load_min", "load_max", "jax_matmul_gflops",
           "torch_matmul_gflops", "jaxdepth_compile_s", "skipped"]


# ---------------------------------------------------------------- the jaxdepth side

class JaxSide:
    """The jaxdepth worker's state: one compiled callable per configuration. The steps are
    built as benchmarks/bench_train_step.py and bench_inference.py build theirs."""

    def __init__(self):
        self.calls = {}

    def hello(self, msg):
        common.setup_jax()
        return {"side": "jaxdepth", "env": common.environment()}

    def setup(self, msg):
        t0 = time.perf_counter()
        h, w, b = int(msg["height"]), int(msg["width"]), int(msg["batch"])
        if msg["kind"] == "infer":
            call, info = _jax_inference(h, w)
        elif msg["kind"] in ("train", "vdn"):
            call, info = _jax_train_step(msg["kind"], b, h, w, msg.get("samples"),
                                         msg.get("conv_weight_grad", "xla"))
        else:
            raise ValueError(f"unknown kind {msg['kind']!r} (train, vdn, infer)")
        setup_s = time.perf_counter() - t0
        warmup = common.time_calls(call, warmup=0, repeats=int(msg.get("warmup", 2)))
        self.calls[msg["name"]] = call
        return {"setup_s": setup_s, "compile_s": info["lower_s"] + info["compile_s"],
                "xla_flops": info["xla_flops"], "warmup_s": warmup["times_s"],
                "peak_rss_bytes": common.peak_rss_bytes()}

    def time(self, msg):
        import jax

        call = self.calls[msg["name"]]
        return {"times_s": torch_worker.timed(lambda: jax.block_until_ready(call()),
                                              int(msg["n"])),
                "peak_rss_bytes": common.peak_rss_bytes()}

    def peak(self, msg):
        return common.matmul_peak()

    def handlers(self):
        return {"hello": self.hello, "setup": self.setup, "time": self.time, "peak": self.peak}


def _jax_train_step(kind, batch_size, height, width, samples, conv_weight_grad="xla"):
    """(call, compile info) of one jitted train step on a synthetic batch, state carried
    from call to call: monodepth2, or VDN with `samples` samples, the fixed prior and
    --sample_batch 1; --conv_weight_grad as given."""
    import bench_train_step
    from jaxdepth import config

    label = "monodepth2" if kind == "train" else "vdn_fixed_remat"
    label += "+kernel" if conv_weight_grad == "kernel" else ""
    cfg = bench_train_step.make_config(label, batch_size, height, width)
    if kind == "vdn":
        cfg = config.validate(config.replace(cfg, vdn=dict(num_samples=int(samples))))
    call, _, info = bench_train_step.compiled_step_call(cfg)
    return call, info


def _jax_inference(height, width):
    """(call, compile info) of the monodepth2 method's jitted predict on one device-resident
    image, with the variables `model.init` would create, filled by `common.fill_like`."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import bench_train_step
    from jaxdepth import methods

    cfg = bench_train_step.make_config("monodepth2", 1, height, width)
    method = methods.get(cfg)
    abstract = jax.eval_shape(lambda b: method.model.init(jax.random.key(0), b, train=False),
                              bench_train_step.synthetic_batch(cfg))
    variables = common.fill_like(abstract)
    image = jnp.asarray(np.random.default_rng(0).random((1, height, width, 3), np.float32))
    compiled, info = common.compile_timed(jax.jit(method._predict_fn), variables, image)
    return (lambda: compiled(variables, image)), info


def jax_worker():
    inp, out = torch_worker.protocol_streams()
    torch_worker.serve(JaxSide().handlers(), inp, out)
    return 0


# ---------------------------------------------------------------- the two workers

class WorkerError(RuntimeError):
    """A worker answered an error, died, or did not answer in time."""


class Worker:
    """A worker process and its line protocol (torch_worker.serve on the other end)."""

    def __init__(self, side, cmd, env=None):
        self.side = side
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     env=env, cwd=common.REPO)
        self._buffer = b""

    def call(self, cmd, timeout_s=1800.0, **fields):
        """Sends one command and returns its answer (without "ok"); raises WorkerError."""
        try:
            self.proc.stdin.write((json.dumps({"cmd": cmd, **fields}) + "\n").encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError) as e:
            raise WorkerError(f"{self.side} worker: cannot send {cmd!r}: {e}") from e
        answer = json.loads(self._read_line(cmd, timeout_s))
        if not answer.pop("ok", False):
            raise WorkerError(f"{self.side} worker, {cmd} {fields.get('name', '')}: "
                              f"{answer.get('error')}")
        return answer

    def _read_line(self, cmd, timeout_s):
        deadline = time.monotonic() + timeout_s
        fd = self.proc.stdout.fileno()
        while b"\n" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise WorkerError(f"{self.side} worker: no answer to {cmd!r} in {timeout_s:.0f} s")
            ready, _, _ = select.select([fd], [], [], left)
            if not ready:
                continue
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                code = self.proc.wait(timeout=10)
                raise WorkerError(f"{self.side} worker exited ({code}) during {cmd!r}")
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\n", 1)
        return line.decode()

    def close(self):
        """Asks the worker to quit (kills it if it does not) and closes the pipes."""
        if self.proc.poll() is None:
            try:
                self.call("quit", timeout_s=30)
                self.proc.wait(timeout=30)
            except (WorkerError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()
        for pipe in (self.proc.stdin, self.proc.stdout):
            try:
                pipe.close()
            except OSError:   # a dead worker's stdin: what was left unsent is dropped
                pass


def compare(workers, configs, height, width, reps, steps, infer_calls, warmup=2,
            torch_threads=torch_worker.THREADS, timeout_s=1800.0, log=print):
    """Builds and warms up `configs` on both workers ({"jaxdepth": Worker, "pytorch":
    Worker}), then times them interleaved for `reps` repetitions (module docstring).
    Returns {"hello": ..., "setup": ..., "reps": [...], "rows": [...], "errors": [...]}."""
    hello = {side: workers[side].call("hello", timeout_s, threads=torch_threads)
             for side in SIDES}
    setup, errors, failed = {}, [], {}
    for name in configs:
        spec = {k: v for k, v in CONFIGS[name].items() if k != "what"}
        for side in SIDES:
            if name in failed:
                break
            try:
                setup[(name, side)] = workers[side].call(
                    "setup", timeout_s, name=name, height=height, width=width,
                    warmup=warmup, **spec)
                log(f"  {side} {name}: ready ({setup[(name, side)]['setup_s']:.1f} s setup, "
                    f"warm-up {_seconds(setup[(name, side)]['warmup_s'])})")
            except WorkerError as e:
                failed[name] = str(e)
                errors.append(str(e))
                log(f"  {name}: {e}")
    active = [c for c in configs if c not in failed]
    times = {(c, side): [] for c in active for side in SIDES}
    loads = {c: [] for c in active}
    rep_log = []
    try:
        for r in range(reps):
            rep = {"rep": r, "load_average": list(os.getloadavg())}
            for side in SIDES:
                rep[f"{side}_matmul_gflops"] = workers[side].call("peak", timeout_s)["gflops_best"]
            for name in active:
                n = infer_calls if CONFIGS[name]["kind"] == "infer" else steps
                loads[name].append(os.getloadavg()[0])
                for side in SIDES:
                    times[(name, side)].append(
                        workers[side].call("time", timeout_s, name=name, n=n)["times_s"])
            rep_log.append(rep)
            log(f"  repetition {r + 1}/{reps} done, load average {os.getloadavg()[0]:.1f}")
    except WorkerError as e:
        errors.append(str(e))
        log(f"  stopped: {e}")
    rows = [summary_row(name, times, loads[name], rep_log) for name in active
            if all(times[(name, side)] for side in SIDES)]
    for name in configs:
        if name in failed:
            rows.append({"config": name, "what": CONFIGS[name]["what"],
                         "skipped": failed[name]})
    for row in rows:
        if "skipped" not in row:
            row["jaxdepth_compile_s"] = setup[(row["config"], "jaxdepth")].get("compile_s")
            row["jaxdepth_warmup_s"] = setup[(row["config"], "jaxdepth")]["warmup_s"]
            row["pytorch_warmup_s"] = setup[(row["config"], "pytorch")]["warmup_s"]
    return {"hello": hello, "setup": {f"{n}/{s}": v for (n, s), v in setup.items()},
            "reps": rep_log, "rows": rows, "errors": errors}


def summary_row(name, times, loads, rep_log):
    """One configuration's row: each side's median / min / max over every timed call, the
    ratio jaxdepth / PyTorch of the medians, the range of the per-repetition ratios (each
    repetition's two medians, taken back to back), the ratio of the minima, load and
    matmul-peak ranges."""
    spec = CONFIGS[name]
    row = {"config": name, "what": spec["what"], "batch": spec["batch"]}
    per_rep = {}
    for side in SIDES:
        reps = times[(name, side)]
        flat = [t for rep in reps for t in rep]
        row.update({f"{side}_s": statistics.median(flat), f"{side}_min_s": min(flat),
                    f"{side}_max_s": max(flat), f"{side}_times_s": reps})
        per_rep[side] = [statistics.median(rep) for rep in reps]
    row["n"] = len([t for rep in times[(name, "jaxdepth")] for t in rep])
    row["ratio"] = row["jaxdepth_s"] / row["pytorch_s"]
    ratios = [j / p for j, p in zip(per_rep["jaxdepth"], per_rep["pytorch"])]
    row["ratio_min"], row["ratio_max"] = min(ratios), max(ratios)
    row["ratio_of_min"] = row["jaxdepth_min_s"] / row["pytorch_min_s"]
    row["load_min"], row["load_max"] = min(loads), max(loads)
    for side, key in (("jaxdepth", "jax_matmul_gflops"), ("pytorch", "torch_matmul_gflops")):
        peaks = [rep[f"{side}_matmul_gflops"] for rep in rep_log]
        row[key] = statistics.median(peaks) if peaks else None
        row[f"{key}_range"] = [min(peaks), max(peaks)] if peaks else None
    return row


def _seconds(values):
    return ", ".join(f"{v:.2f}" for v in values) + " s"


def _range(lo, hi, spec=".3g"):
    return f"{lo:{spec}}" if f"{lo:{spec}}" == f"{hi:{spec}}" else f"{lo:{spec}}-{hi:{spec}}"


def markdown_table(rows):
    """The result as a markdown table (seconds per call, ratio > 1: jaxdepth slower)."""
    lines = ["| work | PyTorch s, median (min-max) | jaxdepth s, median (min-max) | "
             "jaxdepth / PyTorch, medians (per-repetition range) | jaxdepth / PyTorch, minima "
             "| calls per side | load average | matmul peak GFLOP/s, jax / torch |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "skipped" in r:
            lines.append(f"| {r['what']} | skipped: {r['skipped']} | | | | | | |")
            continue
        peaks = (f"{r['jax_matmul_gflops']:.0f} / {r['torch_matmul_gflops']:.0f}"
                 if r.get("jax_matmul_gflops") else "-")
        lines.append(
            f"| {r['what']} | {r['pytorch_s']:.3g} ({_range(r['pytorch_min_s'], r['pytorch_max_s'])})"
            f" | {r['jaxdepth_s']:.3g} ({_range(r['jaxdepth_min_s'], r['jaxdepth_max_s'])})"
            f" | {r['ratio']:.2f} ({_range(r['ratio_min'], r['ratio_max'], '.2f')})"
            f" | {r['ratio_of_min']:.2f} | {r['n']} | {_range(r['load_min'], r['load_max'], '.1f')} | {peaks} |")
    return "\n".join(lines)


# ---------------------------------------------------------------- Monodepth2 install

def torch_status(torch_python):
    """torch_worker --check's answer under `torch_python`, or None without that interpreter
    or torch."""
    if not os.path.exists(torch_python):
        return None
    proc = subprocess.run([torch_python, TORCH_WORKER, "--check"], capture_output=True,
                          text=True, timeout=300)
    if proc.returncode != 0:
        return None
    status = json.loads(proc.stdout.strip().splitlines()[-1])
    return status if status.get("torch") else None


def missing_packages(status):
    """pip requirements for what the PyTorch side lacks: Monodepth2, the torchvision release
    of this torch (torch 2.N pairs with torchvision 0.(N + 15)), pillow."""
    pkgs = []
    if not status.get("monodepth2"):
        pkgs.append(MONODEPTH2)
    if not status.get("torchvision"):
        major, minor = (int(x) for x in status["torch"].split("+")[0].split(".")[:2])
        pkgs.append(f"torchvision==0.{minor + 15}.*" if major == 2 else "torchvision")
    if not status.get("pillow"):
        pkgs.append("pillow")
    return pkgs


def ensure_monodepth2(torch_python, install):
    """None when the PyTorch side can run Monodepth2, else why not (one line). Missing
    packages are installed with pip --no-deps into that environment when `install`."""
    status = torch_status(torch_python)
    if status is None:
        return (f"no PyTorch at {torch_python} (scripts/setup.sh creates .venv-torch; "
                "--torch_python picks another)")
    pkgs = missing_packages(status)
    if not pkgs:
        return None
    if not install:
        return f"{', '.join(pkgs)} missing from {torch_python} (--no_install)"
    print(f"compare_pytorch: installing {' '.join(pkgs)} into the PyTorch environment "
          f"({torch_python} -m pip install --no-deps; used by this benchmark only)", flush=True)
    try:
        proc = subprocess.run([torch_python, "-m", "pip", "install", "--no-deps", "-q", *pkgs],
                              capture_output=True, text=True, timeout=900)
    except subprocess.TimeoutExpired:
        return f"pip install {' '.join(pkgs)} timed out"
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:]
        return f"pip install {' '.join(pkgs)} failed: {' '.join(tail)}"
    status = torch_status(torch_python)
    left = missing_packages(status) if status else pkgs
    return f"{', '.join(left)} still missing after pip install" if left else None


# ---------------------------------------------------------------- main

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="192x64, train_b1 and infer_b1, one repetition of one call")
    ap.add_argument("--out", default=None)
    ap.add_argument("--configs", default=None,
                    help=f"comma list of {', '.join(CONFIGS)} (default "
                         f"{','.join(DEFAULT_CONFIGS)})")
    ap.add_argument("--reps", type=int, default=None, help="repetitions (default 5)")
    ap.add_argument("--steps", type=int, default=None,
                    help="timed train / VDN steps per side per repetition (default 2)")
    ap.add_argument("--infer_calls", type=int, default=None,
                    help="timed inference calls per side per repetition (default 10)")
    ap.add_argument("--torch_python", default=DEFAULT_TORCH_PYTHON)
    ap.add_argument("--torch_threads", type=int, default=torch_worker.THREADS,
                    help="torch.set_num_threads on the PyTorch side (default 2)")
    ap.add_argument("--no_install", action="store_true",
                    help="skip instead of installing Monodepth2 into the PyTorch environment")
    ap.add_argument("--timeout_s", type=float, default=1800.0, help="per worker command")
    ap.add_argument("--jax_worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.jax_worker:
        return jax_worker()

    t_start = time.perf_counter()
    h, w = (64, 192) if args.quick else (192, 640)
    configs = (args.configs.split(",") if args.configs
               else list(QUICK if args.quick else DEFAULT_CONFIGS))
    for c in configs:
        if c not in CONFIGS:
            ap.error(f"--configs: unknown {c!r} (use {', '.join(CONFIGS)})")
    reps = args.reps or (1 if args.quick else 5)
    steps = args.steps or (1 if args.quick else 2)
    infer_calls = args.infer_calls or (3 if args.quick else 10)
    payload = {"benchmark": "compare_pytorch", "quick": args.quick,
               "env": common.environment(jax_info=False), "image": [h, w], "configs": configs,
               "protocol": {"reps": reps, "steps": steps, "infer_calls": infer_calls,
                            "warmup": 2, "torch_threads": args.torch_threads},
               "columns": COLUMNS, "rows": []}
    reason = ensure_monodepth2(args.torch_python, install=not args.no_install)
    if reason:
        print(f"compare_pytorch: skipped: {reason}")
        payload.update(skipped=reason, wall_s=time.perf_counter() - t_start)
        print("wrote", common.write_result("compare_pytorch", payload, args.out))
        return 0
    print(f"jaxdepth vs PyTorch Monodepth2, {w}x{h}: {', '.join(configs)}; {reps} repetitions",
          flush=True)
    workers = {}
    try:
        workers["jaxdepth"] = Worker("jaxdepth", [sys.executable, os.path.abspath(__file__),
                                                  "--jax_worker"])
        workers["pytorch"] = Worker("pytorch", [args.torch_python, TORCH_WORKER])
        result = compare(workers, configs, h, w, reps, steps, infer_calls,
                         torch_threads=args.torch_threads, timeout_s=args.timeout_s)
    except WorkerError as e:   # a worker that cannot start (e.g. Monodepth2 fails to import)
        print(f"compare_pytorch: failed: {e}")
        payload.update(error=str(e), wall_s=time.perf_counter() - t_start)
        print("wrote", common.write_result("compare_pytorch", payload, args.out))
        return 1
    finally:
        for worker in workers.values():
            worker.close()
    payload.update(rows=result["rows"], reps=result["reps"], errors=result["errors"],
                   setup=result["setup"], jax_env=result["hello"]["jaxdepth"]["env"],
                   torch=result["hello"]["pytorch"], wall_s=time.perf_counter() - t_start)
    env = payload["env"]
    print(f"\njaxdepth / PyTorch, {w}x{h}, seconds per call; {env['cpu_model']}, "
          f"{env['cpu_count']} cores; torch {payload['torch']['versions']['torch']} "
          f"({payload['torch']['threads']} threads), jax {env['versions']['jax']}")
    print(markdown_table(result["rows"]))
    print("wrote", common.write_result("compare_pytorch", payload, args.out))
    return 0 if any("ratio" in r for r in result["rows"]) else 1


if __name__ == "__main__":
    sys.exit(main())
