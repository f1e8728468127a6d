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


def test_profile_breakdown_attributes_thunks_to_their_operations(tmp_path):
    """benchmarks/profile_step.py's trace parsing on a tiny jitted function with one
    convolution and one gather: every traced thunk is matched to its HLO instruction, the
    kinds found include both, and the shares add up to one."""
    import jax
    import jax.numpy as jnp

    sys.path.insert(0, str(REPO / "benchmarks"))
    import profile_step

    def f(x, w, idx):
        y = jax.lax.conv_general_dilated(x, w, (1, 1), "SAME",
                                         dimension_numbers=("NHWC", "HWIO", "NHWC"))
        return jnp.take(y.reshape(-1), idx).sum()

    x = jnp.ones((1, 64, 64, 8))
    w = jnp.ones((3, 3, 8, 16))
    idx = jnp.arange(0, 64 * 64 * 16, 7)
    compiled = jax.jit(f).lower(x, w, idx).compile()
    res = profile_step.profile_compiled(compiled, lambda: compiled(x, w, idx), 2,
                                        str(tmp_path / "trace"))
    assert res["num_thunk_events"] > 0 and res["unmatched_fraction"] < 0.05
    kinds = {r["name"] for r in res["kind"]}
    assert {"convolution", "gather"} <= kinds, kinds
    for key in ("kind", "phase", "component"):
        assert abs(sum(r["fraction"] for r in res[key]) - 1.0) < 1e-6
    assert {r["name"] for r in res["phase"]} <= {"forward", "?"}


def test_profile_infer_attributes_the_two_frame_inference_to_the_cost_volume(tmp_path):
    """`profile_step.py --quick --infer manydepth` (64x192, 96 hypotheses) profiles the
    2-frame inference in a child process: forward only, and the cost volume's matching cost
    and the bilinear warp's gathers appear among the components."""
    env = subprocess_env()
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    proc = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "profile_step.py"), "--quick", "--infer",
         "manydepth", "--steps", "1", "--out", str(tmp_path),
         "--trace_dir", str(tmp_path / "trace")],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    with open(tmp_path / "profile.json") as fh:
        row = json.load(fh)["rows"][0]
    assert row["config"] == "infer:manydepth" and row["unmatched_fraction"] < 0.05
    assert {r["name"] for r in row["phase"]} <= {"forward", "?"}
    components = {r["name"] for r in row["component"]}
    assert "cost_volume.py:_matching_cost" in components, components
    assert "geometry.py:bilinear_sample.<locals>.gather" in components, components
