"""Typed parameter schema and the YAML loader: the one way parameters enter the stack.

Every parameter is a field of a frozen dataclass whose metadata carries its unit,
description, range and whether it may change at run time. The same metadata
validates the YAML files here and declares the ROS parameters in the nodes
(``sea_control.nodes.ros_params``), so a range is written once.

Files are ROS 2 parameter files (``/**: ros__parameters: {...}``), so the file
that feeds the in-process core is the one a node gets with ``--params-file``.
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

__all__ = [
    "ConfigError", "PlantParams", "DobParams", "FfPidParams", "MpcParams", "SafetyParams",
    "SAFE_MODES",
    "StackConfig", "config_dir", "load_stack_config", "load_yaml", "from_mapping",
    "spec", "field_specs", "load_section",
]


class ConfigError(ValueError):
    """A parameter file or value is invalid; the message names the file and key."""


def spec(unit: str, description: str, *, gt: float | None = None, ge: float | None = None,
         le: float | None = None, lt: float | None = None, choices: tuple | None = None,
         read_only: bool = False):
    """A dataclass field with no default whose metadata describes the parameter."""
    return field(metadata=dict(unit=unit, description=description, gt=gt, ge=ge, le=le,
                               lt=lt, choices=choices, read_only=read_only))


def field_specs(cls) -> dict[str, dict]:
    """Field name -> metadata dict (with the Python type under 'type')."""
    hints = {f.name: f.type for f in dataclasses.fields(cls)}
    out = {}
    for f in dataclasses.fields(cls):
        meta = dict(f.metadata)
        meta["type"] = {"float": float, "int": int, "str": str, "bool": bool}[hints[f.name]]
        out[f.name] = meta
    return out


def check_value(name: str, value: Any, meta: Mapping) -> Any:
    """Return ``value`` converted to the field's type, or raise ValueError saying why."""
    typ = meta["type"]
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"'{name}' must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"'{name}' must be finite, got {value!r}")
    elif typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"'{name}' must be an integer, got {value!r}")
    elif typ is bool:
        if not isinstance(value, bool):
            raise ValueError(f"'{name}' must be true or false, got {value!r}")
    elif typ is str:
        if not isinstance(value, str):
            raise ValueError(f"'{name}' must be a string, got {value!r}")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    for key, ok, word in (("gt", lambda v, b: v > b, ">"), ("ge", lambda v, b: v >= b, ">="),
                          ("lt", lambda v, b: v < b, "<"), ("le", lambda v, b: v <= b, "<=")):
        bound = meta.get(key)
        if bound is not None and not ok(value, bound):
            raise ValueError(f"'{name}' = {value!r} must be {word} {bound}{unit}")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ValueError(f"'{name}' = {value!r} is not one of {', '.join(map(str, choices))}")
    return value


def from_mapping(cls, mapping: Any, source: str, prefix: str = ""):
    """Build dataclass ``cls`` from a mapping; missing, unknown or invalid keys raise
    ConfigError naming ``source`` (the file) and the dotted key."""
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"{source}: '{prefix.rstrip('.') or '<root>'}' must be a mapping")
    specs = field_specs(cls)
    unknown = sorted(set(mapping) - set(specs))
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {', '.join(prefix + k for k in unknown)}")
    values = {}
    for name, meta in specs.items():
        if name not in mapping:
            raise ConfigError(f"{source}: missing key '{prefix}{name}' ({meta['description']})")
        try:
            values[name] = check_value(prefix + name, mapping[name], meta)
        except ValueError as err:
            raise ConfigError(f"{source}: {err}") from None
    return cls(**values)


@dataclass(frozen=True)
class PlantParams:
    """Two-mass SEA of Fig. 1-2 (Table I) and the limits of its motor."""
    motor_inertia: float = spec("kg m^2", "J_m, motor rotor inertia (motor side)", gt=0)
    motor_damping: float = spec("N m s/rad", "B_m, motor viscous friction", ge=0)
    spring_stiffness: float = spec("N m/rad", "K, spring constant", gt=0)
    gear_ratio: float = spec("", "N, gear ratio (motor turns per link turn)", gt=0)
    link_inertia: float = spec("kg m^2", "J_l, link inertia", gt=0)
    link_damping: float = spec("N m s/rad", "B_l, link viscous friction", ge=0)
    link_length: float = spec("m", "l_l, length of the link arm in eq. (13)", ge=0)
    link_mass: float = spec("kg", "m_l, mass of the link arm in eq. (13)", ge=0)
    gravity: float = spec("m/s^2", "g, gravitational acceleration", ge=0)
    motor_torque_limit: float = spec("N m", "u_H = -u_L, motor torque saturation", gt=0)
    integration_substeps: int = spec("", "plant integration steps per control period", ge=1,
                                     le=1000)


@dataclass(frozen=True)
class DobParams:
    """Disturbance observer, eq. (12)."""
    q1_cutoff_hz: float = spec("Hz", "cut-off of the 2nd-order Butterworth Q1", gt=0)


@dataclass(frozen=True)
class FfPidParams:
    """Model-based feedforward P_n^-1 Q2 with PID feedback on deflection (Oh & Kong)."""
    kp: float = spec("N m/rad", "K_p, proportional gain on deflection error", ge=0)
    ki: float = spec("N m/(rad s)", "K_i, integral gain on deflection error", ge=0)
    kd: float = spec("N m s/rad", "K_d, derivative gain on deflection error", ge=0)
    derivative_filter_hz: float = spec("Hz", "first-order roll-off of the derivative term", gt=0)
    q2_cutoff_hz: float = spec("Hz", "cut-off of the feedforward low-pass Q2", gt=0)
    q2_form: str = spec("", "shape of Q2", choices=("critically_damped", "butterworth"))


@dataclass(frozen=True)
class MpcParams:
    """Linear offset-free MPC on the nominal plant, eq. (6)-(11)."""
    prediction_horizon: int = spec("samples", "P, prediction horizon", ge=1, le=500,
                                   read_only=True)
    control_horizon: int = spec("samples", "M, control horizon (moves), M <= P", ge=1, le=200,
                                read_only=True)
    output_weight: float = spec("", "W_e, weight on the predicted tracking error", gt=0)
    input_weight: float = spec("", "W_u, weight on the input (or its rate)", ge=0)
    input_weight_on: str = spec("", "what W_u weighs", choices=("delta_u", "u"))
    output_unit: str = spec("", "unit the error is weighed in", choices=("nm", "rad"))
    squared_weights: bool = spec("", "MATLAB convention: the cost squares the weights")
    reference_preview: bool = spec("", "use the future reference over the horizon")
    estimator_disturbance_variance: float = spec(
        "", "variance of the output-disturbance integrator's driving noise", gt=0)
    estimator_measurement_variance: float = spec("", "variance of the measurement noise", gt=0)
    estimator_state_variance: float = spec("", "process-noise variance on the model states", ge=0)
    osqp_eps_abs: float = spec("", "OSQP absolute tolerance", gt=0)
    osqp_eps_rel: float = spec("", "OSQP relative tolerance", ge=0)
    osqp_max_iter: int = spec("", "OSQP iteration cap (then the counted fallback)", ge=1)


SAFE_MODES = ("mpc", "mpc_dob", "ff_pid_dob", "pid", "ff_pid", "pid_dob")


@dataclass(frozen=True)
class SafetyParams:
    """Fault detection and reaction (sea_control.safety): watchdogs, input ages,
    the timing monitor and the spring-torque envelope. Shared by the plant, the CAN
    driver and the controller, so the simulator enforces what the hardware does."""
    command_timeout_s: float = spec(
        "s", "no valid command for this long: zero torque (bound: this plus one period)",
        gt=0, le=1.0)
    state_timeout_s: float = spec(
        "s", "controller: no state for this long: command zero torque", gt=0, le=1.0)
    estimate_max_age_s: float = spec(
        "s", "controller: a DOB estimate older than this is not used; the DOB modes "
        "continue without it (mpc_dob as mpc, ff_pid_dob as ff_pid), bumplessly", ge=0,
        le=0.1)
    dob_restart_gap_s: float = spec(
        "s", "DOB: a gap in the states longer than this restarts the observer from the "
        "current measurement instead of stepping over the gap", gt=0, le=1.0)
    dob_warmup_s: float = spec(
        "s", "DOB: after a (re)start the estimate is flagged invalid for this long", ge=0,
        le=1.0)
    timing_window_s: float = spec(
        "s", "window over which the share of commands applied on time is measured",
        gt=0, le=10.0)
    min_fresh_share: float = spec(
        "", "share of on-time commands below which timing is lost (a fault)", ge=0, le=1)
    timing_fallback_mode: str = spec(
        "", "mode the controller runs while timing is lost (one that stays stable with "
        "late commands)", choices=SAFE_MODES)
    degraded_late_share: float = spec(
        "", "share of late commands in the diagnostics window above which the level is "
        "WARN", ge=0, le=1)
    spring_torque_limit_nm: float = spec(
        "N m", "|spring torque| above this: latched fault, zero torque (plant and driver)",
        gt=0, le=1000.0)


@dataclass(frozen=True)
class StackConfig:
    """Everything in ``config/sea.yaml``."""
    sample_time_s: float
    plant: PlantParams
    dob: DobParams
    ff_pid: FfPidParams
    mpc: MpcParams
    safety: SafetyParams
    source: str = ""

    def with_section(self, name: str, **changes) -> "StackConfig":
        """A copy with some fields of one section changed (validated again)."""
        section = getattr(self, name)
        merged = dataclasses.asdict(section) | changes
        new = from_mapping(type(section), merged, f"{self.source} (override)", f"{name}.")
        return dataclasses.replace(self, **{name: new})


_SECTIONS = {"plant": PlantParams, "dob": DobParams, "ff_pid": FfPidParams, "mpc": MpcParams,
             "safety": SafetyParams}


def config_dir() -> Path:
    """The folder holding sea.yaml and scenarios/: $SEA_CONFIG_DIR, else the repo's
    config/ (found from this file, following symlinks), else the installed share."""
    env = os.environ.get("SEA_CONFIG_DIR")
    if env:
        return Path(env)
    for parent in Path(__file__).resolve().parents:
        if (parent / "config" / "sea.yaml").is_file():
            return parent / "config"
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory("sea_control")) / "config"
    except Exception as err:  # noqa: BLE001 - any failure means: not installed
        raise ConfigError("cannot find config/: set SEA_CONFIG_DIR") from err


def load_yaml(path: Path | str) -> Any:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None


def load_section(path: Path | str, key: str) -> Mapping:
    """The mapping under top-level ``key`` of a YAML file (scenario, sweep, tuning)."""
    doc = load_yaml(path)
    if not isinstance(doc, Mapping) or not isinstance(doc.get(key), Mapping):
        raise ConfigError(f"{path}: missing key '{key}'")
    return doc[key]


def ros_parameters(doc: Any, source: str) -> Mapping:
    """The ``ros__parameters`` mapping of a ROS 2 parameter file (first node entry)."""
    if not isinstance(doc, Mapping) or not doc:
        raise ConfigError(f"{source}: expected a ROS 2 parameter file")
    node = next(iter(doc.values()))
    if not isinstance(node, Mapping) or "ros__parameters" not in node:
        raise ConfigError(f"{source}: missing key 'ros__parameters'")
    return node["ros__parameters"]


def load_stack_config(path: Path | str | None = None) -> StackConfig:
    """Load and validate ``config/sea.yaml`` (or ``path``)."""
    path = Path(path) if path is not None else config_dir() / "sea.yaml"
    params = ros_parameters(load_yaml(path), str(path))
    if "sample_time_s" not in params:
        raise ConfigError(f"{path}: missing key 'sample_time_s'")
    try:
        ts = check_value("sample_time_s", params["sample_time_s"],
                         {"type": float, "gt": 0.0, "unit": "s"})
    except ValueError as err:
        raise ConfigError(f"{path}: {err}") from None
    sections = {}
    for name, cls in _SECTIONS.items():
        if name not in params:
            raise ConfigError(f"{path}: missing section '{name}'")
        sections[name] = from_mapping(cls, params[name], str(path), f"{name}.")
    unknown = sorted(set(params) - set(_SECTIONS) - {"sample_time_s"})
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {', '.join(unknown)}")
    if sections["mpc"].control_horizon > sections["mpc"].prediction_horizon:
        raise ConfigError(f"{path}: 'mpc.control_horizon' must not exceed "
                          "'mpc.prediction_horizon'")
    return StackConfig(sample_time_s=ts, source=str(path), **sections)
