"""The DOB over samples it never saw: interpolated short gaps, restart after long ones."""
import numpy as np
import pytest

from sea_control.dob import DisturbanceObserver
from sea_control.force_controller import ForceController
from sea_control.nominal_model import NominalPlant
from sea_sim.inprocess import build_plant


@pytest.fixture(scope="module")
def recorded(cfg, scenario):
    """(theta_d, tau_prev) of 2 s of scenario 3 under MPC+DOB, and the DOB's estimates."""
    sc = scenario("3")
    dt, k_spring = cfg.sample_time_s, cfg.plant.spring_stiffness
    plant, ctl = build_plant(cfg, sc), ForceController(cfg, "mpc_dob")
    dob = make(cfg)
    inputs, estimates, d_hat = [], [], 0.0
    for k in range(2000):
        s = plant.state()
        inputs.append((s.deflection, plant.applied_torque))
        estimates.append(dob.step(*inputs[-1]))
        out = ctl.step(sc.reference(k * dt) / k_spring, s.deflection, d_hat)
        d_hat = estimates[-1]
        plant.step(out.motor_torque, sc.spring_disturbance, sc.link_disturbance)
    return inputs, np.array(estimates)


def make(cfg):
    return DisturbanceObserver(NominalPlant.from_params(cfg.plant), cfg.dob.q1_cutoff_hz,
                               cfg.sample_time_s)


def rerun(cfg, inputs, start, gap, how):
    dob, out = make(cfg), []
    for k, x in enumerate(inputs):
        if start <= k < start + gap:
            out.append(np.nan)
        elif k == start + gap and how == "interpolate":
            out.append(dob.step_over_gap(*x, missed=gap))
        elif k == start + gap and how == "restart":
            out.append(dob.restart(*x))
        else:
            out.append(dob.step(*x))
    return np.array(out)


@pytest.mark.parametrize("gap", [1, 3, 10])
def test_a_short_gap_interpolated_stays_on_the_uninterrupted_estimate(cfg, recorded, gap):
    inputs, full = recorded
    typical = np.abs(full[500:]).max()
    after = slice(1500 + gap, 1600)
    err_interp = np.abs(rerun(cfg, inputs, 1500, gap, "interpolate")[after] - full[after]).max()
    err_once = np.abs(rerun(cfg, inputs, 1500, gap, "step")[after] - full[after]).max()
    assert err_interp < 0.02 * typical, (err_interp, typical)
    assert err_once > 5 * typical  # what stepping once over the gap did


def test_a_restart_takes_the_static_estimate_and_settles(cfg, recorded):
    inputs, full = recorded
    out = rerun(cfg, inputs, 1000, 500, "restart")
    dc = NominalPlant.from_params(cfg.plant).dc_gain
    theta_d, tau = inputs[1500]
    assert out[1500] == pytest.approx(theta_d / dc - tau, rel=1e-9)
    warmup = round(cfg.safety.dob_warmup_s / cfg.sample_time_s)
    # the static estimate is off while the plant moves (the node flags it invalid for
    # the warm-up); after the warm-up it is back near the uninterrupted one
    assert np.abs(out[1500 + warmup:1600] - full[1500 + warmup:1600]).max() \
        < 2 * np.abs(full[500:]).max()


def test_non_finite_inputs_leave_the_observer_alone(cfg):
    dob = make(cfg)
    dob.step(1e-3, 0.5)
    before = dob.estimate
    assert np.isnan(dob.step_over_gap(float("nan"), 0.0, missed=2))
    assert dob.estimate == before
    assert np.isnan(dob.restart(float("inf"), 0.0))
