#!/usr/bin/env bash
# The browser tests N times in a row (default 20) while two busy loops keep both cores
# loaded: a test that waits on a fixed time, or a page whose main thread blocks, shows here.
#   bash scripts/stress-browser.sh [N] [pytest args...]
# Prints one line per run and a summary; exits 1 if any run failed.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup-env.sh"
cd "$root"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" DKMP_REQUIRE_BROWSER=1
runs=${1:-20}
[ $# -ge 1 ] && shift
burners=()
for _ in 1 2; do
  python -c "while True: pass" &
  burners+=($!)
done
trap 'kill "${burners[@]}" 2>/dev/null || true' EXIT
failed=0
for i in $(seq 1 "$runs"); do
  start=$(date +%s)
  if out=$(python -m pytest -q -p no:cacheprovider tests/gui/test_browser.py "$@" 2>&1); then
    status=passed
  else
    status=FAILED
    failed=$((failed + 1))
    printf '%s\n' "$out" | grep -E "^(FAILED|ERROR|E )" | head -n 20
  fi
  echo "run $i/$runs: $status in $(($(date +%s) - start)) s ($(printf '%s\n' "$out" | tail -n 1))"
done
echo "browser runs: $((runs - failed)) of $runs passed while both cores were busy"
[ "$failed" -eq 0 ]
