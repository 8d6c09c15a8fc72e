"""ros2 launch sea_sim sim.launch.py scenario:=1 mode:=mpc_dob clock_mode:=realtime

The simulated actuator: the plant (sea_sim) with sea_control's reference
generator, DOB and controller, as separate processes, all on config/sea.yaml.
The robot without the simulator is ``ros2 launch sea_control robot.launch.py``.
ROS 2 hosts only: this machine has no ros2launch; ``python -m sea_sim.bringup``
is the equivalent here (it also drives the lifecycle nodes' transitions, which
this file leaves to their autostart).
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    params = os.path.join(get_package_share_directory("sea_control"), "config", "sea.yaml")
    scenario = LaunchConfiguration("scenario")
    mode = LaunchConfiguration("mode")
    clock = LaunchConfiguration("clock_mode")
    return LaunchDescription([
        DeclareLaunchArgument("scenario", default_value="1",
                              description="Table III row or scenario YAML path"),
        DeclareLaunchArgument("mode", default_value="mpc_dob"),
        DeclareLaunchArgument("clock_mode", default_value="realtime",
                              description="realtime | lockstep"),
        Node(package="sea_sim", executable="plant", name="plant",
             parameters=[params, {"scenario": scenario, "clock_mode": clock}]),
        Node(package="sea_control", executable="reference", name="reference",
             parameters=[params, {"scenario": scenario}]),
        Node(package="sea_control", executable="dob", name="dob",
             parameters=[params, {"clock_mode": clock}]),
        Node(package="sea_control", executable="controller", name="controller",
             parameters=[params, {"mode": mode, "clock_mode": clock}]),
    ])
