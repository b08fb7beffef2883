# The mml rig on the official ROS 2 Jazzy image: dependencies by rosdep, the
# workspace built by colcon, the swimmer started by default.  The same steps as
# scripts/setup.sh (which CI runs without Docker): package.xml keys -> rosdep,
# the two PyPI-only packages (pinned as in requirements.txt) -> pip, colcon build.
FROM ros:jazzy-ros-base

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    MPLBACKEND=Agg

WORKDIR /ws
COPY src/ /ws/src/

# rosdep knows every key of our package.xml files except the two PyPI-only ones
# (python3-dev among them: colcon compiles mml_sim's C kernel; the base image
# has the compiler, named here anyway)
RUN apt-get update \
 && rosdep update --rosdistro jazzy \
 && rosdep install --from-paths src --ignore-src -y --rosdistro jazzy \
      --skip-keys "python3-mcap python3-zstandard" \
 && apt-get install -y --no-install-recommends python3-pip build-essential \
 && pip3 install --no-cache-dir --break-system-packages mcap==1.6.0 zstandard==0.26.0 \
 && rm -rf /var/lib/apt/lists/*

RUN . /opt/ros/jazzy/setup.bash \
 && colcon build --base-paths src

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "run", "mml_sim", "swimmer"]
