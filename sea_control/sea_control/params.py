"""Typed parameter schema and the YAML loader: the one way parameters enter the stack.

Every parameter is a field of a frozen dataclass whose metadata carries its unit,
description, range and whether it may change at run time. The same metadata
validates the YAML files here and declares the ROS parameters in the nodes
(``sea_control.nodes.ros_params``), so a range is written once.

Every number has a finite lower and upper bound: the ranges are where the
controllers are numerically sound (sea_sim/test/test_param_extremes.py builds and runs
every mode at each bound), not merely where the physics has a sign. Rules that
tie fields together (cut-offs below Nyquist, M <= P, timeouts of at least one
period) are checked whenever a StackConfig is built (``check_consistency``).

Files are ROS 2 parameter files (``/**: ros__parameters: {...}``), so the file
that feeds the in-process core is the one a node gets with ``--params-file``.
Floats are read as YAML 1.2 and ROS read them (``1e-3``, ``1.0e300``, ``.5``),
not as PyYAML's YAML 1.1, which takes ``1.0e300`` for a string.

A stack file is complete (``load_stack_config``) or explicitly layered on others
(``load_layered``, or ``load_stack_config(path, base=...)``): later files override
keys of earlier ones, every key of every file must be known, and the layers
together must give every key.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import yaml

__all__ = [
    "ConfigError", "PlantParams", "DobParams", "FfPidParams", "MpcParams", "SafetyParams",
    "SimulatorParams", "SAFE_MODES", "SECTIONS", "ROBOT_SECTIONS", "SAMPLE_TIME_SPEC",
    "JOINT_STATE_RATE_SPEC",
    "StackConfig", "config_dir", "load_stack_config", "load_layered", "load_yaml",
    "from_mapping", "spec", "field_specs", "load_section", "check_value",
    "check_consistency", "stack_keys", "ros_parameters", "parse_yaml",
    "load_params_section", "whole_periods", "params_file_list", "merged_parameters",
]


class ConfigError(ValueError):
    """A parameter file or value is invalid; the message names the file and key."""


def spec(unit: str, description: str, *, gt: float | None = None, ge: float | None = None,
         le: float | None = None, lt: float | None = None, choices: tuple | None = None,
         read_only: bool = False, default: Any = dataclasses.MISSING):
    """A dataclass field whose metadata describes the parameter.

    Without ``default`` a file must give the key (the stack's sections); with one, a
    file may leave it out (node-local parameters, optional keys of the analysis
    files). A field typed ``X | None`` also takes null; one typed ``tuple[X, ...]``
    takes a non-empty list whose every item meets the bounds and choices."""
    return field(default=default, metadata=dict(
        unit=unit, description=description, gt=gt, ge=ge, le=le, lt=lt, choices=choices,
        read_only=read_only))


_TYPES = {"float": float, "int": int, "str": str, "bool": bool}


def field_specs(cls) -> dict[str, dict]:
    """Field name -> metadata dict: the Python type under 'type' (of the items, with
    'sequence' true, for a tuple field), 'nullable' for ``X | None``, and 'default'
    when the field has one. A copy the caller may change (read once per class: a
    node validates its whole configuration at every run-time change)."""
    return {name: dict(meta) for name, meta in _field_specs(cls).items()}


@functools.cache
def _field_specs(cls) -> dict[str, dict]:
    out = {}
    for f in dataclasses.fields(cls):
        meta = dict(f.metadata)
        if "description" not in meta:
            continue  # not a parameter (e.g. StackConfig.source)
        text = f.type if isinstance(f.type, str) else \
            f.type.__name__ if isinstance(f.type, type) else str(f.type)
        if text.endswith(" | None"):
            meta["nullable"], text = True, text[:-len(" | None")]
        if text.startswith("tuple[") and text.endswith(", ...]"):
            meta["sequence"], text = True, text[len("tuple["):-len(", ...]")]
        meta["type"] = _TYPES[text]
        if f.default is not dataclasses.MISSING:
            meta["default"] = f.default
        out[f.name] = meta
    return out


def check_value(name: str, value: Any, meta: Mapping) -> Any:
    """Return ``value`` converted to the field's type, or raise ValueError saying why."""
    if value is None and meta.get("nullable"):
        return None
    if meta.get("sequence"):
        if not isinstance(value, (list, tuple)) or not value:
            raise ValueError(f"'{name}' must be a non-empty list, got {value!r}")
        item = {k: v for k, v in meta.items() if k not in ("sequence", "nullable")}
        return tuple(check_value(name, v, item) for v in value)
    typ = meta["type"]
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"'{name}' must be a number, got {value!r}")
        try:
            value = float(value)
        except OverflowError:  # an int beyond the double range
            raise ValueError(f"'{name}' must be finite, got {value!r}") from None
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
            if "default" in meta:
                continue
            raise ConfigError(f"{source}: missing key '{prefix}{name}' ({meta['description']})")
        try:
            values[name] = check_value(prefix + name, mapping[name], meta)
        except ValueError as err:
            raise ConfigError(f"{source}: {err}") from None
    return cls(**values)


# -- the schema ---------------------------------------------------------------
# Bounds: a SEA from a finger joint to a large leg (inertias, stiffness, gear),
# loops from 100 Hz to 100 kHz. Where a bound is tighter than the physics needs,
# the comment says which computation it keeps sound.

SAMPLE_TIME_SPEC = dict(type=float, unit="s", description="control period T_s",
                        ge=1e-5, le=1e-2, read_only=True)

# Node-local (not in config/sea.yaml): the plant and the CAN driver declare it from
# here, default beside its bounds. The upper bound is the fastest loop's rate.
JOINT_STATE_RATE_SPEC = dict(
    type=float, unit="Hz", default=100.0, read_only=True, ge=0.0, le=1e5,
    description="sensor_msgs/JointState on joint_states this often, every "
                "round(1 / (rate sample_time_s)) samples and at most every sample; 0: none")


@dataclass(frozen=True)
class PlantParams:
    """The nominal model of the two-mass SEA of Fig. 1-2 (Table I) and the limit of
    its motor: what the controllers, the DOB and the CAN driver use. The simulator
    builds its plant from these and from SimulatorParams."""
    motor_inertia: float = spec("kg m^2", "J_m, motor rotor inertia (motor side)",
                                ge=1e-7, le=1.0)
    motor_damping: float = spec("N m s/rad", "B_m, motor viscous friction", ge=0.0, le=1.0)
    spring_stiffness: float = spec("N m/rad", "K, spring constant", ge=1.0, le=1e6)
    gear_ratio: float = spec("", "N, gear ratio (motor turns per link turn)", ge=1.0, le=1000.0)
    link_inertia: float = spec("kg m^2", "J_l, link inertia", ge=1e-5, le=100.0)
    # B_l > 0 keeps P_n(0) = B_l / (N K B_m + K B_l / N) away from 0: the feedforward
    # and the DOB divide by it (1 / dc_gain, P_n^-1 has its pole at -B_l / J_l).
    link_damping: float = spec("N m s/rad", "B_l, link viscous friction", ge=1e-3, le=1000.0)
    motor_torque_limit: float = spec("N m", "u_H = -u_L, motor torque saturation",
                                     ge=1e-3, le=1000.0)


@dataclass(frozen=True)
class SimulatorParams:
    """What only the simulated plant reads: the link's gravity load of eq. (13),
    which no controller models, and how finely the plant is integrated."""
    link_length: float = spec("m", "l_l, length of the link arm in eq. (13)", ge=0.0, le=10.0)
    link_mass: float = spec("kg", "m_l, mass of the link arm in eq. (13)", ge=0.0, le=1000.0)
    gravity: float = spec("m/s^2", "g, gravitational acceleration", ge=0.0, le=30.0)
    # the plant is exact (ZOH) for the linear part; substeps only sample gravity
    # and the disturbances more finely, so 100 is plenty (and keeps a run cheap)
    integration_substeps: int = spec("", "plant integration steps per control period", ge=1,
                                     le=100)


@dataclass(frozen=True)
class DobParams:
    """Disturbance observer, eq. (12)."""
    q1_cutoff_hz: float = spec("Hz", "cut-off of the 2nd-order Butterworth Q1 "
                                     "(below Nyquist, 0.5 / sample_time_s)", ge=0.1, le=1e4)
    # read-only: the DOB and the controller must agree on it (the controller closes
    # the current-torque form's feedthrough)
    form: str = spec("", "discretisation: previous_torque (Tustin, Q1 fed tau[k-1]), "
                         "current_torque (Tustin, algebraic loop closed by the controller), "
                         "zoh_previous_torque (model matching on the ZOH plant, strictly "
                         "proper Q1)",
                     choices=("previous_torque", "current_torque", "zoh_previous_torque"),
                     read_only=True)


@dataclass(frozen=True)
class FfPidParams:
    """Model-based feedforward P_n^-1 Q2 with PID feedback on deflection (Oh & Kong)."""
    kp: float = spec("N m/rad", "K_p, proportional gain on deflection error", ge=0.0, le=1e5)
    ki: float = spec("N m/(rad s)", "K_i, integral gain on deflection error", ge=0.0, le=1e6)
    kd: float = spec("N m s/rad", "K_d, derivative gain on deflection error", ge=0.0, le=1e3)
    derivative_filter_hz: float = spec("Hz", "first-order roll-off of the derivative term "
                                             "(below Nyquist)", ge=0.1, le=1e4)
    q2_cutoff_hz: float = spec("Hz", "cut-off of the feedforward low-pass Q2 (below Nyquist)",
                               ge=0.1, le=1e4)
    q2_form: str = spec("", "shape of Q2", choices=("critically_damped", "butterworth"))


@dataclass(frozen=True)
class MpcParams:
    """Linear offset-free MPC on the nominal plant, eq. (6)-(11)."""
    # the MPC's own rate: the DOB, the feedforward and the plant stay at the control
    # period; the MPC model, its estimator and its horizons run at this one
    sample_time_s: float = spec("s", "MPC sample time: solves every this long, a whole "
                                     "number of control periods; horizons count these "
                                     "samples", ge=1e-5, le=0.1, read_only=True)
    prediction_horizon: int = spec("samples", "P, prediction horizon", ge=1, le=500,
                                   read_only=True)
    control_horizon: int = spec("samples", "M, control horizon (moves), M <= P", ge=1, le=200,
                                read_only=True)
    # Weights: the QP is scaled (sea_control.mpc), so only their ratio matters to
    # OSQP; 1e-6..1e6 (1e-12..1e12 squared) stays far inside double precision.
    output_weight: float = spec("", "W_e, weight on the predicted tracking error",
                                ge=1e-6, le=1e6)
    input_weight: float = spec("", "W_u, weight on the input (or its rate)", ge=0.0, le=1e6)
    input_weight_on: str = spec("", "what W_u weighs", choices=("delta_u", "u"))
    output_unit: str = spec("", "unit the error is weighed in", choices=("nm", "rad"))
    squared_weights: bool = spec("", "MATLAB convention: the cost squares the weights")
    reference_preview: bool = spec("", "use the future reference over the horizon")
    # Kalman filter: the Riccati equation stays well posed for noise ratios
    # within 1e-9..1e6 of each other
    estimator_disturbance_variance: float = spec(
        "", "variance of the output-disturbance integrator's driving noise", ge=1e-9, le=1e3)
    estimator_measurement_variance: float = spec("", "variance of the measurement noise",
                                                 ge=1e-6, le=1e3)
    estimator_state_variance: float = spec(
        "N^2 m^2", "process-noise variance on the model states, entering at the model's "
        "input (Q_x = this B B^T)", ge=0.0, le=1e3)
    osqp_eps_abs: float = spec("", "OSQP absolute tolerance", ge=1e-12, le=1e-1)
    osqp_eps_rel: float = spec("", "OSQP relative tolerance", ge=0.0, le=1e-1)
    osqp_max_iter: int = spec("", "OSQP iteration cap (then the counted fallback)", ge=1,
                              le=100_000)


# a timeout shorter than one period trips on every sample (the rule across fields
# compares with the configured period; this is the shortest period there is)
_SHORTEST_PERIOD = SAMPLE_TIME_SPEC["ge"]

# what safety.timing_fallback_mode may name: a mode, or the requested one without its DOB
SAFE_MODES = ("without_dob", "mpc", "mpc_dob", "ff_pid_dob", "pid", "ff_pid", "pid_dob")


@dataclass(frozen=True)
class SafetyParams:
    """Fault detection and reaction (sea_control.safety): watchdogs, input ages,
    the timing monitor and the spring-torque envelope. Shared by the plant, the CAN
    driver and the controller, so the simulator enforces what the hardware does."""
    command_timeout_s: float = spec(
        "s", "no valid command for this long: zero torque (bound: this plus one period); "
        "at least one period", ge=_SHORTEST_PERIOD, le=1.0)
    state_timeout_s: float = spec(
        "s", "controller: no state for this long: command zero torque; at least one "
        "period", ge=_SHORTEST_PERIOD, le=1.0)
    run_takeover_s: float = spec(
        "s", "controller, DOB and reference in real time: a state of another run (a "
        "restarted plant or driver) is followed only once the run followed has been "
        "silent this long and the other run's states have lasted as long; until then "
        "they are refused (a second plant or driver publishing state). Longer than a "
        "live plant's stall on a loaded host, shorter than a restart; at least one period",
        ge=_SHORTEST_PERIOD, le=10.0)
    reference_max_age_s: float = spec(
        "s", "controller: a reference this many periods behind the state, or none for "
        "this long of plant time (its source gone or stalled), gives zero torque, not the "
        "last one held", ge=0, le=1.0)
    estimate_max_age_s: float = spec(
        "s", "controller: a DOB estimate older than this is not used; the DOB modes "
        "continue without it (mpc_dob as mpc, ff_pid_dob as ff_pid), bumplessly", ge=0,
        le=0.1)
    dob_restart_gap_s: float = spec(
        "s", "DOB: a gap in the states longer than this restarts the observer from the "
        "current measurement instead of stepping over the gap; at least one period",
        ge=_SHORTEST_PERIOD, le=1.0)
    dob_warmup_s: float = spec(
        "s", "DOB: after a (re)start the estimate is flagged invalid for this long", ge=0,
        le=1.0)
    dob_standby: bool = spec(
        "", "controller, real time: while the DOB node's estimate is stale, use the "
        "controller's own observer (the same sea_control.dob on the states it answers) "
        "instead of running without the DOB (losing it in a transient ran the spring "
        "away, docs/safety.md)")
    dob_ramp_in_s: float = spec(
        "s", "controller: the DOB's compensation entering the loop (the DOB taken back, "
        "a switch into a DOB mode) moves to the estimate over this long instead of "
        "shifting the law by the whole estimate at once; leaving it, the law takes up "
        "the compensation low-passed over this long and the rest ramps out (in a "
        "transient, or with a noisy estimate, the whole of it ran the spring away, "
        "docs/safety.md); 0: at once, the last compensation taken up", ge=0, le=1.0)
    timing_window_s: float = spec(
        "s", "window over which the share of commands applied on time is measured; "
        "at least one period", ge=_SHORTEST_PERIOD, le=10.0)
    min_fresh_share: float = spec(
        "", "share of on-time commands below which timing is lost (a fault)", ge=0, le=1)
    timing_recover_s: float = spec(
        "s", "timing lost is cleared (the requested mode taken back) only after this "
        "long of on-time commands in a row; at least one period", ge=_SHORTEST_PERIOD,
        le=60.0)
    late_command: str = spec(
        "", "plant / driver, a period whose command is late (until command_timeout_s): "
        "hold the newest command's torque, or plan: apply the move its MPC planned for "
        "this period (FF+PID plans none: held)", choices=("hold", "plan"))
    stop_watchdog_trips: int = spec(
        "", "plant / driver: this many command-watchdog trips or more within "
        "stop_window_s (the torque pulsing between zero and stale commands: a starved "
        "loop): latched zero torque until reset; 0: never", ge=0, le=100_000)
    stop_window_s: float = spec(
        "s", "window over which stop_watchdog_trips are counted; at least one period",
        ge=_SHORTEST_PERIOD, le=60.0)
    timing_fallback_mode: str = spec(
        "", "mode the controller runs while timing is lost (one that stays stable with "
        "late commands); without_dob: the requested mode without its DOB, whose "
        "delay margin is the loop's smallest", choices=SAFE_MODES)
    degraded_late_share: float = spec(
        "", "share of late commands in the diagnostics window above which the level is "
        "WARN", ge=0, le=1)
    spring_torque_limit_nm: float = spec(
        "N m", "|spring torque| above this: latched fault, zero torque (plant and driver)",
        gt=0, le=1000.0)
    # a plausible but wrong deflection (sea_control.deflection_check): finite, in range,
    # and not the spring's; the envelope above is only as good as this sensor
    deflection_check_window_s: float = spec(
        "s", "plant / driver: the deflection's residuals against the motor and link "
        "encoders and against the motor side are averaged over this long before they are "
        "judged (one bad sample is not a fault); at least one period",
        ge=_SHORTEST_PERIOD, le=1.0)
    deflection_kinematic_tolerance_nm: float = spec(
        "N m", "plant / driver: |K (theta_d - theta_m / N + theta_l)| (eq. 4) above this, "
        "averaged over deflection_check_window_s, is a deflection sensor fault; above the "
        "encoders' and the gear's transmission error. Needs three independently measured "
        "angles (a spring encoder beside the motor and link encoders); a module that "
        "derives one from the other two has nothing to check (the drivers skip it); "
        "0: off", ge=0.0, le=1000.0)
    deflection_motor_side_tolerance_nm: float = spec(
        "N m", "plant / driver: |K theta_d - N (tau_m - B_m omega_m - J_m d omega_m/dt)| "
        "(the measured spring torque minus what the motor's equation says it transmits, "
        "eq. 1) above this, averaged over deflection_check_window_s, is a deflection "
        "sensor fault; it cannot tell an offset from a spring-side torque the sensor does "
        "not see (D_s) or from motor-side friction times N, so it must exceed both; "
        "0: off", ge=0.0, le=1000.0)
    deflection_check_reaction: str = spec(
        "", "plant / driver, a deflection sensor fault: latch (zero torque until reset, "
        "ERROR: the force loop and the envelope both read that sensor) or warn (WARN "
        "only: for commissioning a module's tolerances)", choices=("latch", "warn"))
    # the stability gate (sea_control.analysis.stability): a gate against destabilising
    # changes, not a tuning target, so well below what a tuned loop leaves
    stability_min_gain_margin_db: float = spec(
        "dB", "controller: a run-time change of the laws' parameters (or a mode switch) is "
        "refused if a loop it may run (the mode, without its DOB, the timing fallback), on "
        "the nominal plant with the command in its own period or one period late, is "
        "unstable or leaves a gain margin, up or down, below this at the plant input; "
        "0: stability only", ge=0.0, le=20.0)
    stability_min_phase_margin_deg: float = spec(
        "deg", "controller: as stability_min_gain_margin_db, for the phase margin at the "
        "plant input; 0: stability only", ge=0.0, le=90.0)
    # an application's setpoints (controller, reference_source: setpoint)
    setpoint_timeout_s: float = spec(
        "s", "controller: no setpoint for this long (the application stopped or lags): "
        "the torque reference ramps to zero over setpoint_stale_ramp_s, WARN; above the "
        "application's own period; at least one period", ge=_SHORTEST_PERIOD, le=10.0)
    setpoint_stale_ramp_s: float = spec(
        "s", "controller: a stale setpoint's torque reference goes to zero over this long "
        "(never a step)", gt=0, le=10.0)
    setpoint_start_ramp_s: float = spec(
        "s", "controller: at a start (activation, a new run: arming, a re-arm) the torque "
        "reference begins at the measured spring torque, and the first setpoint after a "
        "start or a stale episode (force or impedance) is reached from where the "
        "reference is over this long (never a step); at least one period",
        ge=_SHORTEST_PERIOD, le=10.0)
    setpoint_torque_share: float = spec(
        "", "controller: a setpoint's |spring torque| is limited to this share of "
        "spring_torque_limit_nm (counted), so that tracking overshoot stays inside the "
        "envelope", gt=0, le=0.95)
    setpoint_max_slew_nm_per_s: float = spec(
        "N m/s", "controller: the torque reference follows a setpoint at most this fast "
        "(a step becomes a ramp)", gt=0, le=1e6)
    setpoint_between: str = spec(
        "", "controller: the reference between two force setpoints: hold the newest, or "
        "linear: on along the line of the last two (by arrival time, at most one of "
        "their intervals ahead, inside the torque limit; for smooth streams only: after "
        "a step it overshoots by up to that step for one interval)",
        choices=("hold", "linear"))
    setpoint_max_stiffness_share: float = spec(
        "", "controller: an impedance setpoint's virtual stiffness may be at most this "
        "share of the spring's (plant.spring_stiffness); a stiffer one is refused. Above 1 "
        "an SEA cannot render it passively; the loop's stability limit is lower "
        "(`make interaction`: impedance_limits, docs/ros-host.md section 5)", gt=0, le=1.0)
    setpoint_max_damping_nm_s_per_rad: float = spec(
        "N m s/rad", "controller: an impedance setpoint's virtual damping may be at most "
        "this; a larger one is refused (the loop's stability limit: `make interaction`, "
        "impedance_limits)", gt=0, le=1000.0)


SECTIONS = {"plant": PlantParams, "dob": DobParams, "ff_pid": FfPidParams, "mpc": MpcParams,
            "safety": SafetyParams, "simulator": SimulatorParams}
# the sections a robot (controller, DOB, CAN driver) uses: every one but the simulator's
ROBOT_SECTIONS = tuple(s for s in SECTIONS if s != "simulator")


def stack_keys() -> dict[str, dict]:
    """Every key of a stack file, dotted ('sample_time_s', 'plant.gear_ratio', ...) ->
    its metadata."""
    keys = {"sample_time_s": SAMPLE_TIME_SPEC}
    for section, cls in SECTIONS.items():
        keys.update({f"{section}.{k}": m for k, m in field_specs(cls).items()})
    return keys


# -- rules across fields ----------------------------------------------------------
# (keys, must hold, why): checked on every StackConfig, so a file, an override and a
# run-time ROS change all meet them.
def _nyquist_rule(key: str):
    section, name = key.split(".")
    return ((key, "sample_time_s"),
            lambda c: getattr(getattr(c, section), name) < 0.5 / c.sample_time_s,
            lambda c: f"'{key}' = {getattr(getattr(c, section), name)!r} Hz must be below "
                      f"the Nyquist frequency 0.5 / 'sample_time_s' = "
                      f"{0.5 / c.sample_time_s:g} Hz")


def _period_rule(key: str):
    section, name = key.split(".")
    return ((key, "sample_time_s"),
            lambda c: getattr(getattr(c, section), name) >= c.sample_time_s,
            lambda c: f"'{key}' = {getattr(getattr(c, section), name)!r} s must be at least "
                      f"one period, 'sample_time_s' = {c.sample_time_s!r} s")


def whole_periods(interval_s: float, period_s: float) -> int | None:
    """``interval_s`` / ``period_s`` when it is a whole number >= 1 (to 1e-9), else None."""
    ratio = interval_s / period_s
    n = round(ratio)
    return n if n >= 1 and abs(ratio - n) <= 1e-9 * n else None


_RULES = [
    _nyquist_rule("dob.q1_cutoff_hz"),
    _nyquist_rule("ff_pid.q2_cutoff_hz"),
    _nyquist_rule("ff_pid.derivative_filter_hz"),
    (("mpc.sample_time_s", "sample_time_s"),
     lambda c: whole_periods(c.mpc.sample_time_s, c.sample_time_s) is not None,
     lambda c: f"'mpc.sample_time_s' = {c.mpc.sample_time_s!r} s must be a whole number "
               f"(>= 1) of control periods, 'sample_time_s' = {c.sample_time_s!r} s"),
    (("mpc.control_horizon", "mpc.prediction_horizon"),
     lambda c: c.mpc.control_horizon <= c.mpc.prediction_horizon,
     lambda c: f"'mpc.control_horizon' = {c.mpc.control_horizon} must not exceed "
               f"'mpc.prediction_horizon' = {c.mpc.prediction_horizon}"),
    # a timeout shorter than the period trips on every sample
    _period_rule("safety.command_timeout_s"),
    _period_rule("safety.state_timeout_s"),
    _period_rule("safety.run_takeover_s"),
    _period_rule("safety.dob_restart_gap_s"),
    _period_rule("safety.timing_window_s"),
    _period_rule("safety.timing_recover_s"),
    _period_rule("safety.stop_window_s"),
    _period_rule("safety.setpoint_timeout_s"),
    _period_rule("safety.deflection_check_window_s"),
    _period_rule("safety.setpoint_start_ramp_s"),
]


def check_consistency(cfg: "StackConfig") -> None:
    """The rules across fields; raises ConfigError naming the source and the keys."""
    for _keys, ok, why in _RULES:
        if not ok(cfg):
            raise ConfigError(f"{cfg.source or 'configuration'}: {why(cfg)}")


@dataclass(frozen=True)
class StackConfig:
    """Everything in ``config/sea.yaml``; validated as a whole when built."""
    sample_time_s: float
    plant: PlantParams
    dob: DobParams
    ff_pid: FfPidParams
    mpc: MpcParams
    safety: SafetyParams
    simulator: SimulatorParams
    source: str = ""

    def __post_init__(self):
        try:
            check_value("sample_time_s", self.sample_time_s, SAMPLE_TIME_SPEC)
        except ValueError as err:
            raise ConfigError(f"{self.source or 'configuration'}: {err}") from None
        check_consistency(self)

    def with_section(self, name: str, **changes) -> "StackConfig":
        """A copy with some fields of one section changed (validated again)."""
        section = getattr(self, name)
        merged = dataclasses.asdict(section) | changes
        source = self.source if self.source.endswith("(override)") \
            else f"{self.source} (override)"
        new = from_mapping(type(section), merged, source, f"{name}.")
        return dataclasses.replace(self, source=source, **{name: new})


# -- files ------------------------------------------------------------------------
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


class _Loader(yaml.SafeLoader):
    """SafeLoader reading floats as YAML 1.2 (and ROS's parameter parser) do:
    ``1e-3``, ``1.0e300``, ``.5`` and ``5.`` are floats. PyYAML's YAML 1.1 rule wants
    a dot and a signed exponent, so it reads ``1.0e300`` as a string that ROS reads
    as a double. Integers still resolve first (their resolver comes earlier)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^[-+]?(?:[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                       |\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
                       |[0-9][0-9_]*[eE][-+]?[0-9]+)$""", re.X),
    list("-+0123456789."))


def parse_yaml(text: str, source: str = "<string>") -> Any:
    """YAML text -> Python, floats as ROS reads them (see _Loader)."""
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as err:
        raise ConfigError(f"{source}: not valid YAML: {' '.join(str(err).split())}") from None


def load_yaml(path: Path | str) -> Any:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror}") from None
    return parse_yaml(text, str(path))


def load_section(path: Path | str, key: str) -> Mapping:
    """The mapping under top-level ``key`` of a YAML file (scenario, sweep, tuning)."""
    doc = load_yaml(path)
    if not isinstance(doc, Mapping) or not isinstance(doc.get(key), Mapping):
        raise ConfigError(f"{path}: missing key '{key}'")
    return doc[key]


def ros_parameters(doc: Any, source: str) -> Mapping:
    """The ``ros__parameters`` mapping of a ROS 2 parameter file (first node entry)."""
    if doc is None:
        raise ConfigError(f"{source}: empty file (expected a ROS 2 parameter file, "
                          "'/**: ros__parameters: ...')")
    if not isinstance(doc, Mapping) or not doc:
        raise ConfigError(f"{source}: expected a ROS 2 parameter file "
                          "('/**: ros__parameters: ...')")
    node = next(iter(doc.values()))
    if not isinstance(node, Mapping) or "ros__parameters" not in node:
        raise ConfigError(f"{source}: missing key 'ros__parameters'")
    params = node["ros__parameters"]
    if params is None:
        raise ConfigError(f"{source}: 'ros__parameters' is empty")
    if not isinstance(params, Mapping):
        raise ConfigError(f"{source}: 'ros__parameters' must be a mapping")
    return params


def load_params_section(path: Path | str, section: str, cls):
    """Dataclass ``cls`` from section ``section`` of the ROS 2 parameter file ``path``
    (``/**: ros__parameters: {section: {...}}``), the only key there: the files of the
    CAN driver. Errors name the file and the dotted key."""
    params = ros_parameters(load_yaml(path), str(path))
    if section not in params:
        raise ConfigError(f"{path}: missing section '{section}'")
    unknown = sorted(map(str, set(params) - {section}))
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {', '.join(unknown)}")
    return from_mapping(cls, params[section], str(path), f"{section}.")


def _flat_keys(params: Mapping, source: str) -> dict[str, tuple[Any, str]]:
    """Dotted key -> (value, source) of one file's ros__parameters; unknown keys and
    misshapen sections raise ConfigError naming the file and key."""
    known = stack_keys()
    out, unknown = {}, []
    for top, value in params.items():
        if top in SECTIONS:
            if not isinstance(value, Mapping):
                raise ConfigError(f"{source}: '{top}' must be a mapping")
            for name, v in value.items():
                key = f"{top}.{name}"
                if key in known:
                    out[key] = (v, source)
                else:
                    unknown.append(key)
        elif top in known:
            out[top] = (value, source)
        else:
            unknown.append(str(top))
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {', '.join(sorted(unknown))}")
    return out


def _build(values: Mapping[str, tuple[Any, str]], source: str, missing_hint: str = "") \
        -> StackConfig:
    """StackConfig from dotted keys -> (value, the file it came from)."""
    for section in SECTIONS:
        if not any(k.startswith(section + ".") for k in values):
            raise ConfigError(f"{source}: missing section '{section}'{missing_hint}")
    checked = {}
    for key, meta in stack_keys().items():
        if key not in values:
            raise ConfigError(f"{source}: missing key '{key}' ({meta['description']})"
                              f"{missing_hint}")
        value, origin = values[key]
        try:
            checked[key] = check_value(key, value, meta)
        except ValueError as err:
            raise ConfigError(f"{origin}: {err}") from None
    sections = {s: cls(**{n: checked[f"{s}.{n}"] for n in field_specs(cls)})
                for s, cls in SECTIONS.items()}
    return StackConfig(sample_time_s=checked["sample_time_s"], source=source, **sections)


def load_layered(paths: Sequence[Path | str]) -> StackConfig:
    """Load stack files in order, each overriding the keys of the ones before.

    Every file must be a non-empty ROS 2 parameter file whose keys are all known
    (an error names that file and key); together they must give every key (an
    error names the last file). A value error names the file the value came from.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise ConfigError("no parameter file given")
    values: dict[str, tuple[Any, str]] = {}
    for path in paths:
        values.update(_flat_keys(ros_parameters(load_yaml(path), str(path)), str(path)))
    source = " + ".join(map(str, paths))
    hint = "" if len(paths) == 1 else f" (in none of {', '.join(map(str, paths))})"
    return _build(values, str(paths[-1]) if len(paths) == 1 else source, hint)


def params_file_list(value: Any, source: str = "params_files") -> list[Path]:
    """The stack files a ``params_files`` value names, in layering order: a list of
    paths (what a launch argument ``[a.yaml, b.yaml]`` becomes), or one string of
    paths separated by commas; '' or []: none. Anything else: ConfigError naming
    ``source``."""
    if isinstance(value, str):
        items = value.split(",")
    elif isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        items = list(value)
    else:
        raise ConfigError(f"{source}: {value!r} is not a list of parameter files (paths, "
                          "or one string of paths separated by commas)")
    paths = [item.strip() for item in items]
    if any(not p for p in paths) and any(paths):
        raise ConfigError(f"{source}: {value!r} has an empty path")
    return [Path(p) for p in paths if p]


def merged_parameters(paths: Sequence[Path | str]) -> str:
    """One complete parameter file's text from layered ones (later keys override, as in
    ``load_layered``), so a recording describes itself."""
    merged: dict = {}
    for path in paths:
        for key, value in ros_parameters(load_yaml(path), str(path)).items():
            if isinstance(value, dict):
                merged.setdefault(key, {}).update(value)
            else:
                merged[key] = value
    return yaml.safe_dump({"/**": {"ros__parameters": merged}}, sort_keys=False)


def load_stack_config(path: Path | str | None = None,
                      base: Path | str | Iterable[Path | str] | None = None) -> StackConfig:
    """Load and validate ``config/sea.yaml`` (or ``path``).

    Without ``base`` the file must be complete. With ``base`` (a file or files,
    e.g. ``config_dir() / "sea.yaml"``) ``path`` is layered on it: see load_layered.
    """
    path = Path(path) if path is not None else config_dir() / "sea.yaml"
    if base is None:
        return load_layered([path])
    bases = [base] if isinstance(base, (str, Path)) else list(base)
    return load_layered([*bases, path])

