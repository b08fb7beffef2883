#!/usr/bin/env bash
# The test suite: sets everything up if needed, then runs pytest (extra args pass through).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
# the tests never leave this machine, whatever the shell had set; each test
# takes a domain id of its own from 150-229 (tests/conftest.py)
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
bash "$MML_ROOT/scripts/setup.sh"
cd "$MML_ROOT"
exec python -m pytest "$@"
