"""Shared test set-up: CPU backend, LLVM at -O0, a persistent compilation cache, quiet
hypothesis.

Most of the suite's time is compiling small steps that then run a few times, so the tests
compile as `jax_disable_most_optimizations` does (XLA's LLVM back end at -O0, without its
expensive passes: the same HLO, compiled ~40 % faster, run ~2x slower). The subprocesses of
the CLI tests inherit it through the environment. A test that runs many steps takes the
`full_xla` fixture instead; JAX_DISABLE_MOST_OPTIMIZATIONS=0 runs the whole suite as users'
programs are compiled.
"""
import os
import pathlib

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

import jax  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

_REPO = pathlib.Path(__file__).resolve().parents[1]
jax.config.update("jax_compilation_cache_dir", str(_REPO / ".jax_cache"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

settings.register_profile("jaxdepth", deadline=None, max_examples=25, derandomize=True)
settings.load_profile("jaxdepth")


# The files that take longest from a clean clone (cold compilation cache), longest first:
# 2-core AMD EPYC, 2026-12-25, `pytest -n 2 --dist loadfile --junitxml`, 27 files of 10-164 s
# (test_training.py 164 s, test_faults_checkpoint.py 162 s, ...; the other 23 files 44 s in
# all). With `--no-loadscope-reorder` (pyproject addopts) xdist hands the files out in
# collection order, so the longest start first and the short ones fill the end of both
# workers (the longest-first rule); xdist's own reorder sorts by the number of tests, which
# put test_training.py (5 tests) and test_automask_warmup.py (3) last. Replayed on those
# per-file times, two workers end at 759 s against 796 s in xdist's order (ideal 759 s).
# Only the order changes: every file still runs, its own tests in file order.
LONGEST_FIRST = (
    "test_training.py", "test_faults_checkpoint.py", "test_vdn.py", "test_manydepth.py",
    "test_cli.py", "test_infer_cli.py", "test_reconstruct_cli.py", "test_monodepth2_eval.py",
    "test_automask_warmup.py", "test_planes.py", "test_faults.py", "test_evaluate_pose.py",
    "test_train_feedback.py", "test_models.py", "test_monodepth2_cli.py", "test_benchmarks.py",
    "test_uncertainty_baselines.py", "test_truncnorm.py", "test_priors.py", "test_convert.py",
    "test_scale.py", "test_geometry.py", "test_synthetic_scannet.py",
    "test_compare_reconstructions.py", "test_pose_cnn.py", "test_plane_sweep.py",
    "test_sampling_compat.py")


def pytest_collection_modifyitems(items):
    """Files in LONGEST_FIRST order, the rest after them as collected (a stable sort)."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture
def full_xla(monkeypatch):
    """The users' compilation (XLA's default LLVM -O3), here and in subprocesses: for tests
    whose steps, not their compiles, take the time."""
    monkeypatch.setenv("JAX_DISABLE_MOST_OPTIMIZATIONS", "0")
    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", False)
    yield
    jax.config.update("jax_disable_most_optimizations", before)
