"""Shared test set-up: CPU backend, a persistent compilation cache, quiet hypothesis."""
import os
import pathlib

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
from hypothesis import settings  # noqa: E402

_REPO = pathlib.Path(__file__).resolve().parents[1]
jax.config.update("jax_compilation_cache_dir", str(_REPO / ".jax_cache"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

settings.register_profile("jaxdepth", deadline=None, max_examples=25, derandomize=True)
settings.load_profile("jaxdepth")
