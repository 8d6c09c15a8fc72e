"""ros2 launch sea_control robot.launch.py namespace:=knee node_id:=2 mode:=mpc_dob record:=knee_run

The robot: the CAN driver (the module with ``node_id`` on the bus), the reference
generator, the DOB and the controller in ``namespace``, on ``params_files`` (+
``can_params_file`` for the driver); with ``record:=NAME`` also the recorder,
writing the bag folder NAME (``NAME/NAME_0.mcap`` + ``metadata.yaml``).
sea_control only: no simulator on a robot (``ros2 launch sea_sim sim.launch.py``).

``layout:=robot`` (the default) runs the driver, the reference, the DOB and the
controller in one process (``ros2 run sea_control group``), ``layout:=separate`` each
in its own; the same nodes, topics and parameters either way
(``sea_control.nodes.robot_layout``, which this file only turns into launch
actions). The recorder is always a process of its own.

``params_files`` is a list of stack files layered in order, later keys overriding
(the stack's, an identified model's, a site's overrides):
``params_files:="[/opt/sea/sea.yaml, /opt/sea/model_knee.yaml, /opt/sea/site.yaml]"``
(or one path). The launch only passes the list through: each node layers it with
the stack's one loader (``sea_control.params.load_layered``, through the node's
``params_files`` parameter: every key known, the layers together complete, an error
naming the file), and the recorder stores the merged text.

A safe first start: the controller starts inactive (``autostart:=false``): it
answers every state with zero torque, which arms nothing, until it is activated
by hand (``ros2 lifecycle set /<namespace>/controller configure`` then ``activate``);
the default scenario is ``config/scenarios/check_1nm.yaml`` (1 N m peak). With
``reference_source:=setpoint`` the reference node is not started and the
controller takes an application's setpoints (docs/ros-host.md).

Every node that has a clock takes ``clock_mode`` (the DOB's and the controller's
input QoS and waiting follow it; the driver is real time by nature, so keep the
default ``realtime`` on a robot). The launch ends, and so every node with it,
when the driver or the controller exits (a fault, a stop): nothing keeps
commanding, or waiting for, a motor whose loop is gone.

ROS 2 hosts only: this machine has no ``launch``/``launch_ros`` (not on PyPI);
sea_control/test/test_robot_launch.py checks the processes ``robot_layout`` plans and
this file's structure instead, sea_sim/test/test_robot_process.py runs a robot-layout
process, and sea_sim/test/test_ros_params.py the layering the nodes do.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler, Shutdown
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from sea_control.nodes.robot_layout import robot_processes

ARGUMENTS = [
    ("namespace", "", "namespace of every node and topic (one actuator per namespace)"),
    ("layout", "robot", "robot (driver, reference, DOB and controller in one process) | "
                        "separate (a process each)"),
    ("params_files", PathJoinSubstitution([FindPackageShare("sea_control"), "config",
                                           "sea.yaml"]),
     "the stack's parameter files, layered in order: one path or a list "
     "'[sea.yaml, model.yaml, site.yaml]'"),
    ("can_params_file", PathJoinSubstitution([FindPackageShare("sea_control"), "config",
                                              "can.yaml"]), "the CAN driver's parameter file"),
    ("scenario", PathJoinSubstitution([FindPackageShare("sea_control"), "config", "scenarios",
                                       "check_1nm.yaml"]),
     "Table III row or scenario YAML path (the reference); the default is a 1 N m check"),
    ("reference_source", "scenario", "scenario (the reference node) | setpoint (an "
                                     "application's ~/setpoint)"),
    ("autostart", "false", "controller active at start-up (false: zero torque until "
                           "activated by hand)"),
    ("mode", "mpc_dob", "control law: mpc, mpc_dob, ff_pid_dob, pid, ff_pid, pid_dob"),
    ("clock_mode", "realtime", "realtime | lockstep"),
    ("record", "", "bag folder to record to ('' = no recorder)"),
    ("node_id", "1", "CAN node id of the module (1..127)"),
]


def launch_processes(context):
    """One Node per process ``robot_layout`` plans for the arguments' values, and a
    Shutdown when one holding the driver or the controller exits."""
    values = {name: LaunchConfiguration(name).perform(context) for name, _, _ in ARGUMENTS}
    actions = []
    for p in robot_processes(values):
        node = Node(package="sea_control", executable=p.executable, name=p.name,
                    namespace=values["namespace"], parameters=[*p.files, p.parameters],
                    arguments=list(p.arguments))
        actions.append(node)
        if p.ends_launch:
            actions.append(RegisterEventHandler(OnProcessExit(
                target_action=node, on_exit=[Shutdown(reason=f"{p.executable} exited")])))
    return actions


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in ARGUMENTS] + [OpaqueFunction(function=launch_processes)])
