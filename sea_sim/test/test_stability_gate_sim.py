"""The stability gate's verdicts (sea_control.analysis.stability) against the
closed loop simulated in-process: gains on each side of the analysis's stability
boundary, with the command in its own period (``inprocess.simulate``) and one
period late (``perturbed.run`` with one extra sample). A stable verdict must
simulate bounded near the reference without touching the motor's torque limit; an
unstable one must diverge, leave the envelope or hold the motor at its limit (the
limit keeps the oscillation bounded)."""
import math

import numpy as np
import pytest

from sea_control.analysis import stability
from sea_control.scenario import Scenario, Signal
from sea_sim.analysis.perturbed import Perturbation, run
from sea_sim.sim.inprocess import simulate

AMPLITUDE_NM = 1.0
SCALES = (0.5, 0.8, 1.5, 3.0)   # of the boundary gain


def _scenario() -> Scenario:
    none = Signal("none")
    return Scenario(name="gate", description="stability gate check", duration_s=1.0,
                    reference=Signal("sine", amplitude_nm=AMPLITUDE_NM, frequency_hz=2.0),
                    link_disturbance=none, spring_disturbance=none, gravity=False,
                    link_inertia_scale=1.0, link_damping_scale=1.0)


def _stable(cfg, mode, section, key, value, delay) -> bool:
    verdict = stability.check(cfg.with_section(section, **{key: value}), (mode,))
    return next(v.stable for v in verdict.loops if v.extra_delay == delay)


def _boundary(cfg, mode, section, key, delay, lo, hi) -> float:
    """The gain where the gate's stability verdict flips, by bisection (log scale)."""
    assert _stable(cfg, mode, section, key, lo, delay)
    assert not _stable(cfg, mode, section, key, hi, delay)
    for _ in range(20):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if _stable(cfg, mode, section, key, mid, delay) else (lo, mid)
    return lo


def _grew(cfg, mode, delay) -> bool:
    """True: the loop diverged, left the envelope or holds the motor at its torque
    limit (an oscillation the limit keeps bounded); False: it tracks the reference
    without touching the limit. Anything between fails."""
    envelope, limit = cfg.safety.spring_torque_limit_nm, cfg.plant.motor_torque_limit
    if delay == 0:
        r = simulate(cfg, _scenario(), mode)
        spring, motor = r.spring_torque, r.motor_torque
        diverged = not np.all(np.isfinite(spring))
    else:
        r = run(cfg, _scenario(), mode, Perturbation(extra_delay_samples=delay),
                force_bound_nm=envelope, record=True)
        spring, motor, diverged = r.spring_torque, r.motor_torque, r.diverged
    peak = float(np.max(np.abs(spring))) if len(spring) else math.inf
    if diverged or peak > envelope:
        return True
    at_limit = float(np.mean(np.abs(motor) >= limit * (1 - 1e-9)))
    if at_limit > 0.2:
        return True
    assert at_limit == 0.0 and peak < 2 * AMPLITUDE_NM, \
        f"{mode}: peak {peak:.3g} N m, {at_limit:.0%} at the limit: neither tracking nor unstable"
    return False


@pytest.mark.parametrize("mode,section,key,hi", [
    ("ff_pid_dob", "ff_pid", "kp", 1e5), ("ff_pid", "ff_pid", "kp", 1e5),
    ("ff_pid_dob", "ff_pid", "kd", 1e3)])
@pytest.mark.parametrize("delay", stability.GATE_DELAYS)
def test_the_gates_stability_agrees_with_the_simulated_loop(cfg, mode, section, key, hi, delay):
    nominal = getattr(getattr(cfg, section), key)
    edge = _boundary(cfg, mode, section, key, delay, nominal, hi)
    seen = set()
    for scale in SCALES:
        value = edge * scale
        stable = _stable(cfg, mode, section, key, value, delay)
        assert stable == (scale < 1.0)
        c = cfg.with_section(section, **{key: value})
        assert _grew(c, mode, delay) == (not stable), (mode, key, value, delay)
        if not stable:   # and the gate refuses it
            assert not stability.check(c, (mode,)).ok
        seen.add(stable)
    assert seen == {True, False}
