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
    assert {r["name"] for r in res["conv_role"]} == {"forward"}


def test_profile_breakdown_tells_the_convolution_gradients_apart(tmp_path):
    """The VJP of a convolution w.r.t. its input and its kernel: profile_step labels the
    three convolutions of value-and-grad as forward, input gradient (window = the 3x3
    kernel, output = the 32x32 map) and weight gradient (window = the map, output = the
    kernel's taps), each once."""
    import jax
    import jax.numpy as jnp

    sys.path.insert(0, str(REPO / "benchmarks"))
    import profile_step

    def loss(x, w):
        y = jax.lax.conv_general_dilated(x, w, (1, 1), ((1, 1), (1, 1)),
                                         dimension_numbers=("NHWC", "HWIO", "NHWC"))
        return (y * y).sum()

    x = jnp.ones((2, 32, 32, 8))
    w = jnp.ones((3, 3, 8, 16))
    compiled = jax.jit(jax.grad(loss, argnums=(0, 1))).lower(x, w).compile()
    text = compiled.as_text()
    instrs, _ = profile_step.parse_hlo(text)
    roles = sorted(profile_step.conv_role(i) for i in instrs.values()
                   if i["opcode"] == "convolution")
    assert roles == ["forward", "input gradient", "weight gradient"], roles
    res = profile_step.profile_compiled(compiled, lambda: compiled(x, w), 2,
                                        str(tmp_path / "trace"))
    assert {r["name"] for r in res["conv_role"]} == {"forward", "input gradient",
                                                      "weight gradient"}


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


def test_bench_layers_formulations_agree_with_xla():
    """benchmarks/bench_layers.py on tiny shapes: the tap-wise max-pool gradient equals
    XLA's bit for bit, and the im2col weight gradient and the patch-matmul convolution
    agree with XLA's convolution (strided and reflection-padded cases included)."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    import bench_layers

    from jaxdepth import kernels

    rows, ok = bench_layers.section_pool([(2, 10, 14, 4)], reps=1)
    assert ok and rows[0]["grads_bit_equal"]
    layers = [((2, 9, 13, 3), 7, 2, 3, 8), ((2, 6, 10, 4), 3, 1, 1, 5),
              ((1, 7, 9, 4), 3, 2, 1, 6), ((2, 6, 8, 4), 3, 1, 0, 3),
              ((2, 6, 8, 4), 3, 2, 1, 16)]
    for which in ("weight_grad", "conv_matmul"):
        rows, ok = bench_layers.section_convs(layers, reps=1, which=which)
        assert ok and len(rows) == len(layers), rows
        assert all(r["max_rel_err"] < 1e-4 for r in rows)
        if which == "weight_grad":
            # the native kernel's column (its error is in max_rel_err), where it can be
            # built: only the layer with a multiple of 16 output channels has one
            assert [("kernel_ms" in r) for r in rows] == [False] * 4 + [kernels.load()]


def test_bench_startup_times_a_fresh_import_and_names_what_it_loads():
    sys.path.insert(0, str(REPO / "benchmarks"))
    import bench_startup

    (row,) = bench_startup.measure(["jaxdepth.evaluation.commands"], reps=1)
    assert row["module"] == "jaxdepth.evaluation.commands" and row["this_median_s"] > 0
    assert "flax" in row["this_heavy"] and "trimesh" not in row["this_heavy"]
