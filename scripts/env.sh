# Sourced by the setup/demo/test scripts (and usable by hand: `source scripts/env.sh`).
# Puts the rig's venv first, registers it as an ament prefix, keeps DDS on loopback.
MML_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
MML_VENV=${MML_VENV:-$MML_ROOT/.venv}
export PATH="$MML_VENV/bin:$PATH"
export AMENT_PREFIX_PATH="$MML_VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export RMW_IMPLEMENTATION=${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}
# Keep all ROS traffic on this machine, on a domain of this run's own.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  export ROS_DOMAIN_ID=$(( ($$ % 80) + 10 ))
fi
export MPLBACKEND=${MPLBACKEND:-Agg}
export PYTHONDONTWRITEBYTECODE=1
