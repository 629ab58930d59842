#!/usr/bin/env bash
# The main job on its embedded default: `dkmp reproduce` (simulate both datasets at paper size,
# train DKMP, DeepMP and the reference baselines, write the report). Extra arguments go to it.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup-env.sh"
cd "$root"
exec dkmp reproduce "$@"
