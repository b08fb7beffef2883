#!/bin/bash
# Source ROS and the workspace, then run the command (default: the swimmer).
set -e
source /opt/ros/jazzy/setup.bash
source /ws/install/setup.bash
exec "$@"
