"""Every value the schema accepts builds a working stack: each numeric parameter at
each of its bounds and just inside (one at a time, the others at sea.yaml's values)
gives, in every controller mode, finite commands within the torque limit and a
finite DOB estimate over a short closed-loop run on the simulated SEA. A bound the
schema excludes (gt/lt) is refused at load, naming the key.

When a rule across fields would refuse the combination with sea.yaml's other
values (a cut-off above Nyquist at the default period, M > P), the partner is
moved to where the rule holds, so the bound itself is still tried. A few seeded
random combinations put several parameters at their bounds at once.
"""
import ctypes
import functools
import importlib.util
import math
import pathlib
import random
import zlib

import numpy as np
import pytest

from sea_control.dob import DisturbanceObserver
from sea_control.force_controller import MODES, ForceController, SolverStatus
from sea_control.params import ConfigError, SECTIONS, config_dir, load_yaml, ros_parameters, \
    stack_keys
from sea_control.params import _build  # the loader's own builder: same checks as a file
from sea_control.scenario import Scenario, Signal
from sea_sim.sim.inprocess import InProcessPort, reference_preview

NYQUIST_KEYS = ("dob.q1_cutoff_hz", "ff_pid.q2_cutoff_hz", "ff_pid.derivative_filter_hz")
PERIOD_KEYS = ("safety.command_timeout_s", "safety.state_timeout_s", "safety.run_takeover_s",
               "safety.dob_restart_gap_s", "safety.timing_window_s", "safety.timing_recover_s",
               "safety.stop_window_s", "safety.setpoint_timeout_s",
               "safety.deflection_check_window_s",
               "safety.setpoint_start_ramp_s")
# read by the safety rules (sea_control.safety), not by the controller, DOB or plant:
# their bounds are checked at load only
NOT_IN_THE_LOOP = tuple(k for k in stack_keys() if k.startswith("safety."))


@functools.lru_cache(maxsize=1)
def _defaults() -> dict:
    params = ros_parameters(load_yaml(config_dir() / "sea.yaml"), "sea.yaml")
    flat = {"sample_time_s": params["sample_time_s"]}
    for section in SECTIONS:
        flat.update({f"{section}.{k}": v for k, v in params[section].items()})
    return flat


def defaults() -> dict:
    """sea.yaml as dotted keys (a fresh copy: the tests change it)."""
    return dict(_defaults())


def bounds(meta):
    """(lower, upper) whether inclusive or not."""
    lo = meta["ge"] if meta.get("ge") is not None else meta.get("gt")
    hi = meta["le"] if meta.get("le") is not None else meta.get("lt")
    return lo, hi


def inside(meta, side: str):
    """A value just inside the range, next to bound ``side`` ('lo' or 'hi')."""
    lo, hi = bounds(meta)
    if meta["type"] is int:
        return lo + 1 if side == "lo" else hi - 1
    if lo > 0:  # ranges over decades: a step that is small on a log scale
        ratio = (hi / lo) ** 1e-6
        return lo * ratio if side == "lo" else hi / ratio
    span = hi - lo
    return lo + 1e-6 * span if side == "lo" else hi - 1e-6 * span


def cases():
    out = []
    for key, meta in stack_keys().items():
        if meta["type"] not in (int, float):
            continue
        for side, exclusive, inclusive in (("lo", "gt", "ge"), ("hi", "lt", "le")):
            if meta.get(inclusive) is not None:
                out.append(pytest.param(key, meta[inclusive], True, id=f"{key}={side}"))
            else:
                out.append(pytest.param(key, meta[exclusive], False, id=f"{key}={side}(excl)"))
            out.append(pytest.param(key, inside(meta, side), True, id=f"{key}~{side}"))
    return out


def with_partners_moved(values: dict, key: str) -> dict:
    """Move the keys that a rule ties to ``key`` so that the rule holds."""
    v = dict(values)
    ts = v["sample_time_s"]
    if key == "sample_time_s":
        for k in NYQUIST_KEYS:  # cut-offs below the new Nyquist frequency
            v[k] = min(v[k], 0.4 / ts)
        for k in PERIOD_KEYS:  # timeouts at least one of the new periods
            v[k] = max(v[k], ts)
    elif key in NYQUIST_KEYS and v[key] >= 0.5 / ts:
        v["sample_time_s"] = stack_keys()["sample_time_s"]["ge"]  # the fastest loop
    elif key in PERIOD_KEYS and v[key] < ts:
        v["sample_time_s"] = max(v[key], stack_keys()["sample_time_s"]["ge"])
    elif key == "mpc.control_horizon":
        v["mpc.prediction_horizon"] = max(v["mpc.prediction_horizon"], v[key])
    elif key == "mpc.prediction_horizon":
        v["mpc.control_horizon"] = min(v["mpc.control_horizon"], v[key])
    elif key == "mpc.sample_time_s":
        # the control period that divides it into a whole number of periods, near today's
        n = max(1, round(v[key] / ts))
        v["sample_time_s"] = ts = max(v[key] / n, stack_keys()["sample_time_s"]["ge"])
        for k in NYQUIST_KEYS:
            v[k] = min(v[k], 0.4 / ts)
        for k in PERIOD_KEYS:
            v[k] = max(v[k], ts)
        return v
    # the MPC's sample time stays a whole number of the (possibly new) periods
    ts = v["sample_time_s"]
    v["mpc.sample_time_s"] = ts * max(1, round(v["mpc.sample_time_s"] / ts))
    return v


def build(values: dict):
    return _build({k: (val, "test") for k, val in values.items()}, "test")


@pytest.fixture(scope="module", autouse=True)
def single_threaded_blas():
    """OpenBLAS on one thread while these tests run: their matrices are 4 x 4 to
    200 x 200, and on a busy 2-core machine the threads' hand-offs cost 3x the
    arithmetic. The thread counts are restored after. Nothing changes where the
    libraries or their functions are not found."""
    restore = []
    for package in ("numpy", "scipy"):
        folder = pathlib.Path(importlib.util.find_spec(package).origin).parent.parent
        for lib in sorted((folder / f"{package}.libs").glob("*openblas*.so*")):
            handle = ctypes.CDLL(str(lib))
            for suffix in ("64_", ""):
                get = getattr(handle, f"scipy_openblas_get_num_threads{suffix}", None)
                set_ = getattr(handle, f"scipy_openblas_set_num_threads{suffix}", None)
                if get is not None and set_ is not None:
                    restore.append((set_, get()))
                    set_(1)
                    break
    yield
    for set_, threads in restore:
        set_(threads)


MODE_STEPS = 7  # periods per mode; every mode in one run of 6 x 7 periods


def closed_loop(cfg, first_mode: str):
    """A short run on the simulated SEA that visits every mode (the loop of
    sea_sim.sim.inprocess.run_closed_loop, with a bumpless mode switch every
    MODE_STEPS periods). Returns the commands, the controller outputs, the DOB
    estimates and the spring torques, one row per period.

    One ForceController per run: it builds all three laws whatever its mode (the
    idle ones track), so building one per mode would repeat the same work; the
    first mode rotates between cases, so each mode is also the constructed one."""
    dt = cfg.sample_time_s
    modes = list(MODES)
    modes = modes[modes.index(first_mode):] + modes[:modes.index(first_mode)]
    # a square reference twice what the motor can hold (the limit is reached),
    # disturbances on both sides of the spring, gravity on
    amplitude = 2.0 * cfg.plant.motor_torque_limit * cfg.plant.gear_ratio
    scenario = Scenario(name="extremes", description="",
                        duration_s=len(modes) * MODE_STEPS * dt,
                        reference=Signal("square", amplitude, period_s=12 * dt),
                        link_disturbance=Signal("step", 1.0, start_s=5 * dt),
                        spring_disturbance=Signal("step", 0.5, start_s=20 * dt),
                        gravity=True, link_inertia_scale=1.0, link_damping_scale=1.0)
    port = InProcessPort(cfg, scenario)
    ctrl = ForceController(cfg, modes[0])
    dob = DisturbanceObserver(ctrl.nominal, cfg.dob.q1_cutoff_hz, dt)
    rows = []
    for k in range(scenario.steps(dt)):
        deflection, applied_prev = port.sample()
        d_hat = dob.step(deflection, applied_prev)
        reference = scenario.reference(k * dt) / cfg.plant.spring_stiffness
        if k % MODE_STEPS == 0:
            ctrl.set_mode(modes[k // MODE_STEPS], reference, deflection, d_hat)
        out = ctrl.step(reference, deflection, d_hat, reference_preview(scenario, cfg, k))
        assert out.solver_status != SolverStatus.INVALID_INPUT, (ctrl.mode, k)
        rows.append((out.motor_torque, out.controller_output, d_hat,
                     cfg.plant.spring_stiffness * deflection))
        port.apply(k, out.motor_torque)
    return np.array(rows)


@pytest.mark.parametrize("key, value, accepted", cases())
def test_every_accepted_value_builds_a_working_controller(key, value, accepted, request):
    values = with_partners_moved(dict(defaults(), **{key: value}), key)
    if not accepted:
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            build(values)
        return
    cfg = build(values)
    if key in NOT_IN_THE_LOOP:
        return
    # a stable spread of first modes over the cases (hash() is salted per process)
    first_mode = list(MODES)[zlib.crc32(request.node.callspec.id.encode()) % len(MODES)]
    rows = closed_loop(cfg, first_mode)
    torque = rows[:, 0]
    assert np.all(np.isfinite(rows)), (key, value)
    assert np.all(np.abs(torque) <= cfg.plant.motor_torque_limit), (key, value)
    assert np.any(torque != 0.0), (key, value)  # it did act


def test_the_cases_reach_every_numeric_key():
    keys = {c.values[0] for c in cases()}
    numeric = {k for k, m in stack_keys().items() if m["type"] in (int, float)}
    assert keys == numeric
    for key in numeric:
        meta = stack_keys()[key]
        lo, hi = bounds(meta)
        assert lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi), key


def test_a_value_beyond_each_bound_is_refused_naming_the_key():
    base = defaults()
    for key, meta in stack_keys().items():
        if meta["type"] not in (int, float):
            continue
        lo, hi = bounds(meta)
        step = 1 if meta["type"] is int else max(abs(lo), abs(hi)) * 1e-6
        for bad in (lo - step, hi + step):
            with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
                build(dict(base, **{key: meta["type"](bad)}))


@pytest.mark.parametrize("seed", range(8))
def test_random_combinations_of_bounds_work_too(seed):
    """Several parameters at a bound (or a random value inside) at once: the
    extremes interact (a light link with a cut-off near Nyquist, huge weights on a
    stiff spring). Seeded, so a failure reproduces."""
    rng = random.Random(seed)
    keys = sorted(k for k, m in stack_keys().items()
                  if m["type"] in (int, float) and k not in NOT_IN_THE_LOOP)
    values = defaults()
    chosen = rng.sample(keys, 10)
    for key in chosen:
        meta = stack_keys()[key]
        lo, hi = bounds(meta)
        if meta["type"] is int:
            inner = rng.randint(lo, min(hi, 60))
        elif lo > 0:
            inner = math.exp(rng.uniform(math.log(lo), math.log(hi)))
        else:
            inner = rng.uniform(lo, hi)
        values[key] = rng.choice([lo, hi, inner])
    for key in chosen:
        values = with_partners_moved(values, key)
    cfg = build(values)
    rows = closed_loop(cfg, list(MODES)[seed % len(MODES)])
    assert np.all(np.isfinite(rows)), {k: values[k] for k in chosen}
    assert np.all(np.abs(rows[:, 0]) <= cfg.plant.motor_torque_limit)
    assert np.any(rows[:, 0] != 0.0)
