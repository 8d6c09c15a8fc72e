"""Several nodes in one process: a process group of bring-up, or a robot's actuators.

    python -m sea_control.nodes.group --node controller=sea_control.nodes.controller_node \
        --node dob=sea_control.nodes.dob_node --params '{"controller": {"mode": "mpc_dob"}}' \
        --ros-args --params-file config/sea.yaml

Each node stays its own node on its own topics; they share one process and one
EventsExecutor (``runner.run_nodes``), so a message between them crosses no
process boundary (local delivery, docs/real-time.md), and the process runs under
``config/fastdds_local_delivery.xml`` (unless a profile is exported): DDS does not
match its nodes with each other, so what it publishes for a subscriber outside
(the recorder) does not come back to its own readers. ``--params`` gives each node
its own parameters (ROS's ``-p`` would set them for every node of the process).

A node's name may carry a namespace, ``knee/controller=...``: that node runs
under ``/knee`` (its topics ``/knee/state`` ...), so several actuators share one
process, each its own driver, DOB and controller (``ros2 run sea_control group``,
robot.launch.py ``layout:=robot``; docs/ros-host.md). Its ``--params`` key is the
same ``knee/controller``. A namespace given with ``--ros-args -r __ns:=/robot`` (how
a launch file's ``namespace`` reaches a process) comes before it (``/robot/knee``):
the group takes that remap out of the arguments (rcl would give it to every node in
place of its own namespace) and puts it in front of each node's.

At start-up each node that starts itself (``autostart``) is configured as it is
made, and all of them are activated, in the ``--node`` order, once every node
exists (``runner.start_nodes``); then the executor spins.

The process ends when every node that runs a scenario (a ``finished`` attribute:
the plant) has finished, or on SIGINT/SIGTERM. A robot runs ``can_driver`` +
``controller`` + ``dob`` (+ ``reference``) this way. Exit status: that of
``runner.run_nodes`` (2: one line naming the argument).
"""
from __future__ import annotations

import importlib
import json
import re
import sys

from rclpy.parameter import Parameter

from sea_control.nodes.runner import CONFIG_ERROR_EXIT, run_nodes

__all__ = ["parse_nodes", "node_class", "take_namespace", "main"]


_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*")


def parse_nodes(specs) -> list[tuple[str, str]]:
    """``["name=module", "ns/name=module", ...]`` -> [(name, module)]; ValueError
    naming a bad one."""
    out, seen = [], set()
    for spec in specs:
        name, sep, module = spec.partition("=")
        if not sep or not name or not module:
            raise ValueError(f"--node {spec!r}: expected NAME=MODULE or NAMESPACE/NAME=MODULE")
        if not _NAME.fullmatch(name):
            raise ValueError(f"--node {spec!r}: {name!r} is not a node name (letters, "
                             f"digits and '_', namespaces separated by '/')")
        if name in seen:
            raise ValueError(f"--node {name!r} given twice")
        seen.add(name)
        out.append((name, module))
    if not out:
        raise ValueError("no --node given")
    return out


def node_class(module: str):
    """The node class a node module exports (the name in ``__all__`` ending in Node)."""
    mod = importlib.import_module(module)
    names = [a for a in getattr(mod, "__all__", ()) if a.endswith("Node")]
    if not names:
        raise ValueError(f"module {module!r} exports no node class")
    return getattr(mod, names[0])


def take_namespace(ros_args: list[str]) -> tuple[str, list[str]]:
    """The process's ``-r __ns:=NS`` (``--remap``) out of ``ros_args``: (NS or "",
    the arguments without it)."""
    out, namespace, i = [], "", 0
    while i < len(ros_args):
        arg = ros_args[i]
        if arg in ("-r", "--remap") and i + 1 < len(ros_args) and \
                ros_args[i + 1].startswith("__ns:="):
            namespace = ros_args[i + 1].partition(":=")[2]
            i += 2
            continue
        out.append(arg)
        i += 1
    return namespace.rstrip("/"), out


def _factory(name: str, cls, params: dict, outer: str = ""):
    """``name`` ``ns/.../label``: the node under the namespace ``ns/...``, below the
    process's ``outer`` one."""
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    inner = name.rpartition("/")[0]
    namespace = "/".join(x for x in (outer, inner) if x)

    def make():
        if namespace:
            return cls(namespace=namespace, parameter_overrides=overrides)
        return cls(parameter_overrides=overrides)
    make.node_name = name
    return make


def _until(nodes) -> bool:
    runs = [n for n in nodes if hasattr(n, "finished")]
    return bool(runs) and all(n.finished for n in runs)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    split = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    own, ros = argv[:split], argv[split:]
    specs, params = [], {}
    try:
        it = iter(own)
        for arg in it:
            if arg == "--node":
                specs.append(next(it))
            elif arg == "--params":
                params = json.loads(next(it))
                if not isinstance(params, dict):
                    raise ValueError("--params must be a JSON object {node: {key: value}}")
            else:
                raise ValueError(f"unknown argument {arg!r}")
        nodes = parse_nodes(specs)
        unknown = set(params) - {n for n, _ in nodes}
        if unknown:
            raise ValueError(f"--params for nodes not in the group: {', '.join(sorted(unknown))}")
        outer, ros = take_namespace(ros)
        factories = [_factory(n, node_class(m), params.get(n, {}), outer) for n, m in nodes]
    except StopIteration:
        print("group: error: an option is missing its value", file=sys.stderr)
        return CONFIG_ERROR_EXIT
    except (ValueError, ImportError) as err:
        print(f"group: error: {err}", file=sys.stderr)
        return CONFIG_ERROR_EXIT
    # the nodes hand their messages to each other (intra): DDS need not match them
    return run_nodes(factories, ros, until=_until, local_delivery=True)


if __name__ == "__main__":
    raise SystemExit(main())
