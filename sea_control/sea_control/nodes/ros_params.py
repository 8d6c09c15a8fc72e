"""ROS parameters declared from the core's schema (sea_control.params).

Each dataclass field becomes a parameter ``<section>.<field>`` with a descriptor
(description with unit, numeric range, read_only), its default taken from
config/sea.yaml, or from the node's ``params_files`` (``stack_files``: a list of
stack files, e.g. the stack's, an identified model's, a site's overrides, layered
in order by the one loader, ``sea_control.params.load_layered``, which names the
file of any error); ``--params-file`` and ``-p`` override as usual. Changes at run
time go through one validating callback: a bad value is refused with the reason
and the node keeps the old one; whatever the check raises, the node lives on.

Start-up check of the overrides (``check_overrides``). ROS silently ignores an
override whose name no one declares, and silently drops a ``-p`` whose type
differs from the same key's type in an earlier ``--params-file``. So, before any
stack parameter is declared, every override the node got (``--params-file``,
``-p``, ``parameter_overrides=``; and each ``-p`` rule on the command line, which
catches the dropped ones) is classified:

* ``sample_time_s`` and ``<section>.<field>`` of the stack's sections (plant,
  dob, ff_pid, mpc, safety, simulator): the key must exist in the schema and the value must
  have its type and lie in its range -- even when this node does not declare
  that section, since one params file (``/**``) feeds every node;
* ``can.<field>``, ``cia402.<field>``: must be a field of the CAN driver's
  schema (its node validates the values);
* node-local names of any node of the stack (``NODE_LOCAL_NAMES``: ``scenario``,
  ``mode``, ``clock_mode``, ...), names a node passes in ``node_parameters``, and
  rclpy's own (``use_sim_time``, ``qos_overrides.*``): accepted, the declaring
  node checks them;
* anything else (``ff_pid.kpp``, ``plant.foo``, ``scenaro``): refused.

The ``--params-file`` files on the command line are read too (rcl keeps no copy
of the arguments, so sys.argv is read; a node built in-process from other args is
checked by its overrides only): an empty file, or an unknown key or bad value in
one, is an error naming that file; and if any file gives stack keys, the files
together must give all of them (the simulator's section only for the plant node,
or once one of its keys is given) -- a partial file is layered on a complete one
explicitly (``--params-file config/sea.yaml --params-file mine.yaml``), never
filled in silently from sea.yaml's defaults. ``-p`` alone may change single keys.

A refusal is a ConfigError (a ValueError: the node runner prints it as one line
and exits 2) naming the key and saying "parameter override", since rclpy does
not tell which file an override came from. An integer given for a float
parameter (``-p ff_pid.kp:=3``, ``kp: 3`` in a file) is taken as that float, as
our YAML loader does; rclpy alone would refuse it.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from typing import Callable, Iterable, Sequence

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.node import Node
from rclpy.parameter import Parameter

from sea_control.can.config import CanParams, Cia402Params  # the CAN driver's schemas
from sea_control.node_params import NODE_LOCAL_NAMES, StackFilesParams
from sea_control.params import (ROBOT_SECTIONS, SAMPLE_TIME_SPEC, SECTIONS, ConfigError,
                                SimulatorParams, StackConfig, check_value, field_specs,
                                from_mapping, load_layered, load_stack_config, load_yaml,
                                params_file_list, parse_yaml, stack_keys)

__all__ = ["StackParameters", "declare_params", "declare_spec", "check_change",
           "refuse_changes", "check_overrides", "stack_files",
           "SIMULATOR_KEYS",
           "NODE_LOCAL_NAMES"]

_SECTIONS = ROBOT_SECTIONS  # what a node declares unless told: never the simulator's

# Node-local parameters of the stack's nodes (sea_control.node_params): a shared params
# file may carry any of them; sea_sim/test/test_ros_params.py checks that every name a
# node declares is there.
_RCLPY_NAMES = frozenset({"use_sim_time", "start_type_description_service"})
_RCLPY_PREFIXES = ("qos_overrides.",)


def _descriptor(name: str, meta: dict, read_only: bool | None = None) -> ParameterDescriptor:
    unit = f" [{meta['unit']}]" if meta.get("unit") else ""
    desc = ParameterDescriptor(name=name, description=f"{meta['description']}{unit}",
                               read_only=meta.get("read_only", False) if read_only is None
                               else read_only)
    lo = meta["gt"] if meta.get("gt") is not None else meta.get("ge")
    hi = meta["lt"] if meta.get("lt") is not None else meta.get("le")
    if meta["type"] is float and (lo is not None or hi is not None):
        desc.floating_point_range = [FloatingPointRange(
            from_value=float(lo) if lo is not None else -math.inf,
            to_value=float(hi) if hi is not None else math.inf, step=0.0)]
    elif meta["type"] is int and (lo is not None or hi is not None):
        desc.integer_range = [IntegerRange(from_value=int(lo) if lo is not None else -2**63,
                                           to_value=int(hi) if hi is not None else 2**63 - 1,
                                           step=1)]
    choices = meta.get("choices")
    if choices:
        desc.additional_constraints = f"one of: {', '.join(map(str, choices))}"
    return desc


def _take_int_as_float(node: Node, name: str, meta: dict) -> None:
    """An INTEGER override of a float parameter becomes the DOUBLE it means
    (rclpy's declare_parameter would raise InvalidParameterTypeException)."""
    override = node._parameter_overrides.get(name)
    if override is None or meta["type"] is not float:
        return
    value = override.value
    if isinstance(value, int) and not isinstance(value, bool):
        node._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(value))


def declare_spec(node: Node, name: str, meta: dict, default):
    """Declare one parameter described by schema metadata ``meta`` (see
    sea_control.params.spec) with ``default``; returns its checked value.

    A string parameter also takes a number (``-p scenario:=3`` arrives as an
    integer) and reads it as its text. A float parameter takes an integer. An
    override of the wrong type or out of range raises a one-line ConfigError."""
    descriptor = _descriptor(name, meta, meta.get("read_only", False))
    if meta["type"] is str:
        descriptor.dynamic_typing = True
    else:
        _take_int_as_float(node, name, meta)
        override = node._parameter_overrides.get(name)
        if override is not None:
            try:
                check_value(name, override.value, meta)
            except ValueError as err:
                raise ConfigError(f"parameter override: {err}") from None
    node.declare_parameter(name, default, descriptor)
    value = node.get_parameter(name).value
    if meta["type"] is str and isinstance(value, (int, float)) and not isinstance(value, bool):
        value = str(value)
    if meta["type"] is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    try:
        return check_value(name, value, meta)
    except ValueError as err:
        raise ConfigError(f"parameter override: {err}") from None


def check_change(name: str, value, meta: dict):
    """A run-time value of parameter ``name`` checked against its schema ``meta``
    (an integer for a float parameter is that float); ValueError says why not."""
    if meta["type"] is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    return check_value(name, value, meta)


def declare_params(node: Node, cls, prefix: str = "", defaults=None):
    """Declare every field of schema dataclass ``cls`` as parameter ``<prefix><field>``
    (defaults: the fields' own, or those of the instance ``defaults``); returns the
    ``cls`` built from the values the node got. Errors as declare_spec."""
    values = {}
    for name, meta in field_specs(cls).items():
        default = getattr(defaults, name) if defaults is not None else meta["default"]
        values[name] = declare_spec(node, prefix + name, meta, default)
    return cls(**values)


# keys only the simulator reads (the controller, the DOB and the driver use the nominal
# model): their section is declared by the plant node alone, and a robot's files need not
# give it
SIMULATOR_KEYS = tuple(f"simulator.{k}" for k in field_specs(SimulatorParams))


def refuse_changes(cfg: StackConfig) -> None:
    """``on_change`` for nodes whose parameters are fixed for a run (the plant)."""
    raise ValueError("these parameters are fixed for a run: restart the node to change them")


# -- the start-up check of the overrides -------------------------------------------
# the CAN driver's own sections (config/can.yaml, config/cia402.yaml): a shared file may
# set them for the driver; their values are checked by the driver, which declares them
DRIVER_SECTIONS = {"can": CanParams, "cia402": Cia402Params}


def _driver_keys(head: str) -> set[str]:
    return {f"{head}.{k}" for k in field_specs(DRIVER_SECTIONS[head])}


def _classify(name: str, stack: dict, local: Iterable[str]) -> str | None:
    """None if ``name`` is a key somebody declares; else why it is refused."""
    if name in stack:
        return None
    head = name.split(".", 1)[0]
    if head in SECTIONS:
        return f"unknown stack key '{name}' (section '{head}' has: " \
               f"{', '.join(k.split('.', 1)[1] for k in stack if k.startswith(head + '.'))})"
    if head in DRIVER_SECTIONS:
        return None if name in _driver_keys(head) else f"unknown CAN driver key '{name}'"
    if name in NODE_LOCAL_NAMES or name in _RCLPY_NAMES or name in local \
            or name.startswith(_RCLPY_PREFIXES):
        return None
    return f"unknown parameter '{name}': no node of the stack declares it " \
           f"(stack keys: sample_time_s, {', '.join(s + '.*' for s in SECTIONS)}; the CAN " \
           f"driver's: {', '.join(s + '.*' for s in DRIVER_SECTIONS)})"


def _ros_options(argv: Sequence[str], options: tuple[str, ...]) -> list[str]:
    """The values of ``options`` (e.g. ``-p``) inside ``--ros-args ... [--]``."""
    out, in_ros, i = [], False, 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--ros-args":
            in_ros = True
        elif arg == "--":
            in_ros = False
        elif in_ros and arg in options and i + 1 < len(argv):
            out.append(argv[i + 1])
            i += 1
        i += 1
    return out


def _command_line_rules(argv: Sequence[str], node_names: set[str]) -> list[tuple[str, str]]:
    """(name, value text) of every ``-p name:=value`` inside ``--ros-args ... [--]``
    of ``argv`` that applies to a node called one of ``node_names``."""
    rules = []
    for rule in _ros_options(argv, ("-p", "--param")):
        target, _, value = rule.partition(":=")
        node, sep, name = target.rpartition(":")
        if not sep or node.lstrip("/") in node_names:  # else a rule for another node
            rules.append((name, value))
    return rules


_WILDCARDS = ("/**", "**", "/*", "*")


def _file_keys(path: str, node_names: set[str]) -> dict[str, object]:
    """Dotted key -> value of the entries of params file ``path`` that apply to the
    node (wildcards and its name; later entries win, as in rcl)."""
    doc = load_yaml(path)
    if doc is None:
        raise ConfigError(f"{path}: empty file (expected a ROS 2 parameter file, "
                          "'/**: ros__parameters: ...')")
    keys: dict[str, object] = {}
    if not isinstance(doc, dict):
        return keys  # rcl accepted it; nothing of ours to check
    for target, entry in doc.items():
        if not (target in _WILDCARDS or str(target).lstrip("/") in node_names):
            continue
        params = entry.get("ros__parameters") if isinstance(entry, dict) else None
        if isinstance(params, dict):
            keys.update(_flatten(params))
    return keys


def _flatten(mapping: dict, prefix: str = "") -> dict[str, object]:
    out = {}
    for key, value in mapping.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _check_params_files(argv: Sequence[str], node_names: set[str], stack: dict,
                        local: set[str], simulator: bool = False,
                        layered_on: bool = False) -> None:
    """The ``--params-file`` files of ``argv``: known keys (errors name the file),
    not empty, and the ones with stack keys complete together: a partial file is
    layered explicitly (``--params-file config/sea.yaml --params-file mine.yaml``),
    not silently filled in from sea.yaml's defaults, unless the node's
    ``params_files`` gave the complete stack they override (``layered_on``). The
    simulator's section must be complete only for a node that declares it
    (``simulator``) or once a file gives one of its keys: a robot's files need not
    carry it."""
    given: dict[str, str] = {}
    stack_files: list[str] = []
    for path in _ros_options(argv, ("--params-file",)):
        keys = _file_keys(path, node_names)
        for name, value in keys.items():
            why = _classify(name, stack, local)
            if why is not None:
                raise ConfigError(f"{path}: {why}")
            if name in stack:
                _check_stack_value(name, value, stack[name], path)
                given[name] = path
        if any(name in stack for name in keys):
            stack_files.append(path)
    if not simulator and not any(k in given for k in SIMULATOR_KEYS):
        stack = {k: m for k, m in stack.items() if k not in SIMULATOR_KEYS}
    missing = [k for k in stack if k not in given]
    if stack_files and missing and not layered_on:
        raise ConfigError(f"{stack_files[-1]}: missing key '{missing[0]}'"
                          f"{f' (and {len(missing) - 1} more)' if len(missing) > 1 else ''}; "
                          "a partial file goes after a complete one: --params-file "
                          "config/sea.yaml --params-file <yours>")


def check_overrides(node: Node, local: Iterable[str] = (),
                    argv: Sequence[str] | None = None,
                    sections: Iterable[str] = _SECTIONS, layered_on: bool = False) -> None:
    """Refuse, with a one-line ConfigError, an override of ``node`` that is not a
    known key or, for a stack key, has the wrong type or is out of range; so too a
    ``-p`` rule or ``--params-file`` in ``argv`` (default sys.argv: rcl keeps no
    copy, and drops some rules silently), where the file is then named and its
    stack keys must be complete (unless ``layered_on``: the node's ``params_files``
    gave the whole stack). ``local``: the node's own names beyond NODE_LOCAL_NAMES.
    ``sections``: the ones the node declares (whether its files must give the
    simulator's). The rule is in the module docstring."""
    stack, local = stack_keys(), set(local)
    names = {node.get_name(), node.get_fully_qualified_name().lstrip("/")}
    argv = sys.argv if argv is None else argv
    # first: these errors name the file
    _check_params_files(argv, names, stack, local, simulator="simulator" in set(sections),
                        layered_on=layered_on)
    for name, text in _command_line_rules(argv, names):
        why = _classify(name, stack, local)
        if why is not None:
            raise ConfigError(f"parameter override -p {name}:={text}: {why}")
        if name in stack:
            try:
                value = parse_yaml(text, f"-p {name}")
            except ConfigError as err:
                raise ConfigError(f"parameter override {err}") from None
            _check_stack_value(name, value, stack[name], f"parameter override -p {name}:={text}")
    for name, param in node._parameter_overrides.items():
        why = _classify(name, stack, local)
        if why is not None:
            raise ConfigError(f"parameter override: {why}")
        if name in stack:
            _check_stack_value(name, param.value, stack[name], "parameter override")


def _check_stack_value(name: str, value, meta: dict, source: str) -> None:
    try:
        check_value(name, value, meta)
    except ValueError as err:
        raise ConfigError(f"{source}: {err}") from None


def stack_files(node: Node) -> list:
    """Declare the node's ``params_files`` (StackFilesParams: read-only, a list or one
    string of paths) and return the files it names, in layering order ([]: none)."""
    meta = field_specs(StackFilesParams)["params_files"]
    override = node._parameter_overrides.get("params_files")
    value = override.value if override is not None else meta["default"]
    files = params_file_list(value, "parameter override params_files")
    descriptor = _descriptor("params_files", meta, read_only=True)
    descriptor.dynamic_typing = True   # a launch argument [a.yaml, b.yaml] is a string array
    node.declare_parameter("params_files", value, descriptor)
    return files


class StackParameters:
    """Declares ``sample_time_s`` and the sections of config/sea.yaml on ``node`` and
    keeps the validated StackConfig current.

    Parameters
    ----------
    node : rclpy Node
    sections : sections to declare (a node declares only what it uses)
    on_change : called with the new StackConfig after an accepted run-time change;
        it may raise (any exception) to refuse the change.
    node_parameters : the node's own parameter names beyond NODE_LOCAL_NAMES (an
        override of them is not an unknown key).
    unused : dotted keys of the declared sections this node does not use: declared
        (a shared file sets them) but read-only.
    """

    def __init__(self, node: Node, sections=_SECTIONS,
                 on_change: Callable[[StackConfig], None] | None = None,
                 node_parameters: Iterable[str] = (), unused: Iterable[str] = ()):
        self.node, self.sections, self.on_change = node, tuple(sections), on_change
        unused = frozenset(unused)
        files = stack_files(node)
        check_overrides(node, node_parameters, sections=self.sections, layered_on=bool(files))
        # the node starts from its params_files, layered by the one loader; the overrides
        # (--params-file, -p) then set single keys on top
        defaults = load_layered(files) if files else load_stack_config()
        self._defaults = defaults
        self._specs = {"sample_time_s": SAMPLE_TIME_SPEC}
        _take_int_as_float(node, "sample_time_s", SAMPLE_TIME_SPEC)
        # the period is fixed for a run (plant, driver and filters are built on it);
        # a node whose parameters are fixed for a run declares every one read-only
        fixed = on_change is refuse_changes
        node.declare_parameter("sample_time_s", defaults.sample_time_s,
                               _descriptor("sample_time_s", SAMPLE_TIME_SPEC, read_only=True))
        for section in self.sections:
            values = dataclasses.asdict(getattr(defaults, section))
            for field, meta in field_specs(type(getattr(defaults, section))).items():
                name = f"{section}.{field}"
                self._specs[name] = meta
                _take_int_as_float(node, name, meta)
                # a key this node does not use is read-only here: setting it on this
                # node would report success and change nothing
                node.declare_parameter(name, values[field], _descriptor(
                    name, meta, read_only=True if fixed or name in unused else None))
        self.config = self._read()
        self._extra_checks: list[Callable[[list[Parameter]], str | None]] = []
        node.add_on_set_parameters_callback(self._on_set)

    def _value(self, name: str, pending: dict):
        """A key's value: a pending change, else the declared parameter, else the
        override of a section this node does not declare (so the rules across
        fields see what the other nodes run with), else sea.yaml's."""
        if name in pending:
            return pending[name]
        if name in self._specs:
            return self.node.get_parameter(name).value
        override = self.node._parameter_overrides.get(name)
        if override is not None:
            return override.value
        section, field = name.split(".", 1)
        return getattr(getattr(self._defaults, section), field)

    def _read(self, pending: dict | None = None) -> StackConfig:
        """StackConfig from the node's parameters (plus ``pending`` changes), validated
        as a whole (one construction, so the rules across fields see all new values)."""
        pending = pending or {}
        source = "ROS parameters"
        sections = {}
        for section, cls in SECTIONS.items():
            values = {f: self._value(f"{section}.{f}", pending) for f in field_specs(cls)}
            sections[section] = from_mapping(cls, values, source, f"{section}.")
        ts = self._value("sample_time_s", pending)
        try:
            ts = check_value("sample_time_s", ts, SAMPLE_TIME_SPEC)
        except ValueError as err:
            raise ConfigError(f"{source}: {err}") from None
        return StackConfig(sample_time_s=ts, source=source, **sections)

    def add_check(self, check: Callable[[list[Parameter]], str | None]) -> None:
        """Another validator for parameters outside sea.yaml (returns a reason or None)."""
        self._extra_checks.append(check)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        # Any exception is a refusal with its reason: raised out of this callback it
        # would end the node's executor (and the node) over one bad `param set`.
        try:
            return self._validate(params)
        except ValueError as err:  # ConfigError is a ValueError: its text says it all
            return SetParametersResult(successful=False, reason=str(err))
        except Exception as err:  # noqa: BLE001 - see above
            return SetParametersResult(successful=False,
                                       reason=f"{type(err).__name__}: {err}")

    def _pending(self, params: list[Parameter]) -> dict:
        """The checked values of the stack parameters among ``params``."""
        return {p.name: check_change(p.name, p.value, self._specs[p.name])
                for p in params if p.name in self._specs}

    def would_be(self, params: list[Parameter]) -> StackConfig:
        """The StackConfig these parameters would make (the current one if they hold
        no stack key); ValueError as a refused change. For a node's own checks that
        depend on the stack's values (the controller's stability gate on a mode)."""
        pending = self._pending(params)
        return self._read(pending) if pending else self.config

    def each_would_be(self, groups):
        """(StackConfig, parameters so far) after each group of ``groups``, as rclpy
        applies a request's groups one after another, each taken as accepted
        (ValueError at the first one refused). For a change prepared ahead
        (nodes/parameter_service.py)."""
        so_far: list[Parameter] = []
        for group in groups:
            so_far = so_far + list(group)
            yield self.would_be(so_far), so_far

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        for check in self._extra_checks:
            reason = check(params)
            if reason:
                return SetParametersResult(successful=False, reason=str(reason))
        pending = self._pending(params)
        if not pending:
            return SetParametersResult(successful=True)
        new = self._read(pending)
        if self.on_change is not None:
            self.on_change(new)
        self.config = new
        return SetParametersResult(successful=True)
