# rosdep keys of the SEA stack for what rosdep has no (or no recent enough) key for.
# Every key maps to rosdep's pip installer. Registered by scripts/install_ros_host.sh:
#   /etc/ros/rosdep/sources.list.d/50-sea.list:  yaml file://<repo>/rosdep/sea.yaml
# Keys are prefixed sea- so that none shadows or is shadowed by a rosdistro key
# (rosdep takes a key from the first source that defines it; 20-default.list comes first).
#
# Pins: each version here is the one in requirements/constraints.txt
# (tests/test_manifests.py checks it). On a ROS host the pip install goes into a venv
# with --system-site-packages (PEP 668), constrained by requirements/constraints.txt
# minus numpy (see scripts/install_ros_host.sh); the install script installs these
# with pip itself and passes them to rosdep as --skip-keys.

# SciPy >= 1.15: sea_sim's tuning calls differential_evolution(rng=...). Ubuntu 24.04's
# python3-scipy (the standard key python3-scipy) is 1.11, too old. 1.17 needs NumPy >= 1.26.4,
# which is apt's python3-numpy on Ubuntu 24.04 (kept: ROS's apt message modules are built on it).
sea-python3-scipy-pip:
  debian:
    pip:
      packages: ['scipy==1.17.1']
  ubuntu:
    pip:
      packages: ['scipy==1.17.1']

# OSQP 1.x (sea_control.mpc: osqp.SolverStatus, the 1.x settings); no rosdep key.
sea-python3-osqp-pip:
  debian:
    pip:
      packages: ['osqp==1.1.3']
  ubuntu:
    pip:
      packages: ['osqp==1.1.3']

# python-can >= 4.6: cantools 45 requires it. The standard key python3-can is
# Ubuntu 24.04's python3-can 4.1, too old.
sea-python3-can-pip:
  debian:
    pip:
      packages: ['python-can==4.6.1']
  ubuntu:
    pip:
      packages: ['python-can==4.6.1']

# cantools (DBC codec). rosdistro has python3-cantools-pip, unpinned: this key pins it.
sea-python3-cantools-pip:
  debian:
    pip:
      packages: ['cantools==45.1.0']
  ubuntu:
    pip:
      packages: ['cantools==45.1.0']

# canopen (CiA 402 drives: NMT, SDO, PDO, SYNC, EMCY, heartbeat; LocalNode for the
# simulated drive); no rosdep key.
sea-python3-canopen-pip:
  debian:
    pip:
      packages: ['canopen==2.4.1']
  ubuntu:
    pip:
      packages: ['canopen==2.4.1']

# msgpack: python-can's udp_multicast interface (sea_control.can.bus, config/can.yaml) imports it.
# The standard key python3-msgpack is Ubuntu 24.04's 1.0.3; the stack is tested with 1.2.
sea-python3-msgpack-pip:
  debian:
    pip:
      packages: ['msgpack==1.2.4']
  ubuntu:
    pip:
      packages: ['msgpack==1.2.4']

# mcap 1.6 (recorder/reader; the reader uses its record and stream internals); no rosdep key.
sea-python3-mcap-pip:
  debian:
    pip:
      packages: ['mcap==1.6.0']
  ubuntu:
    pip:
      packages: ['mcap==1.6.0']

# mcap-ros2-support 0.6 (the reader uses mcap_ros2._dynamic, a private module: pinned).
# rosdistro's key mcap-ros2-support is unpinned.
sea-python3-mcap-ros2-support-pip:
  debian:
    pip:
      packages: ['mcap-ros2-support==0.6.0']
  ubuntu:
    pip:
      packages: ['mcap-ros2-support==0.6.0']

# zstandard: the MCAP reader decompresses zstd chunks itself; no rosdep key.
sea-python3-zstandard-pip:
  debian:
    pip:
      packages: ['zstandard==0.26.0']
  ubuntu:
    pip:
      packages: ['zstandard==0.26.0']

# lz4: the MCAP reader decompresses lz4 chunks itself (mcap requires it too); no rosdep key.
sea-python3-lz4-pip:
  debian:
    pip:
      packages: ['lz4==4.4.5']
  ubuntu:
    pip:
      packages: ['lz4==4.4.5']

# dask.distributed: sea_sim.analysis.parallel's --backend dask (the robustness sweep); no rosdep key.
sea-python3-dask-distributed-pip:
  debian:
    pip:
      packages: ['dask==2026.11.0', 'distributed==2026.11.0']
  ubuntu:
    pip:
      packages: ['dask==2026.11.0', 'distributed==2026.11.0']

# import-linter: tests/test_architecture.py checks the package layering (.importlinter)
# with it (skipped without it); a test dependency only. No rosdep key.
sea-python3-import-linter-pip:
  debian:
    pip:
      packages: ['import-linter==2.17']
  ubuntu:
    pip:
      packages: ['import-linter==2.17']

# rosbags: sea_control/test/test_bag_folder.py opens the recorder's bag folders with
# this independent rosbag2 reader (skipped without it); a test dependency only.
sea-python3-rosbags-pip:
  debian:
    pip:
      packages: ['rosbags==0.11.9']
  ubuntu:
    pip:
      packages: ['rosbags==0.11.9']
