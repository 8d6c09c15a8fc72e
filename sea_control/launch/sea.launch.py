"""ros2 launch sea_control sea.launch.py scenario:=1 mode:=mpc_dob clock_mode:=realtime

The simulated actuator (plant + reference), the DOB and the controller as separate
processes, all on config/sea.yaml. With ``driver:=can`` the CAN driver replaces the
plant (the reference still comes from the scenario). ROS 2 hosts only: this
machine has no ros2launch; ``bringup`` is the equivalent here.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    config = os.path.join(get_package_share_directory("sea_control"), "config")
    params = os.path.join(config, "sea.yaml")
    scenario = LaunchConfiguration("scenario")
    mode = LaunchConfiguration("mode")
    clock = LaunchConfiguration("clock_mode")
    use_can = PythonExpression(["'", LaunchConfiguration("driver"), "' == 'can'"])
    return LaunchDescription([
        DeclareLaunchArgument("scenario", default_value="1"),
        DeclareLaunchArgument("mode", default_value="mpc_dob"),
        DeclareLaunchArgument("clock_mode", default_value="realtime"),
        DeclareLaunchArgument("driver", default_value="sim", description="sim | can"),
        Node(package="sea_sim", executable="plant", name="plant", condition=UnlessCondition(use_can),
             parameters=[params, {"scenario": scenario, "clock_mode": clock}]),
        Node(package="sea_control", executable="can_driver", name="can_driver",
             condition=IfCondition(use_can),
             parameters=[params, os.path.join(config, "can.yaml")]),
        Node(package="sea_sim", executable="reference", name="reference",
             parameters=[params, {"scenario": scenario}]),
        Node(package="sea_control", executable="dob", name="dob", parameters=[params]),
        Node(package="sea_control", executable="controller", name="controller",
             parameters=[params, {"mode": mode, "clock_mode": clock}]),
    ])
