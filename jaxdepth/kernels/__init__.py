"""Native CPU kernels that XLA calls through its FFI (`jax.ffi`), built on the user's machine.

- `conv_weight_grad.cc`: the kernel gradient of a 2-D convolution in Flax's layouts (NHWC
  input, HWIO kernel). XLA's CPU backend computes it as a convolution whose batch is the
  input channels and whose contraction depth per tap is the batch size, 2-4x slower than its
  own forward pass for the same flops (benchmarks/README.md); this one sums outer products
  of input taps and output gradients tile by tile in registers. `models.layers` uses it for
  the weight gradient of every eligible convolution traced inside
  ``with use_conv_weight_grad(True):`` (`training.step.make_train_step` with
  ``conv_weight_grad=True``, i.e. ``--conv_weight_grad=kernel``); the input gradient stays
  XLA's.

`load()` compiles the source once per machine with the C++ compiler (``$CXX``, else g++ /
c++; -O3 -march=native, against `jax.ffi.include_dir()`) into
``$JAXDEPTH_KERNEL_DIR``, else ``$XDG_CACHE_HOME/jaxdepth/kernels``, else
``~/.cache/jaxdepth/kernels``, in a folder keyed by the source, the compiler, jaxlib's
version and the CPU's model and flags, and registers it. Nothing is downloaded; without a
compiler `load()` returns False and says why (`load_error`), and the callers fall back to XLA.
"""
from __future__ import annotations

import contextlib
import contextvars
import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "conv_weight_grad.cc")
TARGET = "jaxdepth_conv_weight_grad"
SYMBOL = "JaxdepthConvWeightGrad"
FLAGS = ("-O3", "-march=native", "-std=c++17", "-shared", "-fPIC", "-w")
# Work (multiply-adds) per thread part of the weight gradient; below it one part.
PART_WORK = 2e7

_state = {"loaded": None, "error": ""}
# Whether convolutions traced now take the kernel gradient (per thread / context: a step
# traced in a background compile thread reads its own setting).
_USE = contextvars.ContextVar("jaxdepth_conv_weight_grad", default=False)


def kernel_dir(environ=os.environ) -> str:
    """The folder the compiled kernels are kept in (module docstring)."""
    if environ.get("JAXDEPTH_KERNEL_DIR"):
        return environ["JAXDEPTH_KERNEL_DIR"]
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxdepth", "kernels")


def _compiler(environ=os.environ) -> str:
    for name in (environ.get("CXX", ""), "g++", "c++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return ""


def _cpu_identity() -> str:
    """The CPU's model name and flags (-march=native code is only valid where they hold)."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f if ln.startswith(("model name", "flags"))][:2]
        return "".join(lines) or platform.processor()
    except OSError:
        return platform.machine() + platform.processor()


def library_path(compiler: str) -> str:
    """Where the library for this source, compiler, jaxlib and CPU lives (built or not)."""
    h = hashlib.sha256()
    for part in (open(SOURCE, "rb").read(), compiler.encode(), jax.__version__.encode(),
                 " ".join(FLAGS).encode(), _cpu_identity().encode()):
        h.update(part)
        h.update(b"\0")
    return os.path.join(kernel_dir(), h.hexdigest()[:16], "libjaxdepth_kernels.so")


def _build(compiler: str, path: str) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=os.path.dirname(path))
    os.close(fd)
    try:
        cmd = [compiler, *FLAGS, "-I", jax.ffi.include_dir(), SOURCE, "-o", tmp]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if res.returncode:
            raise RuntimeError(f"{' '.join(cmd)} failed: {res.stderr.strip()[-400:]}")
        os.replace(tmp, path)        # atomic: concurrent builders leave one whole library
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def load() -> bool:
    """Builds (once per machine) and registers the kernels; True when they can be used."""
    if _state["loaded"] is not None:
        return _state["loaded"]
    ok, error = False, ""
    compiler = _compiler()
    if jax.default_backend() != "cpu":
        error = f"the kernels are for the CPU (the backend is {jax.default_backend()})"
    elif not compiler:
        error = "no C++ compiler found ($CXX, g++ or c++)"
    else:
        try:
            path = library_path(compiler)
            if not os.path.exists(path):
                _build(compiler, path)
            lib = ctypes.cdll.LoadLibrary(path)
            jax.ffi.register_ffi_target(TARGET, jax.ffi.pycapsule(getattr(lib, SYMBOL)),
                                        platform="cpu")
            ok = True
        except (OSError, RuntimeError, AttributeError, subprocess.SubprocessError) as e:
            error = str(e)
    _state.update(loaded=ok, error=error)
    return ok


def load_error() -> str:
    """Why `load()` returned False ("" if it did not)."""
    return _state["error"]


@contextlib.contextmanager
def use_conv_weight_grad(enabled: bool):
    """Within the block, convolutions traced take their kernel gradient from the kernel when
    `enabled` and `load()` succeeds (yields whether they do); outside, XLA's."""
    token = _USE.set(bool(enabled) and load())
    try:
        yield _USE.get()
    finally:
        _USE.reset(token)


def conv_weight_grad_active() -> bool:
    return _USE.get()


def conv_weight_grad(inputs, g, kernel_hw, strides, padding=(0, 0)):
    """(KH, KW, C, O) kernel gradient of the convolution of the NHWC input (B, H, W, C),
    zero-padded by padding = (top, left) (0 <= each < the kernel's size; bottom / right as
    the output needs), whose output gradient is g (B, Ho, Wo, O); O % 16 == 0, float32.
    Deterministic: the number of thread parts depends only on the shapes and the number of
    cores."""
    kh, kw = kernel_hw
    b, ho, wo, o = g.shape
    c = inputs.shape[-1]
    work = float(b * ho * wo) * kh * kw * c * o
    parts = int(np.clip(work // PART_WORK, 1, max(1, os.cpu_count() or 1)))
    out = jax.ShapeDtypeStruct((kh, kw, c, o), jnp.float32)
    return jax.ffi.ffi_call(TARGET, out, vmap_method="sequential")(
        inputs, g, sh=np.int64(strides[0]), sw=np.int64(strides[1]), pt=np.int64(padding[0]),
        pl=np.int64(padding[1]), parts=np.int64(parts))
