#!/usr/bin/env bash
# The whole test suite: lint, format check, tests, and the numeric tests once more on another
# CPU's BLAS kernels (scripts/other-cpu.sh).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup-env.sh"
cd "$root"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
ruff check src tests benchmarks
ruff format --check src tests benchmarks
python -m pytest tests "$@"
# The whole suite (no arguments): the numeric tests once more on another CPU's kernels.
if [ $# -eq 0 ]; then
  bash scripts/other-cpu.sh
fi
