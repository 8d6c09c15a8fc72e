"""What robot.launch.py starts for one actuator, as plain data (no ``launch`` import).

    plan = robot_processes({"layout": "robot", "params_files": "[a.yaml, b.yaml]",
                            "node_id": "2", "mode": "mpc_dob", ...})
    for p in plan: ...   # one launch_ros Node per Process (robot.launch.py)

Two layouts of the same nodes, on the same topics (docs/ros-host.md, sections 3 and 4):

* ``separate``: the CAN driver, the reference, the DOB and the controller each in
  a process of its own (``ros2 run sea_control <node>``);
* ``robot``: those four in one process (``ros2 run sea_control group``, the robot
  layout of docs/real-time.md: a message between them crosses no process
  boundary, so the actuator costs about a fifth of the CPU of the separate
  processes: ``realtime.robot.cpu_us_per_period`` against
  ``realtime.separate.cpu_us_per_period`` of ``results/bench_ros.json``).

Either way the recorder (``record:=NAME``; its own main) is a process of its own,
and the launch ends when the process holding the driver or the controller exits.
The values come in as the launch arguments' text and go out typed (``node_id`` an
int, ``autostart`` a bool, ``params_files`` a list of paths), so a launch and a test
give each node the same parameters; a bad value raises ValueError naming the
argument.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Mapping

import yaml

__all__ = ["Process", "robot_processes", "node_parameters", "group_arguments", "LAYOUTS", "GROUPED",
           "MODULES", "params_files_list"]

LAYOUTS = ("separate", "robot")
# the nodes the robot layout puts in one process, in the order they start (the driver
# first: the controller's first state comes from it); each one's module
MODULES = {"can_driver": "sea_control.nodes.can_driver_node",
           "reference": "sea_control.nodes.reference_node",
           "dob": "sea_control.nodes.dob_node",
           "controller": "sea_control.nodes.controller_node"}
GROUPED = tuple(MODULES)
REFERENCE_SOURCES = ("scenario", "setpoint")


@dataclass(frozen=True)
class Process:
    """One process of the launch: ``executable`` (a console script of sea_control),
    its node ``name`` (None for a group: each node its own), ``files`` (parameter
    files, before ``parameters``), ``parameters`` (typed), ``arguments`` (before
    ``--ros-args``), ``nodes`` (the nodes it holds), ``ends_launch`` (its exit ends
    the launch)."""
    executable: str
    name: str | None
    files: tuple[str, ...] = ()
    parameters: dict = field(default_factory=dict)
    arguments: tuple[str, ...] = ()
    nodes: tuple[str, ...] = ()
    ends_launch: bool = False


def params_files_list(text: str) -> list[str]:
    """``params_files``'s text, one path or a YAML list ``[a.yaml, b.yaml]``, as a list
    of paths."""
    text = text.strip()
    value = yaml.safe_load(text) if text.startswith("[") else text
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or \
            not all(isinstance(v, str) and v.strip() for v in value):
        raise ValueError(f"params_files: {text!r} is neither a path nor a list of paths")
    return [v.strip() for v in value]


def _bool(name: str, text: str) -> bool:
    low = str(text).strip().lower()
    if low not in ("true", "false"):
        raise ValueError(f"{name}: {text!r} is not true or false")
    return low == "true"


def _node_id(text: str) -> int:
    try:
        value = int(str(text).strip())
    except ValueError:
        value = 0
    if not 1 <= value <= 127:
        raise ValueError(f"node_id: {text!r} is not a CAN node id (1..127)")
    return value


def node_parameters(args: Mapping[str, str]) -> dict[str, dict]:
    """Each grouped node's own parameters (the shared ``params_files`` aside), in
    ``GROUPED``'s order, from the launch arguments' text ``args``."""
    source = args["reference_source"]
    if source not in REFERENCE_SOURCES:
        raise ValueError(f"reference_source: {source!r} is not one of "
                         f"{', '.join(REFERENCE_SOURCES)}")
    out = {"can_driver": {"can.node_id": _node_id(args["node_id"])},
           "reference": {"scenario": args["scenario"]},
           "dob": {"clock_mode": args["clock_mode"]},
           "controller": {"mode": args["mode"], "clock_mode": args["clock_mode"],
                          "reference_source": source,
                          "autostart": _bool("autostart", args["autostart"])}}
    if source == "setpoint":   # the controller takes an application's setpoints
        del out["reference"]
    return out


def group_arguments(nodes: Mapping[str, dict], modules: Mapping[str, str] = MODULES) -> list[str]:
    """``group``'s own arguments (before ``--ros-args``) for ``nodes`` {name: its
    parameters}: a name may carry a namespace (``knee/controller``), its module is
    that of the name's last part in ``modules`` (default ``MODULES``; a simulator
    adds its plant node's)."""
    out, params = [], {}
    for name, values in nodes.items():
        out += ["--node", f"{name}={modules[name.rpartition('/')[2]]}"]
        if values:
            params[name] = dict(values)
    return out + (["--params", json.dumps(params, sort_keys=True)] if params else [])


def robot_processes(args: Mapping[str, str]) -> list[Process]:
    """The processes of robot.launch.py for its arguments' text ``args`` (``layout``,
    ``params_files``, ``can_params_file``, ``scenario``, ``reference_source``,
    ``autostart``, ``mode``, ``clock_mode``, ``record``, ``node_id``)."""
    layout = args["layout"]
    if layout not in LAYOUTS:
        raise ValueError(f"layout: {layout!r} is not one of {', '.join(LAYOUTS)}")
    shared = {"params_files": params_files_list(args["params_files"])}
    nodes = node_parameters(args)
    can_file = (args["can_params_file"],)
    if layout == "robot":
        procs = [Process("group", None, can_file, shared, tuple(group_arguments(nodes)),
                         tuple(nodes), ends_launch=True)]
    else:
        procs = [Process(n, n, can_file if n == "can_driver" else (), shared | values,
                         nodes=(n,), ends_launch=n in ("can_driver", "controller"))
                 for n, values in nodes.items()]
    if args["record"]:
        procs.append(Process("recorder", "recorder", (), shared | {
            "output": args["record"], "scenario": args["scenario"], "mode": args["mode"]},
            nodes=("recorder",)))
    return procs
