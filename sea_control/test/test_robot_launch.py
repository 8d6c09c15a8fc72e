"""robot.launch.py's structure, read with ast (``launch``/``launch_ros`` are not on
PyPI, so the file cannot be run here): the arguments, every node in the
namespace with the list of stack files (``params_files``, which the node layers
itself: sea_sim/test/test_ros_params.py), clock_mode to every node that has one, and a
Shutdown when the driver or the controller exits. The checker itself is tested on
files with each fault planted."""
import textwrap
from pathlib import Path

import pytest

from launch_structure import launch_problems, read_launch_file
from sea_control.node_params import NODES
from sea_control.params import field_specs

PKG = Path(__file__).resolve().parents[1]          # sea_control/
LAUNCH = PKG / "launch" / "robot.launch.py"
# executable -> its node-local parameters, from the schema
NODE_PARAMETERS = {n: {f for cls in classes for f in field_specs(cls)}
                   for n, classes in NODES.items()}


def test_robot_launch_declares_every_argument_and_ends_with_the_driver_or_controller():
    s = read_launch_file(LAUNCH)
    assert launch_problems(s, {"sea_control": PKG}, ["driver", "controller"],
                           NODE_PARAMETERS) == []
    assert {n.executable for n in s.nodes} == {"can_driver", "reference", "dob", "controller",
                                              "recorder"}
    by_exe = {n.executable: n for n in s.nodes}
    # the nodes with a clock get it; the driver its node id; the recorder the bag name
    assert {e for e, n in by_exe.items() if "clock_mode" in n.parameter_keys} == \
        {"dob", "controller"}
    assert "can.node_id" in by_exe["can_driver"].parameter_keys
    assert "output" in by_exe["recorder"].parameter_keys
    # every node, the recorder too, gets the list of stack files to layer, and no single
    # stack file beside it (the driver's one plain file: its CAN parameters)
    assert "params_files" in s.arguments and "params_file" not in s.arguments
    assert all("params_files" in n.parameter_keys for n in s.nodes)
    assert {e: n.parameter_names for e, n in by_exe.items() if n.parameter_names} == {}
    assert "can_params_file" in s.arguments
    assert "condition" in by_exe["recorder"].keywords


def test_the_nodes_with_a_clock_are_the_ones_the_schema_says():
    assert {n for n, p in NODE_PARAMETERS.items() if "clock_mode" in p} == \
        {"controller", "dob", "plant"}


GOOD = '''
from launch_ros.actions import Node
ARGUMENTS = [
    ("namespace", "", ""), ("params_file", "", ""), ("mode", "", ""),
    ("clock_mode", "", ""), ("record", "", ""), ("node_id", "", "")]
def generate_launch_description():
    ctl = Node(package="sea_control", executable="controller", namespace=ns,
               parameters=[params, {"mode": m, "clock_mode": clock}])
    dob = Node(package="sea_control", executable="dob", namespace=ns,
               parameters=[params, {"clock_mode": clock}])
    return [RegisterEventHandler(OnProcessExit(target_action=ctl,
                                               on_exit=[Shutdown(reason="x")]))]
'''


@pytest.mark.parametrize("fault, old, new", [
    ("argument 'node_id' not declared", '("node_id", "", "")', '("nodeid", "", "")'),
    ("dob: declares clock_mode but the launch does not pass it",
     'parameters=[params, {"clock_mode": clock}]', 'parameters=[params]'),
    ("dob: no namespace", 'executable="dob", namespace=ns,', 'executable="dob",'),
    ("controller: not given the parameter file",
     'parameters=[params, {"mode"', 'parameters=[{"mode"'),
    ("no OnProcessExit -> Shutdown for 'ctl'", 'on_exit=[Shutdown(reason="x")]', 'on_exit=[]'),
    ("sea_control/dobb: no such console script", 'executable="dob"', 'executable="dobb"'),
])
def test_the_checker_finds_each_planted_fault(tmp_path, fault, old, new):
    good = tmp_path / "good.launch.py"
    good.write_text(textwrap.dedent(GOOD))
    assert launch_problems(read_launch_file(good), {"sea_control": PKG}, ["ctl"],
                           NODE_PARAMETERS) == []
    assert GOOD.count(old) == 1
    bad = tmp_path / "bad.launch.py"
    bad.write_text(textwrap.dedent(GOOD.replace(old, new)))
    problems = launch_problems(read_launch_file(bad), {"sea_control": PKG}, ["ctl"],
                               NODE_PARAMETERS)
    assert len(problems) == 1 and fault in problems[0], problems


def test_robot_launch_builds_where_launch_is_installed():
    """On a ROS 2 host (skipped here: launch is not on PyPI): the description builds."""
    import importlib.util
    pytest.importorskip("launch_ros")
    spec = importlib.util.spec_from_file_location("robot_launch", LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    kinds = [type(e).__name__ for e in module.generate_launch_description().entities]
    assert kinds.count("DeclareLaunchArgument") == len(read_launch_file(LAUNCH).arguments)
    assert kinds.count("Node") == 5 and kinds.count("RegisterEventHandler") == 2
