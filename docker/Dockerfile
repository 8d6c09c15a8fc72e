# SEA force-control stack on a full ROS 2 Jazzy install (ros:jazzy: Ubuntu 24.04,
# Python 3.12, ROS from apt in /opt/ros/jazzy, so ros2 run/launch/bag exist).
# UNTRIED: no Docker engine on the development machine; this file has never been built.
#
# Build from the repo root:   docker compose -f docker/compose.yaml build
#                        or:  docker build -f docker/Dockerfile -t sea-stack .
# (.dockerignore keeps .venv, ros2_ws/{build,install,log}, results, .git out of the context.)
#
# Installs exactly as a ROS host does (docs/ros-host.md): scripts/install_ros_host.sh
# registers rosdep/sea.yaml, rosdep-installs the apt keys of the package.xml files,
# pip-installs the pip keys (pinned by requirements/constraints.txt) into the venv
# /opt/sea/venv (--system-site-packages) and builds with colcon run by that venv's python.
FROM ros:jazzy

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    OPENBLAS_NUM_THREADS=1 \
    SEA_VENV=/opt/sea/venv
WORKDIR /opt/sea

# 1. Dependencies: only what rosdep and pip read, so that a source change does not
#    redo this layer (steps 1-3 of the script).
COPY scripts/install_ros_host.sh scripts/
COPY rosdep/ rosdep/
COPY requirements/constraints.txt requirements/
COPY sea_msgs/package.xml sea_msgs/
COPY sea_control/package.xml sea_control/
COPY sea_sim/package.xml sea_sim/
RUN scripts/install_ros_host.sh --check \
    && scripts/install_ros_host.sh --deps-only \
    && rm -rf /var/lib/apt/lists/*

# 2. Sources and the colcon build (step 4). ros2_ws/src/* and sea_control/config are
#    relative symlinks into these directories; COPY keeps them as symlinks.
COPY config/ config/
COPY sea_msgs/ sea_msgs/
COPY sea_control/ sea_control/
COPY sea_sim/ sea_sim/
COPY ros2_ws/src/ ros2_ws/src/
COPY tests/ tests/
COPY pytest.ini ./
RUN scripts/install_ros_host.sh --build-only

# Entrypoint: source ROS and the workspace, then run the command. The console scripts'
# shebangs are /opt/sea/venv/bin/python (colcon ran under it): they see the pip packages.
RUN printf '%s\n' '#!/bin/bash' 'set -e' \
      'source /opt/ros/jazzy/setup.bash' \
      'source /opt/sea/ros2_ws/install/setup.bash' \
      'exec "$@"' > /entrypoint.sh \
    && chmod +x /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["bash"]
