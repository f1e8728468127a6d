"""Smoke test of the benchmark suite: `benchmarks/run.py --quick` on its two fastest
benchmarks runs, exits 0 and writes its JSON. Benchmark numbers are never asserted."""
import json
import subprocess
import sys

from training_fixtures import REPO, subprocess_env


def test_run_quick_writes_json(tmp_path):
    env = subprocess_env()
    env.pop("JAX_COMPILATION_CACHE_DIR", None)   # run.py --cache decides; none here
    proc = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "run.py"), "--quick",
         "--only", "tsdf", "inference", "--out", str(tmp_path)],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    for name in ("tsdf", "inference"):
        with open(tmp_path / f"{name}.json") as fh:
            result = json.load(fh)
        assert result["benchmark"] == name and result["quick"] is True
        assert result["env"]["versions"]["jax"] and "xla_flags" in result["env"]
        assert result["rows"] and all("median_s" in r for r in result["rows"])
    with open(tmp_path / "run.json") as fh:
        summary = json.load(fh)
    assert [b["benchmark"] for b in summary["benchmarks"]] == ["inference", "tsdf"]
    assert all(b["ok"] and b["peak_rss_bytes"] > 0 for b in summary["benchmarks"])
    assert "### tsdf" in summary["markdown"]
