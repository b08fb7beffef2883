#!/usr/bin/env bash
# The main demo: sets everything up if needed, then runs the whole rig closed loop
# (swimmer, field generator, controller on a 100 um square, recorder) and leaves
# out/demo_*.mcap, out/demo_path.png and out/demo_summary.json.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST    # the demo stays on this machine
bash "$MML_ROOT/scripts/setup.sh"
cd "$MML_ROOT"
exec python -m mml_field_controller.demo "$@"
