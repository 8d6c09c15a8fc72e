"""robot.launch.py: the processes ``sea_control.nodes.robot_layout`` plans for it, in
either layout (every node its parameters, typed, each one the schema declares; the
list of stack files, which each node layers itself: sea_sim/test/test_ros_params.py;
clock_mode to every node that has one; the launch ended by the driver's or the
controller's process), and the file's structure read with ast (``launch`` and
``launch_ros`` are not on PyPI, so it cannot be run here): its arguments, the one
Node per process, the Shutdown. The checker itself is tested on files with each
fault planted."""
import json
import textwrap
from pathlib import Path

import pytest

from launch_structure import (REQUIRED_ARGUMENTS, console_scripts, launch_problems,
                              read_launch_file)
from sea_control.can.config import CanParams
from sea_control.node_params import NODES
from sea_control.nodes.group import parse_nodes
from sea_control.nodes.robot_layout import LAYOUTS, MODULES, robot_processes
from sea_control.params import field_specs

PKG = Path(__file__).resolve().parents[1]          # sea_control/
LAUNCH = PKG / "launch" / "robot.launch.py"
# executable -> its node-local parameters, from the schema
NODE_PARAMETERS = {n: {f for cls in classes for f in field_specs(cls)}
                   for n, classes in NODES.items()}


def _defaults(**changes) -> dict:
    """robot.launch.py's arguments as text, as a launch would perform them."""
    values = {"namespace": "knee", "layout": "robot", "params_files": "/opt/sea/sea.yaml",
              "can_params_file": "/opt/sea/can.yaml", "scenario": "/opt/sea/check_1nm.yaml",
              "reference_source": "scenario", "autostart": "false", "mode": "mpc_dob",
              "clock_mode": "realtime", "record": "", "node_id": "1"}
    return values | changes


def test_robot_launch_declares_every_argument_the_plan_reads_and_ends_with_it():
    s = read_launch_file(LAUNCH)
    assert set(s.arguments) == set(_defaults())
    assert not set(REQUIRED_ARGUMENTS) - set(s.arguments) - {("params_files", "params_file")}
    # the adapter: one Node per planned process, a Shutdown on those that end the launch
    assert [(n.kind, n.package) for n in s.nodes] == [("Node", "sea_control")]
    assert {"namespace", "parameters", "arguments", "name", "executable"} <= s.nodes[0].keywords
    assert s.nodes[0].variable in s.shutdown_on_exit
    assert "launch_processes" in s.functions


@pytest.mark.parametrize("layout", LAYOUTS)
def test_each_layout_gives_every_node_what_the_schema_and_the_launch_ask(layout):
    scripts = console_scripts(PKG / "setup.py")
    values = _defaults(layout=layout, record="knee_run", params_files="[/a.yaml, /b.yaml]",
                       node_id="2", autostart="true")
    procs = robot_processes(values)
    held = [n for p in procs for n in p.nodes]
    assert sorted(held) == sorted(["can_driver", "reference", "dob", "controller", "recorder"])
    for p in procs:
        assert p.executable in scripts, p
        assert p.parameters["params_files"] == ["/a.yaml", "/b.yaml"]
        # every node with a clock gets the launch's clock_mode
        clocked = [n for n in p.nodes if "clock_mode" in NODE_PARAMETERS.get(n, ())]
        params = _params_of(p)
        assert all(params[n]["clock_mode"] == "realtime" for n in clocked)
    # the launch ends with whichever process holds the driver or the controller
    ends = {n for p in procs if p.ends_launch for n in p.nodes}
    assert {"can_driver", "controller"} <= ends and "recorder" not in ends
    by_node = {n: _params_of(p)[n] for p in procs for n in p.nodes}
    assert by_node["can_driver"]["can.node_id"] == 2
    assert by_node["controller"]["autostart"] is True and by_node["controller"]["mode"] == "mpc_dob"
    assert by_node["recorder"]["output"] == "knee_run"
    driver = next(p for p in procs if "can_driver" in p.nodes)
    assert driver.files == ("/opt/sea/can.yaml",)
    # every parameter given is one the node declares (the schema), the shared list aside
    declared = NODE_PARAMETERS | {"can_driver": NODE_PARAMETERS["can_driver"] | {
        f"can.{k}" for k in field_specs(CanParams)}}
    for node, params in by_node.items():
        assert set(params) - {"params_files"} <= declared[node], node


def _params_of(p) -> dict:
    """{node: the parameters it gets} for one planned process (a group: its --params
    on top of the process's own)."""
    if p.executable != "group":
        return {p.nodes[0]: p.parameters}
    args = list(p.arguments)
    nodes = parse_nodes(args[i + 1] for i, a in enumerate(args) if a == "--node")
    per_node = json.loads(args[args.index("--params") + 1])
    assert [m for _, m in nodes] == [MODULES[n] for n in p.nodes]
    return {n: p.parameters | per_node.get(n, {}) for n, _ in nodes}


def test_the_robot_layout_is_one_group_and_without_a_scenario_has_no_reference():
    procs = robot_processes(_defaults(reference_source="setpoint"))
    assert [p.executable for p in procs] == ["group"]
    assert procs[0].name is None          # each node of the group keeps its own name
    assert procs[0].nodes == ("can_driver", "dob", "controller")
    separate = robot_processes(_defaults(layout="separate"))
    assert [p.executable for p in separate] == ["can_driver", "reference", "dob", "controller"]


@pytest.mark.parametrize("key, value", [("layout", "one"), ("node_id", "0"), ("node_id", "x"),
                                        ("autostart", "yes"), ("reference_source", "app"),
                                        ("params_files", "[]"), ("params_files", "[1, 2]")])
def test_a_bad_launch_argument_is_one_error_naming_it(key, value):
    with pytest.raises(ValueError, match=f"^{key}: "):
        robot_processes(_defaults(**{key: value}))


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
    assert kinds.count("OpaqueFunction") == 1
