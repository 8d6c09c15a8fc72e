<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sea_control</name>
  <version>0.2.0</version>
  <description>Force control of series elastic actuators: controller (MPC/PID + DOB) nodes, CAN driver, recording tools.</description>
  <maintainer email="sea@example.com">SEA force-control team</maintainer>
  <license>Apache-2.0</license>

  <!-- Every run-time dependency, by rosdep key. sea-*-pip keys are defined in
       rosdep/sea.yaml (pip, pinned as in requirements/constraints.txt); the rest are
       standard rosdep keys. tests/test_manifests.py checks this list against the imports. -->

  <!-- ROS 2 -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sea_msgs</exec_depend>
  <!-- std_msgs: Header (nodes/messages.py); the MCAP recorder reads its .msg from the ament index -->
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- launch/robot.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- numerics: apt's NumPy (ROS's apt message modules are built on it); SciPy >= 1.15 from pip -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>sea-python3-scipy-pip</exec_depend>
  <exec_depend>sea-python3-osqp-pip</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- sysid: the Bode plot of the identified model against the data -->
  <exec_depend>python3-matplotlib</exec_depend>

  <!-- CAN: python-can >= 4.6 (cantools 45 needs it; apt has 4.1), DBC codec;
       msgpack is not imported: python-can's udp_multicast interface needs it -->
  <exec_depend>sea-python3-can-pip</exec_depend>
  <exec_depend>sea-python3-cantools-pip</exec_depend>
  <exec_depend>sea-python3-canopen-pip</exec_depend>
  <exec_depend>sea-python3-msgpack-pip</exec_depend>

  <!-- recording: MCAP (ros2 profile) and the chunk codecs the reader uses itself -->
  <exec_depend>sea-python3-mcap-pip</exec_depend>
  <exec_depend>sea-python3-mcap-ros2-support-pip</exec_depend>
  <exec_depend>sea-python3-zstandard-pip</exec_depend>
  <exec_depend>sea-python3-lz4-pip</exec_depend>

  <!-- test/ (colcon test), with the test helpers the other test folders share -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>
  <test_depend>sea-python3-import-linter-pip</test_depend>
  <test_depend>sea-python3-rosbags-pip</test_depend>
  <test_depend>builtin_interfaces</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
