# SEA stack in containers. UNTRIED HERE: no Docker engine on the development machine.
#
# The run ends when the plant has finished the scenario:
#
#   docker compose -f docker/compose.yaml up --build --exit-code-from stack
#
#   `stack` is one container running sea_sim's bringup (the equivalent of
#   `ros2 launch sea_sim sim.launch.py` that also runs the scenario to its end): it
#   starts plant, reference, DOB, controller and recorder as processes, drives the
#   lifecycle nodes, stops every node when the plant is done and exits (0: ok, 1: a
#   node died / safety faults / timeout; see sea_sim/sea_sim/sim/bringup.py). Its exit
#   ends the run; --exit-code-from makes it compose's exit status.
#
# One container per node instead (profile "separate"); name the services, and let the
# plant's exit stop the others (--exit-code-from implies --abort-on-container-exit):
#
#   docker compose -f docker/compose.yaml --profile separate up --build \
#       --exit-code-from sim sim reference dob controller recorder
#
#   Without --abort-on-container-exit (or --exit-code-from) the other containers keep
#   running after the plant exits. The recorder closes its MCAP file on the SIGTERM
#   compose sends.
#
# host networking + host IPC: Fast DDS discovery and shared-memory transport work
# between the containers (and with the host) as between local processes.
# Parameters: config/sea.yaml, installed to share/sea_control/config/ by colcon.
# Recordings: ../results (mounted).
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
  stack:
    <<: *sea
    volumes:
      - ../results:/opt/sea/results
    command: ["ros2", "run", "sea_sim", "bringup", "--scenario", "1", "--mode", "mpc_dob",
              "--clock", "realtime", "--record", "/opt/sea/results/run.mcap"]

  # --- profile "separate": one container per node -------------------------------
  sim:
    <<: *sea
    profiles: [separate]
    command: >-
      bash -c 'exec ros2 run sea_sim plant --ros-args --params-file "$$SEA_PARAMS" -p scenario:=1 -p expected_subscribers:=4'

  reference:
    <<: *sea
    profiles: [separate]
    command: >-
      bash -c 'exec ros2 run sea_control reference --ros-args --params-file "$$SEA_PARAMS" -p scenario:=1'

  dob:
    <<: *sea
    profiles: [separate]
    command: >-
      bash -c 'exec ros2 run sea_control dob --ros-args --params-file "$$SEA_PARAMS"'

  controller:
    <<: *sea
    profiles: [separate]
    depends_on: [sim]
    command: >-
      bash -c 'exec ros2 run sea_control controller --ros-args --params-file "$$SEA_PARAMS" -p mode:=mpc_dob'

  recorder:
    <<: *sea
    profiles: [separate]
    depends_on: [sim, controller]
    volumes:
      - ../results:/opt/sea/results
    working_dir: /opt/sea/results
    command: >-
      bash -c 'exec ros2 run sea_control recorder --ros-args --params-file "$$SEA_PARAMS" -p output:=/opt/sea/results/run.mcap -p scenario:=1 -p mode:=mpc_dob'
