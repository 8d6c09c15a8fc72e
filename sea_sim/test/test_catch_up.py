"""Laws that miss states (a busy host; the controller takes the newest only) catch
up over the gap instead of stepping once over it."""
import numpy as np
import pytest

from sea_control.dob import DisturbanceObserver
from sea_control.force_controller import ForceController
from sea_control.nominal_model import NominalPlant
from sea_sim.sim.inprocess import build_plant


def run(cfg, sc, mode, skip_every, burst, catch_up, n=2000):
    """Scenario ``sc`` where the controller and DOB see no state for ``burst`` samples
    every ``skip_every``; the plant holds the last command meanwhile. RMS [N m]."""
    dt, k_spring = cfg.sample_time_s, cfg.plant.spring_stiffness
    plant, ctl = build_plant(cfg, sc), ForceController(cfg, mode)
    dob = DisturbanceObserver(NominalPlant.from_params(cfg.plant), cfg.dob.q1_cutoff_hz, dt)
    held = d_hat = 0.0
    last = None  # (k, reference, deflection) last answered
    err = []
    for k in range(n):
        s, ref = plant.state(), sc.reference(k * dt) / k_spring
        if skip_every and k % skip_every >= skip_every - burst:
            pass  # a state nobody saw
        else:
            missed = k - last[0] - 1 if last else 0
            new_d_hat = dob.step_over_gap(s.deflection, plant.applied_torque, missed)
            if catch_up:
                ctl.catch_up(missed, last[1] if last else ref, ref,
                             last[2] if last else s.deflection, s.deflection,
                             plant.applied_torque, d_hat)
            held = ctl.step(ref, s.deflection, d_hat).motor_torque
            d_hat, last = new_d_hat, (k, ref, s.deflection)
        plant.step(held, sc.spring_disturbance, sc.link_disturbance)
        err.append(ref * k_spring - plant.state().spring_torque)
    return float(np.sqrt(np.mean(np.square(err))))


@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob"])
def test_catching_up_keeps_the_tracking_of_an_unbroken_loop(cfg, scenario, mode):
    sc = scenario("3")
    unbroken = run(cfg, sc, mode, 0, 0, False)
    stepped = run(cfg, sc, mode, 10, 3, False)
    caught_up = run(cfg, sc, mode, 10, 3, True)
    assert caught_up < 1.25 * unbroken, (unbroken, caught_up)
    assert stepped > 2 * caught_up, (stepped, caught_up)


def test_nothing_to_catch_up_changes_nothing(cfg, scenario):
    sc = scenario("3")
    a, b = ForceController(cfg, "mpc_dob"), ForceController(cfg, "mpc_dob")
    for k in range(50):
        ref = sc.reference(k * cfg.sample_time_s) / cfg.plant.spring_stiffness
        b.catch_up(0, ref, ref, 0.0, 0.0, 0.0)
        b.catch_up(2, ref, ref, float("nan"), 0.0, 0.0)  # refused: non-finite
        assert a.step(ref, 1e-5 * k, 0.01).motor_torque == b.step(ref, 1e-5 * k, 0.01).motor_torque
