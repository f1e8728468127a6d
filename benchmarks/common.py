"""Shared benchmark helpers: timing with warm-up and repeats, AOT compile timing, XLA cost and
memory analysis, peak memory, the environment record and the JSON writer.

Every benchmark script writes one JSON file `<name>.json`:

    {"benchmark": name, "env": environment(), "quick": bool, "wall_s": float,
     "peak_rss_bytes": int, "columns": [...], "rows": [{...}, ...], "notes": [...], ...}

`rows` are flat dicts; `columns` names the keys `run.py` prints (in order). Times are wall
seconds around a call followed by `jax.block_until_ready`, so asynchronous dispatch is never
timed as if it were compute.
"""
from __future__ import annotations

import gc
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from typing import Callable, Dict, List, Optional

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_OUT = os.path.join(REPO, "benchmarks", "results")
if REPO not in sys.path:
    sys.path.insert(0, REPO)


# ---------------------------------------------------------------- timing

def summarize(times: List[float]) -> Dict[str, float]:
    """median / min / max / n of a list of seconds."""
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times),
            "repeats": len(times), "times_s": list(times)}


def time_calls(call: Callable[[], object], warmup: int = 1, repeats: int = 5,
               budget_s: Optional[float] = None) -> Dict[str, float]:
    """Times `call()` (its result is block_until_ready-ed) `repeats` times after `warmup`.

    budget_s: stop repeating (after at least 3 timed calls, or 1 if the first already took
    longer than the budget) once the timed calls have used this many seconds, and stop
    warming up (after at least one call) once warm-up has used half of it, so a slow
    configuration on a loaded machine cannot eat the whole run. `repeats` in the result
    says how many calls were timed.
    """
    import jax

    warm = 0.0
    for i in range(warmup):
        if budget_s is not None and i >= 1 and warm > 0.5 * budget_s:
            break
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        warm += time.perf_counter() - t0
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        times.append(time.perf_counter() - t0)
        if budget_s is not None and sum(times) > budget_s and (i >= 2 or times[0] > budget_s):
            break
    return summarize(times)


def compile_timed(jitted, *args, **kwargs):
    """AOT-compiles `jitted` for these arguments. Returns (compiled, info) where info holds
    trace+lower and compile seconds, XLA's flop / byte estimate and its memory analysis.

    Call `compiled(*args)` afterwards: the AOT executable is separate from jit's cache, so
    calling `jitted` again would compile a second time.
    """
    t0 = time.perf_counter()
    lowered = jitted.lower(*args, **kwargs)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    info = {"lower_s": t1 - t0, "compile_s": t2 - t1}
    info.update(cost_analysis(compiled))
    info.update(memory_analysis(compiled))
    return compiled, info


def cost_analysis(compiled) -> Dict[str, float]:
    """XLA's estimate of flops and bytes accessed for one call (None where not reported)."""
    try:
        cost = compiled.cost_analysis()
    except Exception:  # some backends do not implement it
        return {"xla_flops": None, "xla_bytes_accessed": None}
    if isinstance(cost, (list, tuple)):   # older jax returned one dict per computation
        cost = cost[0] if cost else {}
    cost = cost or {}
    return {"xla_flops": cost.get("flops"), "xla_bytes_accessed": cost.get("bytes accessed")}


def memory_analysis(compiled) -> Dict[str, Optional[int]]:
    """Buffer sizes XLA allocates for one call: arguments, outputs, temporaries (the
    intermediates kept for the backward pass live in temp)."""
    try:
        mem = compiled.memory_analysis()
    except Exception:
        mem = None
    keys = ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes",
            "alias_size_in_bytes", "generated_code_size_in_bytes")
    out = {f"xla_{k.replace('_size_in_bytes', '_bytes')}": (None if mem is None else
                                                           int(getattr(mem, k, 0) or 0))
           for k in keys}
    return out


# ---------------------------------------------------------------- memory

def peak_rss_bytes() -> int:
    """High-water resident set size of this process (Linux reports KiB, macOS bytes)."""
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(r if sys.platform == "darwin" else r * 1024)


def current_rss_bytes() -> Optional[int]:
    try:
        import psutil
        return int(psutil.Process().memory_info().rss)
    except ImportError:
        return None


def device_peak_bytes() -> Optional[int]:
    """Peak bytes in use on the default device (GPU allocators report it; CPU gives None)."""
    import jax

    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:
        return None
    return None if not stats else stats.get("peak_bytes_in_use")


def release():
    """Drops Python references and jax's executable caches between configurations."""
    import jax

    gc.collect()
    jax.clear_caches()


# ---------------------------------------------------------------- parameters

def fill_like(abstract, seed: int = 0):
    """Concrete arrays for a tree of ShapeDtypeStructs (e.g. `jax.eval_shape(model.init, ..)`
    or `step.abstract_state`), without compiling `model.init` (which costs as much as a
    train step's own compile): kernels He-normal, biases and BatchNorm means 0, BatchNorm
    scales and variances 1, anything else (the VampPrior's pseudo-images) uniform in [0, 1].
    Run time does not depend on these values, only on shapes. Shardings are kept."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    rng = np.random.default_rng(seed)

    def fill(path, leaf):
        name = str(getattr(path[-1], "key", path[-1])) if path else ""
        shape = leaf.shape
        if name == "kernel":
            value = rng.normal(0.0, np.sqrt(2.0 / max(int(np.prod(shape[:-1])), 1)), shape)
        elif name in ("scale", "var"):
            value = np.ones(shape)
        elif name in ("bias", "mean"):
            value = np.zeros(shape)
        else:
            value = rng.random(shape)
        value = jnp.asarray(value, leaf.dtype)
        sharding = getattr(leaf, "sharding", None)
        return jax.device_put(value, sharding) if sharding is not None else value

    return jax.tree_util.tree_map_with_path(fill, abstract)


# ---------------------------------------------------------------- machine peak

def matmul_peak(n: Optional[int] = None, repeats: int = 5) -> Dict[str, float]:
    """Achievable fp32 GFLOP/s now: best of `repeats` jitted (n, n) @ (n, n) products
    (2 n^3 flops each; n = 2048 on CPU, 8192 on accelerators), after one warm-up. The best,
    not the median: the machine's peak under the current load is what the achieved-fraction
    column is measured against."""
    import jax
    import jax.numpy as jnp

    if n is None:
        n = 2048 if jax.default_backend() == "cpu" else 8192

    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    f = jax.jit(jnp.matmul).lower(a, b).compile()
    t = time_calls(lambda: f(a, b), warmup=1, repeats=repeats)
    flops = 2.0 * n ** 3
    return {"n": n, "gflops_best": flops / t["min_s"] / 1e9,
            "gflops_median": flops / t["median_s"] / 1e9}


# ---------------------------------------------------------------- environment

def _versions() -> Dict[str, Optional[str]]:
    import importlib.metadata

    out = {}
    for pkg in ("jax", "jaxlib", "flax", "optax", "numpy", "scipy"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def environment(jax_info: bool = True) -> dict:
    """Versions, machine, load and XLA settings (jax_info=False: do not import jax)."""
    env = {"versions": _versions(), "python": platform.python_version(),
           "platform": platform.platform(), "cpu_model": cpu_model(),
           "cpu_count": os.cpu_count(),
           "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
           else None,
           "load_average": list(os.getloadavg()),
           "xla_flags": os.environ.get("XLA_FLAGS", ""),
           "jax_platforms": os.environ.get("JAX_PLATFORMS", ""),
           "compilation_cache": os.environ.get("JAX_COMPILATION_CACHE_DIR", ""),
           "time": time.strftime("%Y-%m-%d %H:%M:%S %z")}
    try:
        import psutil
        env["memory_total_bytes"] = int(psutil.virtual_memory().total)
    except ImportError:
        pass
    if jax_info:
        import jax

        devs = jax.devices()
        env.update({"backend": jax.default_backend(), "device_kind": devs[0].device_kind,
                    "device_count": len(devs), "devices": [str(d) for d in devs]})
    return env


def setup_jax():
    """Applies the persistent compilation cache when JAX_COMPILATION_CACHE_DIR is set (run.py
    --cache); by default there is none, so compile times are real compiles."""
    import jax

    cache = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


# ---------------------------------------------------------------- output

def write_result(name: str, payload: dict, out_dir: Optional[str] = None) -> str:
    """Writes `<out_dir>/<name>.json` (default benchmarks/results/) and returns its path."""
    out_dir = out_dir or DEFAULT_OUT
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, f"{name}.json")
    with open(path, "w") as fh:
        json.dump(payload, fh, indent=1, default=_json_default)
    return path


def _json_default(x):
    try:
        import numpy as np

        if isinstance(x, np.generic):
            return x.item()
        if isinstance(x, np.ndarray):
            return x.tolist()
    except ImportError:
        pass
    return str(x)


def fmt(v, spec: str = ".3g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def format_table(columns: List[str], rows: List[dict]) -> str:
    """Plain-text table of `rows` restricted to `columns` (missing values print as '-')."""
    cells = [[fmt(r.get(c)) for c in columns] for r in rows]
    widths = [max([len(c)] + [len(row[i]) for row in cells]) for i, c in enumerate(columns)]
    lines = ["  ".join(c.rjust(w) for c, w in zip(columns, widths))]
    lines += ["  ".join(v.rjust(w) for v, w in zip(row, widths)) for row in cells]
    return "\n".join(lines)


def gib(n: Optional[int]) -> Optional[float]:
    return None if n is None else n / 2 ** 30


# ---------------------------------------------------------------- isolated configurations

def run_isolated(script: str, args: List[str], timeout_s: float) -> dict:
    """Runs `python script --child ... args` in a fresh process and returns the dict it
    printed on its last stdout line prefixed by 'RESULT '. The process's own peak RSS and
    os.wait4's view of it are added, so memory is per configuration, not a high-water mark
    of the whole benchmark. A crash, an out-of-memory kill or a timeout returns
    {"error": ...} instead of raising."""
    cmd = [sys.executable, script, "--child", *args]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        return {"error": f"timeout after {timeout_s:.0f} s", "wall_s": time.perf_counter() - t0}
    wall = time.perf_counter() - t0
    for line in reversed(out.splitlines()):
        if line.startswith("RESULT "):
            res = json.loads(line[len("RESULT "):])
            res["process_wall_s"] = wall
            return res
    tail = (err or out).strip().splitlines()[-5:]
    return {"error": f"exit {proc.returncode}: " + " | ".join(tail), "wall_s": wall}


def child_result(res: dict):
    """Prints a child's result line (see `run_isolated`), with its peak RSS."""
    res = dict(res)
    res["peak_rss_bytes"] = peak_rss_bytes()
    res["device_peak_bytes"] = device_peak_bytes()
    print("RESULT " + json.dumps(res, default=_json_default), flush=True)
