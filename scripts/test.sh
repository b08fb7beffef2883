#!/usr/bin/env bash
# The test suite: sets everything up if needed, then runs pytest (extra args pass through).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
bash "$MML_ROOT/scripts/setup.sh"
cd "$MML_ROOT"
exec python -m pytest "$@"
