"""ROS parameters declared from the core's schema (sea_control.params).

Each dataclass field becomes a parameter ``<section>.<field>`` with a descriptor
(description with unit, numeric range, read_only), its default taken from
config/sea.yaml; ``--params-file`` and ``-p`` override as usual. Changes at run
time go through one validating callback: a bad value is refused with the reason
and the node keeps the old one.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.node import Node
from rclpy.parameter import Parameter

from sea_control.params import StackConfig, check_value, field_specs, load_stack_config

__all__ = ["StackParameters", "declare_plain", "refuse_changes"]

_SECTIONS = ("plant", "dob", "ff_pid", "mpc", "safety")


def _descriptor(name: str, meta: dict, read_only: bool | None = None) -> ParameterDescriptor:
    unit = f" [{meta['unit']}]" if meta.get("unit") else ""
    desc = ParameterDescriptor(name=name, description=f"{meta['description']}{unit}",
                               read_only=meta.get("read_only", False) if read_only is None
                               else read_only)
    lo = meta.get("gt", meta.get("ge"))
    hi = meta.get("lt", meta.get("le"))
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


def declare_plain(node: Node, name: str, default, description: str, read_only: bool = False,
                  **limits):
    """Declare one node-specific parameter (not part of sea.yaml); returns its value.

    A string parameter also takes a number (``-p scenario:=3`` arrives as an
    integer) and reads it as its text."""
    meta = {"type": type(default), "description": description, "unit": limits.pop("unit", ""),
            **limits}
    descriptor = _descriptor(name, meta, read_only)
    if isinstance(default, str):
        descriptor.dynamic_typing = True
    node.declare_parameter(name, default, descriptor)
    value = node.get_parameter(name).value
    if isinstance(default, str) and isinstance(value, (int, float)) \
            and not isinstance(value, bool):
        value = str(value)
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    check_value(name, value, meta)
    return value


def refuse_changes(cfg: StackConfig) -> None:
    """``on_change`` for nodes whose parameters are fixed for a run (the plant)."""
    raise ValueError("these parameters are fixed for a run: restart the node to change them")


class StackParameters:
    """Declares ``sample_time_s`` and the sections of config/sea.yaml on ``node`` and
    keeps the validated StackConfig current.

    Parameters
    ----------
    node : rclpy Node
    sections : sections to declare (a node declares only what it uses)
    on_change : called with the new StackConfig after an accepted run-time change;
        it may raise ValueError to refuse the change.
    """

    def __init__(self, node: Node, sections=_SECTIONS,
                 on_change: Callable[[StackConfig], None] | None = None):
        self.node, self.sections, self.on_change = node, tuple(sections), on_change
        defaults = load_stack_config()
        self._specs = {}
        node.declare_parameter("sample_time_s", defaults.sample_time_s, ParameterDescriptor(
            description="control period T_s [s]", read_only=True))
        for section in self.sections:
            values = dataclasses.asdict(getattr(defaults, section))
            for field, meta in field_specs(type(getattr(defaults, section))).items():
                name = f"{section}.{field}"
                self._specs[name] = meta
                node.declare_parameter(name, values[field], _descriptor(name, meta))
        self.config = self._read(defaults)
        self._extra_checks: list[Callable[[list[Parameter]], str | None]] = []
        node.add_on_set_parameters_callback(self._on_set)

    def _read(self, base: StackConfig, pending: dict | None = None) -> StackConfig:
        """StackConfig from the node's parameters (plus ``pending`` changes), validated."""
        pending = pending or {}
        cfg = base
        for section in self.sections:
            prefix = f"{section}."
            values = {n[len(prefix):]: pending.get(n, self.node.get_parameter(n).value)
                      for n in self._specs if n.startswith(prefix)}
            cfg = cfg.with_section(section, **values)
        ts = pending.get("sample_time_s", self.node.get_parameter("sample_time_s").value)
        return dataclasses.replace(cfg, sample_time_s=float(ts), source="ROS parameters")

    def add_check(self, check: Callable[[list[Parameter]], str | None]) -> None:
        """Another validator for parameters outside sea.yaml (returns a reason or None)."""
        self._extra_checks.append(check)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        for check in self._extra_checks:
            reason = check(params)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        pending = {p.name: p.value for p in params if p.name in self._specs
                   or p.name == "sample_time_s"}
        if not pending:
            return SetParametersResult(successful=True)
        try:
            for name, value in pending.items():
                if name in self._specs:
                    check_value(name, value, self._specs[name])
            new = self._read(self.config, pending)
            if self.on_change is not None:
                self.on_change(new)
        except ValueError as err:  # ConfigError is a ValueError
            return SetParametersResult(successful=False, reason=str(err))
        self.config = new
        return SetParametersResult(successful=True)
