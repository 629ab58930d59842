#!/usr/bin/env bash
# The whole test suite: lint, format check, the layers contract (import-linter), the tests on
# two workers, and the numeric tests once more on another CPU's BLAS kernels
# (scripts/other-cpu.sh).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup-env.sh"
cd "$root"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
ruff check src tests benchmarks
ruff format --check src tests benchmarks
lint-imports --no-cache
# One worker per core, up to two (a test file's tests stay together: its fixtures are shared).
workers=$(python -c "import os; print(min(2, len(os.sched_getaffinity(0))))")
python -m pytest tests -n "$workers" --dist loadfile "$@"
# The whole suite (no arguments): the numeric tests once more on another CPU's kernels.
if [ $# -eq 0 ]; then
  bash scripts/other-cpu.sh
fi
