# Sourced by the setup/demo/test scripts (and usable by hand: `source scripts/env.sh`).
# Puts the rig's venv first, registers it as an ament prefix, keeps DDS on loopback.
MML_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
MML_VENV=${MML_VENV:-$MML_ROOT/.venv}
export PATH="$MML_VENV/bin:$PATH"
export AMENT_PREFIX_PATH="$MML_VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export RMW_IMPLEMENTATION=${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}
# ROS traffic: a user's own ROS_DOMAIN_ID and discovery range are kept; the
# default is domain 42 on this machine only, the same in every terminal (so a
# second terminal sees the rig of the first).  The tests use domains 150-229.
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-42}
export MPLBACKEND=${MPLBACKEND:-Agg}
export PYTHONDONTWRITEBYTECODE=1
