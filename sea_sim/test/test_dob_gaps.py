"""The DOB over samples it never saw: interpolated short gaps, restart after long ones."""
import numpy as np
import pytest

from sea_control.dob import DOB_FORMS, DisturbanceObserver
from sea_control.force_controller import ForceController
from sea_control.nominal_model import NominalPlant
from sea_sim.sim.inprocess import build_plant


@pytest.fixture(scope="module", params=DOB_FORMS)
def form_cfg(cfg, request):
    # The MPC at the control period, so the torque over a gap is smooth: at its own
    # 3 ms (config/sea.yaml) the torque is a staircase and the straight line the
    # interpolation draws through it is off by 5e-4 N m whatever the gap
    # (docs/reproduction.md), which is the MPC's hold, not the DOB's gap handling.
    return cfg.with_section("dob", form=request.param).with_section(
        "mpc", sample_time_s=cfg.sample_time_s)


@pytest.fixture(scope="module")
def recorded(form_cfg, scenario):
    """(theta_d, tau_prev) of 2 s of scenario 3 under MPC+DOB, the DOB's estimates, and
    the whole d_hat the controller used (current_torque: with its q0 tau[k] part)."""
    cfg = form_cfg
    sc = scenario("3")
    dt, k_spring = cfg.sample_time_s, cfg.plant.spring_stiffness
    plant, ctl = build_plant(cfg, sc), ForceController(cfg, "mpc_dob")
    dob = make(cfg)
    inputs, estimates, used = [], [], []
    for k in range(2000):
        s = plant.state()
        inputs.append((s.deflection, plant.applied_torque))
        estimates.append(dob.step(*inputs[-1]))
        out = ctl.step(sc.reference(k * dt) / k_spring, s.deflection, estimates[-1])
        used.append(out.disturbance_compensation)
        plant.step(out.motor_torque, sc.spring_disturbance, sc.link_disturbance)
    return inputs, np.array(estimates), np.array(used)


def make(cfg):
    return DisturbanceObserver.from_params(NominalPlant.from_params(cfg.plant), cfg.dob,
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
def test_a_short_gap_interpolated_stays_on_the_uninterrupted_estimate(form_cfg, recorded, gap):
    cfg, (inputs, full, used) = form_cfg, recorded
    # estimate and d_hat differ by q0 tau[k], the same in every re-run of the inputs
    typical = np.abs(used[500:]).max()
    after = slice(1500 + gap, 1600)
    err_interp = np.abs(rerun(cfg, inputs, 1500, gap, "interpolate")[after] - full[after]).max()
    err_once = np.abs(rerun(cfg, inputs, 1500, gap, "step")[after] - full[after]).max()
    assert err_interp < 0.02 * typical, (err_interp, typical)
    assert err_once > 5 * typical  # what stepping once over the gap did


def test_a_restart_takes_the_static_estimate_and_settles(form_cfg, recorded):
    cfg, (inputs, full, used) = form_cfg, recorded
    out = rerun(cfg, inputs, 1000, 500, "restart")
    dc = NominalPlant.from_params(cfg.plant).dc_gain
    theta_d, tau = inputs[1500]
    # with the torque held (current_torque: the q0 tau[k] part added for tau[k] = tau)
    assert make(cfg).compensation(out[1500], tau) == pytest.approx(theta_d / dc - tau, rel=1e-9)
    warmup = round(cfg.safety.dob_warmup_s / cfg.sample_time_s)
    # the static estimate is off while the plant moves (the node flags it invalid for
    # the warm-up); after the warm-up it is back near the uninterrupted one
    assert np.abs(out[1500 + warmup:1600] - full[1500 + warmup:1600]).max() \
        < 2 * np.abs(used[500:]).max()


def test_non_finite_inputs_leave_the_observer_alone(form_cfg):
    dob = make(form_cfg)
    dob.step(1e-3, 0.5)
    before = dob.estimate
    assert np.isnan(dob.step_over_gap(float("nan"), 0.0, missed=2))
    assert dob.estimate == before
    assert np.isnan(dob.restart(float("inf"), 0.0))
