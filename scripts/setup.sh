#!/usr/bin/env bash
# Creates .venv with a Python >= 3.12 (jax 0.11+ has no wheels for older Pythons; a plain
# `python3` may be 3.11 and would silently get jax 0.10) and installs jaxdepth into it.
#   bash scripts/setup.sh          runtime dependencies
#   bash scripts/setup.sh --test   plus the test extras, and an optional PyTorch 3.11 side
#                                  environment (.venv-torch) used only by the weight-conversion
#                                  parity tests; those tests skip when it cannot be built.
set -euo pipefail
cd "$(dirname "$0")/.."

want_test=0
[ "${1:-}" = "--test" ] && want_test=1

ok() { "$1" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1; }

py="${PYTHON:-}"
if [ -z "$py" ]; then
  for cand in python3.13 python3.12 \
      "$HOME"/.pyenv/versions/3.13*/bin/python3.13 "$HOME"/.pyenv/versions/3.12*/bin/python3.12 \
      /root/.pyenv/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12 python3; do
    if command -v "$cand" >/dev/null 2>&1 && ok "$cand"; then py="$cand"; break; fi
  done
fi
if [ -z "$py" ] || ! ok "$py"; then
  echo "setup.sh: no Python >= 3.12 found (set PYTHON=/path/to/python3.12)" >&2
  exit 1
fi

if [ ! -x .venv/bin/python ] || ! ok .venv/bin/python; then
  rm -rf .venv
  "$py" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
if [ "$want_test" = 1 ]; then
  .venv/bin/python -m pip install -q -e ".[test]"
else
  .venv/bin/python -m pip install -q -e .
fi
.venv/bin/python -c 'import jax, flax; print(f"jaxdepth env: python {__import__("sys").version.split()[0]}, jax {jax.__version__}, flax {flax.__version__}")'

if [ "$want_test" = 1 ] && [ ! -x .venv-torch/bin/python ]; then
  # PyTorch is only a reference for the conversion tests. A CPU build for Python 3.11 is
  # what this machine kind carries locally; any failure here only skips those tests.
  tpy=""
  for cand in python3.11 "$HOME"/.pyenv/versions/3.11*/bin/python3.11 /root/.pyenv/versions/3.11*/bin/python3.11; do
    if command -v "$cand" >/dev/null 2>&1; then tpy="$cand"; break; fi
  done
  if [ -n "$tpy" ]; then
    ( "$tpy" -m venv .venv-torch && \
      timeout 600 .venv-torch/bin/python -m pip install -q --only-binary=:all: "torch==2.13.0" numpy \
      ) >/dev/null 2>&1 && echo "torch side environment: .venv-torch" \
      || { rm -rf .venv-torch; echo "torch side environment unavailable; torch parity tests will skip"; }
  fi
fi
