# The four nodes of the rig as separate services on one ROS domain, the
# recordings on a volume.  Host networking + ipc keep DDS on this machine
# (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) and allow shared memory.
#   docker compose -f docker/compose.yaml up --build
# Each service runs its node's launcher directly (install/<pkg>/lib/<pkg>/<exe>,
# what `ros2 run` would start), so the node is PID 1 and `docker compose stop`
# signals the node itself: `ros2 run` would take the signal and wait for a
# child that never got it (it leaves the signal to the terminal's process
# group), and the recorder would be killed with its file unfinished.
x-rig: &rig
  image: mml-rig:latest
  network_mode: host
  ipc: host
  environment:
    ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-42}"
    ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST

services:
  swimmer:
    <<: *rig
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["/ws/install/mml_sim/lib/mml_sim/swimmer", "--ros-args", "-p", "real_time_factor:=1.0"]
    stop_signal: SIGINT
  field_generator:
    <<: *rig
    depends_on: [swimmer]
    command: ["/ws/install/mml_field_controller/lib/mml_field_controller/field_generator", "--ros-args",
              "-p", "mode:=steer", "-p", "use_sim_time:=true"]
    stop_signal: SIGINT
  controller:
    <<: *rig
    depends_on: [swimmer]
    command: ["/ws/install/mml_field_controller/lib/mml_field_controller/controller", "--ros-args",
              "-p", "use_sim_time:=true",
              "-p", "waypoints:=[105.0e-6,0.0,105.0e-6,100.0e-6,5.0e-6,100.0e-6,5.0e-6,0.0]"]
    stop_signal: SIGINT
  recorder:
    <<: *rig
    depends_on: [swimmer]
    working_dir: /recordings
    volumes:
      - recordings:/recordings
    command: ["/ws/install/mml_sim/lib/mml_sim/recorder"]
    stop_signal: SIGINT

volumes:
  recordings:
