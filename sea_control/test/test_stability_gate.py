"""The stability gate on run-time changes of the laws (sea_control.analysis.stability)
and its place in ControlLoop.reconfigure / request_mode: every change the analysis
calls unstable, or below a minimum margin, is refused with one line and leaves the
running law untouched; every other one is applied."""
import dataclasses

import numpy as np
import pytest

from sea_control.analysis import stability
from sea_control.analysis.linearize import build_loop
from sea_control.control_loop import ControlLoop
from sea_control.force_controller import MODES
from sea_control.safety import modes_run_for


def with_safety(cfg, **changes):
    return cfg.with_section("safety", **changes)


def test_the_papers_parameters_pass_in_every_mode(cfg):
    verdict = stability.check(cfg, tuple(MODES))
    assert verdict.ok, verdict.reason()
    assert {(v.mode, v.extra_delay) for v in verdict.loops} == \
        {(m, d) for m in MODES for d in stability.GATE_DELAYS}


def test_the_gates_stability_is_the_closed_loops_eigenvalues(cfg):
    for kp in (3.0, 3e4):
        c = cfg.with_section("ff_pid", kp=kp)
        for v in stability.check(c, ("ff_pid_dob",)).loops:
            poles = build_loop(c, "ff_pid_dob", extra_delay=v.extra_delay).closed.poles()
            assert v.stable == bool(np.all(np.abs(poles) < 1.0))
            assert v.spectral_radius == pytest.approx(np.max(np.abs(poles)))


def test_the_modes_checked_are_those_the_supervisor_may_run(cfg):
    assert stability.modes_to_check(cfg, "mpc_dob") == ("mpc_dob", "mpc", "ff_pid")
    c = with_safety(cfg, timing_fallback_mode="without_dob")
    assert stability.modes_to_check(c, "ff_pid_dob") == ("ff_pid_dob", "ff_pid")
    assert modes_run_for("mpc", "mpc_dob") == ("mpc", "mpc_dob")


CHANGES = [("ff_pid", "kp", v) for v in (0.0, 3.0, 30.0, 300.0, 1000.0, 3000.0, 3e4, 1e5)] + \
          [("ff_pid", "kd", v) for v in (0.0, 5.0, 50.0)] + \
          [("ff_pid", "ki", 0.0), ("dob", "q1_cutoff_hz", 20.0), ("dob", "q1_cutoff_hz", 400.0),
           ("mpc", "input_weight", 1e-6), ("mpc", "output_weight", 1e6)]


@pytest.mark.parametrize("mode", ["ff_pid_dob", "mpc_dob"])
def test_every_change_the_gate_refuses_is_refused_and_every_other_applied(cfg, mode):
    refused = applied = 0
    loop = ControlLoop(cfg, mode)
    for section, key, value in CHANGES:
        before, controller = loop.cfg, loop.controller
        new = cfg.with_section(section, **{key: value})
        verdict = stability.check(new, stability.modes_to_check(new, mode))
        if verdict.ok:
            loop.reconfigure(new)
            assert loop.cfg is new and loop.controller is not controller
            applied += 1
            continue
        with pytest.raises(stability.UnstableChange) as err:
            loop.reconfigure(new)
        text = str(err.value)
        assert "\n" not in text and f"{section}.{key} = {value:g}" in text, text
        assert verdict.failed.mode in text
        assert loop.cfg is before and loop.controller is controller   # untouched
        refused += 1
    assert refused >= 3 and applied >= 5   # both sides of the gate were met


def test_a_refused_change_leaves_the_running_law_stepping_as_before(cfg):
    loop, twin = ControlLoop(cfg, "ff_pid_dob"), ControlLoop(cfg, "ff_pid_dob")
    for lp in (loop, twin):
        lp.activate()
    for k in range(20):
        if k == 10:
            with pytest.raises(stability.UnstableChange):
                loop.reconfigure(cfg.with_section("ff_pid", kp=3e4))
        a, b = (lp.step(reference_rad=1e-3, reference_seq=k, disturbance_estimate_nm=0.01,
                        estimate_seq=k, seq=k, deflection_rad=5e-4 * k / 20,
                        applied_torque_prev_nm=0.1, answered_command_seq=k - 1)
                for lp in (loop, twin))
        assert a.motor_torque == b.motor_torque


def test_the_minimum_margins_are_the_schemas(cfg):
    """A minimum above what the paper's loops leave refuses a change that is stable;
    0 gates on stability alone."""
    worst_pm = min(v.phase_margin_deg for v in stability.check(cfg, ("ff_pid_dob",)).loops)
    strict = with_safety(cfg, stability_min_phase_margin_deg=min(90.0, worst_pm + 5.0))
    loop = ControlLoop(cfg, "ff_pid_dob")
    with pytest.raises(stability.UnstableChange, match="phase margin of .* below "
                       "safety.stability_min_phase_margin_deg"):
        loop.reconfigure(strict)
    assert loop.cfg is cfg
    kp = 1000.0   # stable on the nominal plant, a phase margin below the default minimum
    gated = cfg.with_section("ff_pid", kp=kp)
    assert not stability.check(gated, ("ff_pid_dob",)).ok
    assert all(v.stable for v in stability.check(gated, ("ff_pid_dob",)).loops)
    lenient = dataclasses.replace(gated, safety=with_safety(
        cfg, stability_min_gain_margin_db=0.0, stability_min_phase_margin_deg=0.0).safety)
    assert stability.check(lenient, ("ff_pid_dob",)).ok


def test_a_mode_switch_to_a_mode_that_fails_the_gate_is_refused(cfg):
    # started with gains only the MPC modes survive (start-up is not gated) and a
    # fallback that keeps the FF+PID law out of the MPC's loops
    start = with_safety(cfg.with_section("ff_pid", kp=3e4), timing_fallback_mode="without_dob")
    loop = ControlLoop(start, "mpc_dob")
    with pytest.raises(stability.UnstableChange, match="mode = ff_pid_dob .*unstable"):
        loop.request_mode("ff_pid_dob")
    assert loop.requested_mode == "mpc_dob" and loop.controller.mode == "mpc_dob"
    loop.request_mode("mpc")
    assert loop.requested_mode == "mpc"
    with pytest.raises(ValueError, match="unknown mode"):
        loop.check_mode_request("nope")


def test_an_unrelated_change_does_not_run_the_gate(cfg, monkeypatch):
    calls = []
    monkeypatch.setattr(stability, "require", lambda *a, **k: calls.append(a))
    loop = ControlLoop(cfg, "ff_pid_dob")
    loop.reconfigure(with_safety(cfg, setpoint_timeout_s=0.5))
    assert not calls
    loop.reconfigure(cfg.with_section("ff_pid", kp=4.0))
    assert len(calls) == 1


def test_describe_change_names_each_changed_key(cfg):
    new = cfg.with_section("ff_pid", kp=30.0, kd=0.25)
    assert stability.describe_change(cfg, new) == "ff_pid.kp = 30, ff_pid.kd = 0.25"
    assert stability.describe_change(cfg, cfg) == ""
