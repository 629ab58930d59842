#!/usr/bin/env bash
# The numeric tests once more with OpenBLAS forced to another CPU's kernels: what a machine
# with other SIMD units computes (its dot products sum in another order).  The tests' float
# tolerances come from the arithmetic (tests/float_bounds.py), so they must pass on any core.
#   bash scripts/other-cpu.sh             the core type the machine's own is not
#   bash scripts/other-cpu.sh Prescott    a named one (OPENBLAS_CORETYPE)
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup-env.sh"
cd "$root"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
numeric=(
  tests/test_promp.py tests/test_policy.py tests/test_prediction_path.py tests/test_ood.py
  tests/test_uncertainty.py tests/test_attribution.py tests/test_baselines.py
  tests/test_oracle.py tests/test_evaluation.py tests/test_landmarks.py tests/test_frames.py
)
own=$(OPENBLAS_VERBOSE=2 python -c "import numpy" 2>&1 | sed -n 's/^Core: //p' | head -n 1)
if [ $# -ge 1 ]; then
  core=$1
  shift
else
  # AVX-512 machines compute with Haswell's (AVX2) kernels, the others with Sandybridge's (AVX).
  case "$own" in
    SkylakeX | Cooperlake | SapphireRapids) core=Haswell ;;
    Sandybridge) core=Haswell ;;
    *) core=Sandybridge ;;
  esac
fi
echo "numeric tests with OPENBLAS_CORETYPE=$core (this machine's own: ${own:-unknown})"
OPENBLAS_CORETYPE=$core python -m pytest -q "${numeric[@]}" "$@"
