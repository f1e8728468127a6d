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


@pytest.fixture
def full_xla(monkeypatch):
    """The users' compilation (XLA's default LLVM -O3), here and in subprocesses: for tests
    whose steps, not their compiles, take the time."""
    monkeypatch.setenv("JAX_DISABLE_MOST_OPTIMIZATIONS", "0")
    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", False)
    yield
    jax.config.update("jax_disable_most_optimizations", before)
