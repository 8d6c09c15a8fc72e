"""ros2 launch sea_sim sim.launch.py scenario:=1 mode:=mpc_dob clock_mode:=lockstep record:=s1

The simulated actuator: the plant (sea_sim) with sea_control's reference
generator, DOB and controller, as separate processes in ``namespace``, all on
``params_file``; with ``record:=NAME`` also the recorder (bag folder NAME).
``driver:=can`` puts the CAN path in the plant's place: sea_control's CAN driver
and sea_sim's simulated module (``node_id``) on a UDP multicast bus, real time.
The robot without the simulator is ``ros2 launch sea_control robot.launch.py``.

Every node that has a clock takes ``clock_mode``. The launch ends when the run
does: the plant exits after the scenario and everything is shut down with it
(also when the controller, the driver or the module exits). With ``driver:=can``
the module has no end of its own: stop it with Ctrl-C.

ROS 2 hosts only: this machine has no ``launch``/``launch_ros`` (not on PyPI);
``python -m sea_sim.sim.bringup`` is the equivalent here (it also drives the lifecycle
transitions, which this file leaves to the nodes' autostart), and
sea_sim/test/test_launch_files.py checks this file's structure.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, RegisterEventHandler, Shutdown
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.substitutions import (EqualsSubstitution, LaunchConfiguration, PathJoinSubstitution,
                                  PythonExpression)
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackagePrefix, FindPackageShare

# the simulated bus of driver:=can (python-can udp_multicast, as the CAN bench uses)
CAN_GROUP = "239.74.163.2"

ARGUMENTS = [
    ("namespace", "", "namespace of every node and topic"),
    ("params_file", PathJoinSubstitution([FindPackageShare("sea_control"), "config",
                                          "sea.yaml"]), "the stack's parameter file"),
    ("scenario", "1", "Table III row or scenario YAML path"),
    ("mode", "mpc_dob", "control law: mpc, mpc_dob, ff_pid_dob, pid, ff_pid, pid_dob"),
    ("clock_mode", "realtime", "realtime | lockstep (driver:=plant only)"),
    ("record", "", "bag folder to record to ('' = no recorder)"),
    ("node_id", "1", "CAN node id of the simulated module (driver:=can)"),
    ("driver", "plant", "plant (the simulator node) | can (CAN driver + simulated module)"),
]


def generate_launch_description():
    arg = {name: LaunchConfiguration(name) for name, _, _ in ARGUMENTS}
    ns, params, clock = arg["namespace"], arg["params_file"], arg["clock_mode"]
    use_plant = IfCondition(EqualsSubstitution(arg["driver"], "plant"))
    use_can = IfCondition(EqualsSubstitution(arg["driver"], "can"))
    plant = Node(package="sea_sim", executable="plant", name="plant", namespace=ns,
                 condition=use_plant,
                 parameters=[params, {"scenario": arg["scenario"], "clock_mode": clock}])
    driver = Node(package="sea_control", executable="can_driver", name="can_driver",
                  namespace=ns, condition=use_can,
                  parameters=[params, PathJoinSubstitution([FindPackageShare("sea_control"),
                                                            "config", "can.yaml"]),
                              {"can.interface": "udp_multicast", "can.channel": CAN_GROUP,
                               "can.node_id": arg["node_id"]}])
    module = ExecuteProcess(
        name="can_module", condition=use_can, output="screen",
        cmd=[PathJoinSubstitution([FindPackagePrefix("sea_sim"), "lib", "sea_sim",
                                   "can_module"]),
             "--interface", "udp_multicast", "--channel", CAN_GROUP,
             "--node-id", arg["node_id"], "--scenario", arg["scenario"], "--config", params])
    controller = Node(package="sea_control", executable="controller", name="controller",
                      namespace=ns, parameters=[params, {"mode": arg["mode"],
                                                         "clock_mode": clock}])
    nodes = [
        plant, driver, module,
        Node(package="sea_control", executable="reference", name="reference", namespace=ns,
             parameters=[params, {"scenario": arg["scenario"]}]),
        Node(package="sea_control", executable="dob", name="dob", namespace=ns,
             parameters=[params, {"clock_mode": clock}]),
        controller,
        Node(package="sea_control", executable="recorder", name="recorder", namespace=ns,
             condition=IfCondition(PythonExpression(["'", arg["record"], "' != ''"])),
             parameters=[{"output": arg["record"], "scenario": arg["scenario"],
                          "mode": arg["mode"], "params_file": params}]),
    ]
    ends = [RegisterEventHandler(OnProcessExit(
        target_action=action, on_exit=[Shutdown(reason=f"{label} exited: the run is over")]))
        for action, label in ((plant, "plant"), (controller, "controller"),
                              (driver, "can_driver"), (module, "can_module"))]
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in ARGUMENTS] + nodes + ends)
