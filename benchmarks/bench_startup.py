"""Start-up cost of the command lines: the import of the module each bin/ script runs, in a
fresh interpreter per measurement, and which heavy libraries it loads.

  .venv/bin/python benchmarks/bench_startup.py [--reps 8] [--compare OTHER_CHECKOUT]
      [--modules jaxdepth.evaluation.commands,jaxdepth.evaluation.recon_commands]

Every bin/ script imports `jaxdepth.evaluation.commands` (train, evaluate, infer, ...) or
`jaxdepth.evaluation.recon_commands` (reconstruct, compare_reconstructions) after parsing its
flags, so this import is paid by every command line and by every command-line test. Each
measurement is one `python -c` that times its own import (interpreter start excluded). With
--compare, the same module is imported from a second checkout (a `git worktree` of another
commit, put first on PYTHONPATH), alternating which tree goes first, and the per-pair ratio
this / other is reported: the machine's load moves both alike.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HEAVY = ("trimesh", "scipy.stats", "scipy.spatial", "networkx", "matplotlib.figure",
         "tensorboardX", "orbax.checkpoint", "flax")
PROBE = ("import sys, time, json; t = time.perf_counter(); import {module}; "
         "dt = time.perf_counter() - t; "
         "print(json.dumps({{'seconds': dt, 'heavy': [m for m in {heavy!r} if m in sys.modules]}}))")


def import_once(module: str, tree: str) -> dict:
    """Imports `module` from checkout `tree` in a fresh interpreter -> {'seconds', 'heavy'}."""
    env = dict(os.environ, PYTHONPATH=tree + os.pathsep + os.environ.get("PYTHONPATH", ""),
               JAX_PLATFORMS="cpu")
    res = subprocess.run([sys.executable, "-c", PROBE.format(module=module, heavy=HEAVY)],
                         cwd=tree, env=env, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def measure(modules, reps: int, compare: str = "") -> list:
    trees = {"this": REPO}
    if compare:
        trees["other"] = os.path.abspath(compare)
    rows = []
    for module in modules:
        times = {name: [] for name in trees}
        heavy = {}
        for i in range(reps):
            order = list(trees) if i % 2 == 0 else list(reversed(list(trees)))
            for name in order:
                out = import_once(module, trees[name])
                times[name].append(out["seconds"])
                heavy[name] = out["heavy"]
        row = {"module": module, "reps": reps,
               "this_median_s": statistics.median(times["this"]), "this_heavy": heavy["this"]}
        if compare:
            ratios = [a / b for a, b in zip(times["this"], times["other"])]
            row.update(other_median_s=statistics.median(times["other"]),
                       other_heavy=heavy["other"], ratio_median=statistics.median(ratios),
                       ratio_range=(min(ratios), max(ratios)))
        rows.append(row)
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reps", type=int, default=8)
    parser.add_argument("--compare", default="", help="a second checkout to time beside this")
    parser.add_argument("--modules", default="jaxdepth.evaluation.commands,"
                                             "jaxdepth.evaluation.recon_commands")
    parser.add_argument("--out", default="", help="write the rows as JSON here")
    args = parser.parse_args()
    rows = measure([m for m in args.modules.split(",") if m], args.reps, args.compare)
    for r in rows:
        line = f"{r['module']}: {r['this_median_s']:.2f} s (median of {r['reps']})"
        if args.compare:
            line += (f", other {r['other_median_s']:.2f} s, ratio {r['ratio_median']:.3f} "
                     f"({r['ratio_range'][0]:.3f}-{r['ratio_range'][1]:.3f})")
        print(line)
        print(f"  loads: {', '.join(r['this_heavy']) or '-'}")
        if args.compare:
            print(f"  other loads: {', '.join(r['other_heavy']) or '-'}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
