# SEA stack: simulated plant (+ its reference), DOB, controller and recorder, one
# container each.
# UNTESTED HERE: no Docker engine on the development machine.
#
#   docker compose -f docker/compose.yaml up --build
#
# host networking + host IPC: Fast DDS discovery and shared-memory transport work
# between the containers (and with the host) as between local processes.
# Parameters: config/sea.yaml, installed to share/sea_control/config/ by colcon.
x-sea: &sea
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: sea-stack:latest
  network_mode: host
  ipc: host
  environment:
    ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-42}"
    ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST
    SEA_PARAMS: /opt/sea/ros2_ws/install/sea_control/share/sea_control/config/sea.yaml

services:
  sim:
    <<: *sea
    command: >-
      bash -c 'exec ros2 run sea_sim plant --ros-args --params-file "$$SEA_PARAMS" -p scenario:=1 -p expected_subscribers:=4'

  reference:
    <<: *sea
    command: >-
      bash -c 'exec ros2 run sea_sim reference --ros-args --params-file "$$SEA_PARAMS" -p scenario:=1'

  dob:
    <<: *sea
    command: >-
      bash -c 'exec ros2 run sea_control dob --ros-args --params-file "$$SEA_PARAMS"'

  controller:
    <<: *sea
    depends_on: [sim]
    command: >-
      bash -c 'exec ros2 run sea_control controller --ros-args --params-file "$$SEA_PARAMS" -p mode:=mpc_dob'

  recorder:
    <<: *sea
    depends_on: [sim, controller]
    volumes:
      - ../results:/opt/sea/results
    working_dir: /opt/sea/results
    command: >-
      bash -c 'exec ros2 run sea_control recorder --ros-args --params-file "$$SEA_PARAMS" -p output:=/opt/sea/results/run.mcap -p scenario:=1 -p mode:=mpc_dob'
