"""ros2 launch sea_control robot.launch.py scenario:=1 mode:=mpc_dob record:=run.mcap

The robot: the CAN driver (the actuator on the bus), the reference generator
(the scenario's reference), the DOB and the controller as separate processes,
all on config/sea.yaml (+ config/can.yaml for the driver); with ``record:=PATH``
also the MCAP recorder. sea_control only: no simulator on a robot (the simulated
actuator is ``ros2 launch sea_sim sim.launch.py``). ROS 2 hosts only: this
machine has no ros2launch (not run here).
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    config = os.path.join(get_package_share_directory("sea_control"), "config")
    params = os.path.join(config, "sea.yaml")
    scenario = LaunchConfiguration("scenario")
    mode = LaunchConfiguration("mode")
    record = LaunchConfiguration("record")
    return LaunchDescription([
        DeclareLaunchArgument("scenario", default_value="1",
                              description="Table III row or scenario YAML path"),
        DeclareLaunchArgument("mode", default_value="mpc_dob"),
        DeclareLaunchArgument("record", default_value="",
                              description="MCAP file to record to ('' = no recorder)"),
        Node(package="sea_control", executable="can_driver", name="can_driver",
             parameters=[params, os.path.join(config, "can.yaml")]),
        Node(package="sea_control", executable="reference", name="reference",
             parameters=[params, {"scenario": scenario}]),
        Node(package="sea_control", executable="dob", name="dob", parameters=[params]),
        Node(package="sea_control", executable="controller", name="controller",
             parameters=[params, {"mode": mode, "clock_mode": "realtime"}]),
        Node(package="sea_control", executable="recorder", name="recorder",
             condition=IfCondition(PythonExpression(["'", record, "' != ''"])),
             parameters=[params, {"output": record, "scenario": scenario, "mode": mode,
                                  "params_file": params}]),
    ])
