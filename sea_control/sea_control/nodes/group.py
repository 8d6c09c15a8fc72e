"""Several nodes in one process: a process group of bring-up.

    python -m sea_control.nodes.group --node controller=sea_control.nodes.controller_node \
        --node dob=sea_control.nodes.dob_node --params '{"controller": {"mode": "mpc_dob"}}' \
        --ros-args --params-file config/sea.yaml

Each node stays its own node on its own topics; they share one process and one
EventsExecutor (``runner.run_nodes``), so a message between them crosses no
process boundary. ``--params`` gives each node its own parameters (ROS's ``-p``
would set them for every node of the process). The process ends when every node
that runs a scenario (a ``finished`` attribute: the plant) has finished, or on
SIGINT/SIGTERM. A robot runs ``can_driver`` + ``controller`` + ``dob`` this way.
Exit status: that of ``runner.run_nodes`` (2: one line naming the argument).
"""
from __future__ import annotations

import importlib
import json
import sys

from rclpy.parameter import Parameter

from sea_control.nodes.runner import CONFIG_ERROR_EXIT, run_nodes

__all__ = ["parse_nodes", "node_class", "main"]


def parse_nodes(specs) -> list[tuple[str, str]]:
    """``["name=module", ...]`` -> [(name, module)]; ValueError naming a bad one."""
    out, seen = [], set()
    for spec in specs:
        name, sep, module = spec.partition("=")
        if not sep or not name or not module:
            raise ValueError(f"--node {spec!r}: expected NAME=MODULE")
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


def _factory(name: str, cls, params: dict):
    overrides = [Parameter(k, value=v) for k, v in params.items()]

    def make():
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
        factories = [_factory(n, node_class(m), params.get(n, {})) for n, m in nodes]
    except StopIteration:
        print("group: error: an option is missing its value", file=sys.stderr)
        return CONFIG_ERROR_EXIT
    except (ValueError, ImportError) as err:
        print(f"group: error: {err}", file=sys.stderr)
        return CONFIG_ERROR_EXIT
    return run_nodes(factories, ros, until=_until)


if __name__ == "__main__":
    raise SystemExit(main())
