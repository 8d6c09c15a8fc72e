"""What a ROS 2 launch file of this project declares, read with ``ast``.

The ``launch``/``launch_ros`` packages are not on PyPI, so a launch file cannot be
run or even imported on a machine without a ROS 2 install; this reads its
structure from the source instead. Test code: the launch files' tests use it
(sea_control/test/test_robot_launch.py, sea_sim/test/test_sim_launch.py):

* ``arguments``: names declared, from an ``ARGUMENTS`` list of
  ``(name, default, description)`` tuples or ``DeclareLaunchArgument("name", ...)``;
* ``nodes``: every ``Node(...)`` / ``ExecuteProcess(...)`` call, with its package,
  executable, keyword names, the names and dict keys in ``parameters``, and the
  variable it is assigned to;
* ``shutdown_on_exit``: variables that an ``OnProcessExit(target_action=...)`` with
  a ``Shutdown`` in its ``on_exit`` watches (directly, or through a loop over a tuple
  of ``(variable, label)`` pairs or of variables).
"""
from __future__ import annotations

import ast
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping

__all__ = ["LaunchNode", "LaunchStructure", "read_launch_file", "console_scripts",
           "launch_problems", "REQUIRED_ARGUMENTS"]


@dataclass
class LaunchNode:
    kind: str                      # 'Node' or 'ExecuteProcess'
    package: str | None
    executable: str | None
    variable: str | None           # the name it is assigned to, if any
    keywords: set[str] = field(default_factory=set)
    parameter_names: list[str] = field(default_factory=list)   # plain names in parameters=[]
    parameter_keys: set[str] = field(default_factory=set)      # keys of dicts in parameters=[]
    keyword_names: dict[str, str] = field(default_factory=dict)  # keyword -> variable given


@dataclass
class LaunchStructure:
    path: Path
    arguments: list[str]
    nodes: list[LaunchNode]
    shutdown_on_exit: set[str]
    functions: set[str]


def _const(node):
    return node.value if isinstance(node, ast.Constant) else None


def _call_name(call: ast.Call) -> str | None:
    f = call.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None


def _launch_node(call: ast.Call, variable: str | None) -> LaunchNode:
    kw = {k.arg: k.value for k in call.keywords if k.arg}
    node = LaunchNode(_call_name(call), _const(kw.get("package")),
                      _const(kw.get("executable")), variable, set(kw))
    node.keyword_names = {k: v.id for k, v in kw.items() if isinstance(v, ast.Name)}
    params = kw.get("parameters")
    if isinstance(params, ast.List):
        for item in params.elts:
            if isinstance(item, ast.Name):
                node.parameter_names.append(item.id)
            elif isinstance(item, ast.Dict):
                node.parameter_keys |= {_const(k) for k in item.keys if _const(k) is not None}
    if node.kind == "ExecuteProcess" and node.executable is None:
        node.executable = _const(kw.get("name"))
    return node


def _targets(node: ast.AST) -> list[str]:
    """Variable names an expression stands for: a name, or a tuple of names or of
    (name, label) pairs (as in ``for action, label in ((plant, "plant"), ...)``)."""
    if isinstance(node, ast.Name):
        return [node.id]
    if isinstance(node, (ast.Tuple, ast.List)):
        out = []
        for e in node.elts:
            if isinstance(e, (ast.Tuple, ast.List)) and e.elts:
                out += _targets(e.elts[0])
            else:
                out += _targets(e)
        return out
    return []


def read_launch_file(path: Path | str) -> LaunchStructure:
    path = Path(path)
    tree = ast.parse(path.read_text(), str(path))
    assigned: dict[int, str] = {}
    for n in ast.walk(tree):
        if isinstance(n, ast.Assign) and isinstance(n.value, ast.Call) \
                and len(n.targets) == 1 and isinstance(n.targets[0], ast.Name):
            assigned[id(n.value)] = n.targets[0].id
    arguments, nodes, shutdown = [], [], set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "ARGUMENTS"
                                             for t in n.targets):
            arguments += [_const(e.elts[0]) for e in n.value.elts
                          if isinstance(e, ast.Tuple) and e.elts]
        if not isinstance(n, ast.Call):
            continue
        name = _call_name(n)
        if name == "DeclareLaunchArgument" and n.args and _const(n.args[0]) is not None:
            arguments.append(_const(n.args[0]))
        elif name in ("Node", "ExecuteProcess"):
            nodes.append(_launch_node(n, assigned.get(id(n))))
        elif name == "OnProcessExit":
            kw = {k.arg: k.value for k in n.keywords}
            on_exit = kw.get("on_exit")
            if on_exit is None or not any(isinstance(c, ast.Call) and _call_name(c) == "Shutdown"
                                          for c in ast.walk(on_exit)):
                continue
            target = kw.get("target_action")
            if isinstance(target, ast.Name):
                names = [target.id]
                # a loop variable: the names of the loop's iterable
                for loop in ast.walk(tree):
                    if isinstance(loop, ast.comprehension) and target.id in _targets(loop.target):
                        names = _targets(loop.iter)
                shutdown |= set(names)
    functions = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    return LaunchStructure(path, arguments, nodes, shutdown, functions)


def console_scripts(setup_py: Path | str) -> dict[str, str]:
    """``name -> module`` of a setup.py's console_scripts (read with ast)."""
    tree = ast.parse(Path(setup_py).read_text())
    out = {}
    for n in ast.walk(tree):
        if isinstance(n, ast.Dict):
            for k, v in zip(n.keys, n.values):
                if _const(k) == "console_scripts" and isinstance(v, ast.List):
                    for e in v.elts:
                        name, _, target = str(_const(e)).partition("=")
                        out[name.strip()] = target.strip().split(":")[0]
    return out


# each: a name, or a tuple of names of which one is declared (the stack's one file, or
# its list of layered files)
REQUIRED_ARGUMENTS = ("namespace", ("params_files", "params_file"), "mode", "clock_mode",
                      "record", "node_id")
def launch_problems(structure: LaunchStructure, packages: Mapping[str, Path],
                    must_end_with: Iterable[str], node_parameters: Mapping[str, Iterable[str]],
                    stack_params: str = "params") -> list[str]:
    """What is wrong with a launch file of this project, one line each (empty: nothing).

    ``packages``: package name -> its source folder (holding setup.py);
    ``node_parameters``: executable -> the node-local parameters it declares (the
    schema, sea_control.node_params). Rules: the common arguments are declared;
    every Node runs a console script its package has, in the ``namespace``; a node
    that has ``clock_mode`` gets it; every node but the recorder gets the stack's
    parameter file (variable ``stack_params``) or a ``params_files`` key (the list
    the node layers itself); the launch shuts down when any of ``must_end_with``
    (variables) exits."""
    out = []
    name = structure.path.name
    if "generate_launch_description" not in structure.functions:
        out.append(f"{name}: no generate_launch_description()")
    for wanted in REQUIRED_ARGUMENTS:
        names = wanted if isinstance(wanted, tuple) else (wanted,)
        if not any(a in structure.arguments for a in names):
            out.append(f"{name}: argument '{' or '.join(names)}' not declared")
    scripts = {pkg: console_scripts(root / "setup.py") for pkg, root in packages.items()}
    for node in structure.nodes:
        if node.kind != "Node":
            continue
        label = f"{name}: {node.package}/{node.executable}"
        if node.executable not in scripts.get(node.package, {}):
            out.append(f"{label}: no such console script in {node.package}/setup.py")
            continue
        if "namespace" not in node.keywords:
            out.append(f"{label}: no namespace")
        if "clock_mode" in set(node_parameters.get(node.executable, ())) \
                and "clock_mode" not in node.parameter_keys:
            out.append(f"{label}: declares clock_mode but the launch does not pass it")
        if node.executable != "recorder" and stack_params not in node.parameter_names \
                and "params_files" not in node.parameter_keys:
            out.append(f"{label}: not given the parameter file ({stack_params}) nor "
                       "params_files")
    missing = set(must_end_with) - structure.shutdown_on_exit
    out += [f"{name}: no OnProcessExit -> Shutdown for '{v}'" for v in sorted(missing)]
    return out
