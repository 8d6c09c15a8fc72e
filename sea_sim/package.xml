<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sea_sim</name>
  <version>0.2.0</version>
  <description>Series elastic actuator plant simulation, bring-up, simulated CAN module, the Table 3 experiments and the benches.</description>
  <maintainer email="sea@example.com">SEA force-control team</maintainer>
  <license>Apache-2.0</license>

  <!-- Every run-time dependency, by rosdep key. sea-*-pip keys are defined in
       rosdep/sea.yaml (pip, pinned as in requirements/constraints.txt); the rest are
       standard rosdep keys. tests/test_manifests.py checks this list against the imports. -->

  <!-- ROS 2 -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sea_msgs</exec_depend>
  <exec_depend>sea_control</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- launch/sim.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- numerics, plots, progress: SciPy >= 1.15 (tuning's rng=) from pip, apt has 1.11 -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>sea-python3-scipy-pip</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <!-- benches: CAN (python-can >= 4.6, cantools) and recording (mcap) -->
  <exec_depend>sea-python3-can-pip</exec_depend>
  <exec_depend>sea-python3-cantools-pip</exec_depend>
  <exec_depend>sea-python3-canopen-pip</exec_depend>
  <exec_depend>sea-python3-mcap-pip</exec_depend>

  <!-- the robustness sweep: backend dask (the Ray backend is optional and not declared) -->
  <exec_depend>sea-python3-dask-distributed-pip</exec_depend>

  <!-- test/ (colcon test) -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>
  <test_depend>sea-python3-import-linter-pip</test_depend>
  <!-- tests/test_install_from_manifests.py reads the wheels' requirements -->
  <test_depend>python3-packaging</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
