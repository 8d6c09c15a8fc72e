"""ros2 launch sea_control robot.launch.py namespace:=knee node_id:=2 mode:=mpc_dob record:=knee_run

The robot: the CAN driver (the module with ``node_id`` on the bus), the reference
generator, the DOB and the controller as separate processes in ``namespace``, on
``params_files`` (+ ``can_params_file`` for the driver); with ``record:=NAME`` also
the recorder, writing the bag folder NAME (``NAME/NAME_0.mcap`` + ``metadata.yaml``).
sea_control only: no simulator on a robot (``ros2 launch sea_sim sim.launch.py``).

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
sea_control/test/test_robot_launch.py checks the file's structure instead, and
sea_sim/test/test_ros_params.py the layering the nodes do.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, RegisterEventHandler, Shutdown
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

ARGUMENTS = [
    ("namespace", "", "namespace of every node and topic (one actuator per namespace)"),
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


def generate_launch_description():
    arg = {name: LaunchConfiguration(name) for name, _, _ in ARGUMENTS}
    ns, files, clock = arg["namespace"], arg["params_files"], arg["clock_mode"]
    driver = Node(package="sea_control", executable="can_driver", name="can_driver",
                  namespace=ns, parameters=[arg["can_params_file"], {
                      "params_files": files, "can.node_id": arg["node_id"]}])
    controller = Node(package="sea_control", executable="controller", name="controller",
                      namespace=ns, parameters=[{
                          "params_files": files, "mode": arg["mode"], "clock_mode": clock,
                          "reference_source": arg["reference_source"],
                          "autostart": PythonExpression(["'", arg["autostart"],
                                                         "'.lower() == 'true'"])}])
    nodes = [
        driver,
        Node(package="sea_control", executable="reference", name="reference", namespace=ns,
             condition=IfCondition(PythonExpression(["'", arg["reference_source"],
                                                     "' == 'scenario'"])),
             parameters=[{"params_files": files, "scenario": arg["scenario"]}]),
        Node(package="sea_control", executable="dob", name="dob", namespace=ns,
             parameters=[{"params_files": files, "clock_mode": clock}]),
        controller,
        Node(package="sea_control", executable="recorder", name="recorder", namespace=ns,
             condition=IfCondition(PythonExpression(["'", arg["record"], "' != ''"])),
             parameters=[{"output": arg["record"], "scenario": arg["scenario"],
                          "mode": arg["mode"], "params_files": files}]),
    ]
    ends = [RegisterEventHandler(OnProcessExit(
        target_action=action, on_exit=[Shutdown(reason=f"{label} exited")]))
        for action, label in ((driver, "can_driver"), (controller, "controller"))]
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in ARGUMENTS] + nodes + ends)
