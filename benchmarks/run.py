"""Runs the jaxdepth benchmark suite: each benchmark in its own process, a table per
benchmark, a summary, and one JSON file per benchmark.

  .venv/bin/python benchmarks/run.py [--quick] [--only NAME ...] [--out DIR]
      [--cache DIR] [--args NAME="--flag value ..."]

Benchmarks (in run order): truncnorm, vdn_hotpath, train_step, inference, tsdf, manydepth,
profile, loader, mesh_metrics, compare_pytorch. `--quick` runs every one at small shapes
(minutes, not the numbers to report; compare_pytorch then times inference only). Output:
`<out>/<name>.json` per benchmark (default benchmarks/results/; versions, device, XLA_FLAGS,
shapes, medians with min / max, compile time, peak RSS) and `<out>/run.json` (the summary,
with every table as markdown under "markdown" for
benchmarks/README.md: `python -c "import json; print(json.load(open('run.json'))['markdown'])"`).

Peak RSS per benchmark is os.wait4's resource usage of its process (the largest of it and
the configuration processes it started); benchmarks that run each configuration in a fresh
process also report per-configuration peaks. Compile times are real compiles unless
`--cache` points the children at a persistent compilation cache (then they are cache loads).
bench_loader.py and bench_mesh_metrics.py always write their own JSON to
benchmarks/results/; run.py wraps it into `<out>/loader.json` / `<out>/mesh_metrics.json`.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
# name -> (script, quick arguments, full arguments, timeout seconds); ours take --quick/--out
SUITE = {
    "truncnorm": ("bench_truncnorm.py", [], [], 900),
    "vdn_hotpath": ("bench_vdn_hotpath.py", [], [], 3600),
    "train_step": ("bench_train_step.py", [], [], 7200),
    "inference": ("bench_inference.py", [], [], 1200),
    "tsdf": ("bench_tsdf.py", [], [], 900),
    "manydepth": ("bench_manydepth.py", [], [], 3600),
    "profile": ("profile_step.py", [], [], 3600),
    "loader": ("bench_loader.py", ["--frames", "10", "--threads", "1,2", "--batch", "2"], [],
               1200),
    "mesh_metrics": ("bench_mesh_metrics.py", ["--points", "5000", "--trimesh_points", "50",
                                               "--brute_points", "32", "--meshes", "grid"],
                     [], 1800),
    "compare_pytorch": ("compare_pytorch.py", ["--configs", "infer_b1"], [], 3600),
}
EXTERNAL = {"loader": "bench_loader.json", "mesh_metrics": "bench_mesh_metrics.json"}


def run_one(name, quick, out_dir, extra, env):
    """Runs one benchmark process; returns (record for run.json, its result dict or None)."""
    script, quick_args, full_args, timeout = SUITE[name]
    cmd = [sys.executable, os.path.join(HERE, script)] + (quick_args if quick else full_args)
    if name not in EXTERNAL:
        cmd += (["--quick"] if quick else []) + ["--out", out_dir]
    cmd += extra
    print(f"\n=== {name}: {' '.join(shlex.quote(c) for c in cmd[1:])}", flush=True)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env)
    status, rusage, timed_out = None, None, False
    while status is None:
        pid, st, ru = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            status, rusage = st, ru
        elif time.perf_counter() - t0 > timeout:
            proc.kill()
            _, status, rusage = os.wait4(proc.pid, 0)
            timed_out = True
        else:
            time.sleep(0.2)
    proc.returncode = os.waitstatus_to_exitcode(status)   # already reaped by wait4
    wall = time.perf_counter() - t0
    maxrss = rusage.ru_maxrss * (1 if sys.platform == "darwin" else 1024)
    record = {"benchmark": name, "command": cmd[1:], "returncode": proc.returncode,
              "timed_out": timed_out, "wall_s": wall, "peak_rss_bytes": int(maxrss)}
    result = None
    if name in EXTERNAL:
        src = os.path.join(HERE, "results", EXTERNAL[name])
        if proc.returncode == 0 and os.path.exists(src):
            with open(src) as fh:
                raw = json.load(fh)
            result = wrap_external(name, raw, quick, wall, maxrss)
            common.write_result(name, result, out_dir)
    else:
        path = os.path.join(out_dir, f"{name}.json")
        if proc.returncode == 0 and os.path.exists(path) and os.path.getmtime(path) >= time.time() - wall - 1:
            with open(path) as fh:
                result = json.load(fh)
            result["suite_wall_s"], result["suite_peak_rss_bytes"] = wall, int(maxrss)
            common.write_result(name, result, out_dir)
    record["ok"] = result is not None
    record["json"] = os.path.join(out_dir, f"{name}.json") if result else None
    return record, result


def wrap_external(name, raw, quick, wall, maxrss):
    """The common JSON layout around the loader / mesh-metrics scripts' own output."""
    if name == "loader":
        columns = ["threads", "samples_per_s", "samples", "seconds"]
        rows = raw["rows"]
    else:
        columns = ["mesh", "what", "n", "seconds", "max_abs_diff_vs_exact"]
        rows = [{"mesh": mesh, **r} for mesh, res in raw["results"].items() for r in res["rows"]]
    return {"benchmark": name, "quick": quick, "env": common.environment(jax_info=False),
            "columns": columns, "rows": rows, "raw": raw, "wall_s": wall,
            "peak_rss_bytes": int(maxrss)}


def markdown(result):
    cols = result["columns"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in result["rows"]:
        lines.append("| " + " | ".join(common.fmt(r.get(c)) for c in cols) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small shapes (smoke run)")
    ap.add_argument("--only", nargs="+", choices=list(SUITE), default=None)
    ap.add_argument("--out", default=common.DEFAULT_OUT)
    ap.add_argument("--cache", default=None,
                    help="persistent compilation cache dir for the benchmarks (compile "
                         "times then measure cache loads)")
    ap.add_argument("--args", action="append", default=[], metavar='NAME="ARGS"',
                    help='extra arguments for one benchmark, e.g. --args train_step="--skip_batch12"')
    args = ap.parse_args(argv)
    extra = {}
    for item in args.args:
        name, _, rest = item.partition("=")
        if name not in SUITE:
            ap.error(f"--args {item!r}: unknown benchmark {name!r}")
        extra[name] = extra.get(name, []) + shlex.split(rest)
    out_dir = os.path.abspath(args.out)
    os.makedirs(out_dir, exist_ok=True)
    env = dict(os.environ)
    env["PYTHONPATH"] = common.REPO + os.pathsep + env.get("PYTHONPATH", "")
    if args.cache:
        env["JAX_COMPILATION_CACHE_DIR"] = os.path.abspath(args.cache)
    else:
        env.pop("JAX_COMPILATION_CACHE_DIR", None)

    t0 = time.perf_counter()
    names = [n for n in SUITE if args.only is None or n in args.only]
    records, results = [], {}
    load_before = os.getloadavg()
    for name in names:
        record, result = run_one(name, args.quick, out_dir, extra.get(name, []), env)
        records.append(record)
        if result:
            results[name] = result
    summary = {"quick": args.quick, "argv": sys.argv[1:], "wall_s": time.perf_counter() - t0,
               "load_average_before": list(load_before), "load_average_after":
               list(os.getloadavg()), "env": common.environment(jax_info=False),
               "benchmarks": records}
    md = [f"Command: `python benchmarks/run.py {shlex.join(sys.argv[1:])}`",
          f"Machine: {summary['env']['cpu_model']}, {summary['env']['cpu_count']} cores; "
          f"jax {summary['env']['versions']['jax']}; load average "
          f"{load_before[0]:.1f} before, {os.getloadavg()[0]:.1f} after"]
    for name, result in results.items():
        md += ["", f"### {name}", "", markdown(result)]
    summary["markdown"] = "\n".join(md) + "\n"
    with open(os.path.join(out_dir, "run.json"), "w") as fh:
        json.dump(summary, fh, indent=1)

    for name, result in results.items():
        print(f"\n--- {name}")
        print(common.format_table(result["columns"], result["rows"]))
    print("\n=== suite summary")
    print(common.format_table(["benchmark", "ok", "wall_s", "peak_rss_gib", "json"], [
        {**r, "peak_rss_gib": common.gib(r["peak_rss_bytes"])} for r in records]))
    print(f"total {summary['wall_s']:.0f} s; load average {load_before[0]:.1f} -> "
          f"{os.getloadavg()[0]:.1f}")
    return 0 if all(r["ok"] for r in records) else 1


if __name__ == "__main__":
    sys.exit(main())
