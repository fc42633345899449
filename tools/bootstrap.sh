#!/usr/bin/env bash
# Create .venv (if missing) and install lander-hil with its test and training extras.
# Idempotent: skips pip when pyproject.toml and setup.py have not changed since the last install.
# torch is pinned to 2.13.0 in pyproject.toml: that is the CPU build pip finds on this kind of
# machine; an unpinned torch would pull a multi-GB CUDA build.  Every other package is held to the
# version the developers tested by constraints.txt (a pip constraints file).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "bootstrap: creating .venv with $($PY --version)"
  "$PY" -m venv .venv
fi
stamp=.venv/.lander-hil-installed
want=$(cat pyproject.toml setup.py constraints.txt | sha256sum | cut -d' ' -f1)   # setup.py maps flights/ into the package
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "bootstrap: installing lander-hil and its dependencies into .venv (first run takes a minute or two)"
  .venv/bin/python -m pip install -q --disable-pip-version-check --upgrade pip 2>&1 | grep -v '^WARNING: Location' || true
  .venv/bin/python -m pip install -q --disable-pip-version-check -c constraints.txt "torch==2.13.0" 2>&1 | grep -v '^WARNING: Location' || true
  .venv/bin/python -m pip install -q --disable-pip-version-check -c constraints.txt -e ".[test]" 2>&1 | grep -v '^WARNING: Location' || true
  .venv/bin/python -c "import lander_hil, torch, pybullet, cflib" || { echo "bootstrap: install failed" >&2; exit 1; }
  echo "$want" > "$stamp"
fi
