#!/usr/bin/env bash
# Creates .venv (if missing) and installs dkmp with its extras. Sourced by the other scripts.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
stamp="$venv/.dkmp-installed"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
# Reinstall when the project's requirements change.
if [ ! -f "$stamp" ] || [ "$root/pyproject.toml" -nt "$stamp" ]; then
  "$venv/bin/python" -m pip install --quiet --upgrade pip
  # The CPU build of torch first: resolving it through the project's pin keeps pip from
  # pulling a multi-GB CUDA build.
  "$venv/bin/python" -m pip install --quiet "torch==2.13.0"
  # gui: the surgeon's screen (viser); gui-test: Playwright, which drives it in the system's
  # Chromium for the browser tests (.ci/run installs Debian's chromium; without it those
  # tests are skipped locally, with the reason).
  # realsense: the RealSense camera's SDK, whose software device its tests drive (no camera).
  "$venv/bin/python" -m pip install --quiet -e "$root[train,sim,dev,bags,gui,gui-test,realsense]"
  touch "$stamp"
fi
export PATH="$venv/bin:$PATH"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
