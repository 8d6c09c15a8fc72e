# SEA force-control stack on a full ROS 2 Jazzy install (Ubuntu 24.04, Python 3.12).
# UNTESTED HERE: no Docker engine on the development machine. Kept deliberately simple.
#
# Build from the repo root:   docker compose -f docker/compose.yaml build
#                        or:  docker build -f docker/Dockerfile -t sea-stack .
# Unlike the PyPI set-up (scripts/setup_env.sh), this uses the apt ROS install in
# /opt/ros/jazzy, so `ros2 run/topic/bag/launch` are available.
FROM ros:jazzy

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST

RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-pip python3-numpy python3-scipy python3-yaml python3-matplotlib \
        python3-can python3-msgpack python3-tqdm python3-pytest python3-hypothesis \
        python3-colcon-common-extensions \
        ros-jazzy-rosidl-default-generators ros-jazzy-common-interfaces \
        ros-jazzy-rosbag2-storage-mcap \
    && rm -rf /var/lib/apt/lists/*

# Not packaged for Ubuntu 24.04 (or too old there): from PyPI into the system python.
RUN pip3 install --no-cache-dir --break-system-packages \
        osqp mcap mcap-ros2-support cantools

# Only what the build needs (keeps .venv/ and ros2_ws/{build,install,log} of a host
# checkout out of the image). ros2_ws/src/* and sea_control/config are relative
# symlinks into these directories; COPY keeps them as symlinks.
WORKDIR /opt/sea
COPY config/ config/
COPY sea_msgs/ sea_msgs/
COPY sea_control/ sea_control/
COPY sea_sim/ sea_sim/
COPY ros2_ws/src/ ros2_ws/src/
COPY tests/ tests/
COPY pytest.ini ./

RUN source /opt/ros/jazzy/setup.bash \
    && cd ros2_ws \
    && colcon build --base-paths src --event-handlers console_direct+ \
         --cmake-args -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release

# Entrypoint: source ROS and the workspace, then run the command.
RUN printf '%s\n' '#!/bin/bash' 'set -e' \
      'source /opt/ros/jazzy/setup.bash' \
      'source /opt/sea/ros2_ws/install/setup.bash' \
      'exec "$@"' > /entrypoint.sh \
    && chmod +x /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["bash"]
