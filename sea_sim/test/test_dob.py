"""Disturbance observer: estimates and rejects spring and link disturbances."""
import numpy as np
import pytest

from sea_control.dob import DOB_FORMS, DisturbanceObserver
from sea_control.force_controller import ForceController
from sea_control.nominal_model import NominalPlant
from sea_sim.sim.plant import SeaPlant


def run_hold(cfg, mode, spring=0.0, link=0.0, seconds=1.5, ref_nm=5.0):
    dt = cfg.sample_time_s
    plant = SeaPlant(cfg.plant, dt, gravity_on=False, simulator=cfg.simulator)
    ctrl = ForceController(cfg, mode)
    dob = DisturbanceObserver.from_params(ctrl.nominal, cfg.dob, dt)
    err, est = [], []
    for k in range(int(seconds / dt)):
        d = dob.step(plant.deflection, plant.applied_torque)
        ref = ref_nm / cfg.plant.spring_stiffness
        out = ctrl.step(ref, plant.deflection, d)
        err.append(ref_nm - plant.state().spring_torque)
        est.append(out.disturbance_compensation)
        on = k * dt >= 0.5
        plant.step(out.motor_torque, spring if on else 0.0, link if on else 0.0)
    return np.array(err), np.array(est)


def equivalent_input_disturbance(p, d_s, d_l):
    """DC input-equivalent disturbance of eq. (5): -(N^-2 P_m + P_l) D_s / (N^-1 P_m) etc."""
    ratio = p.motor_damping / p.link_damping  # P_l / P_m at s -> 0
    return -(1.0 / p.gear_ratio + p.gear_ratio * ratio) * d_s - p.gear_ratio * ratio * d_l


@pytest.fixture(params=DOB_FORMS)
def form_cfg(cfg, request):
    return cfg.with_section("dob", form=request.param)


@pytest.mark.parametrize("spring, link", [(1.0, 0.0), (0.0, 1.0)])
def test_step_disturbance_estimated_and_rejected(form_cfg, spring, link):
    cfg = form_cfg
    err, est = run_hold(cfg, "ff_pid_dob", spring=spring, link=link)
    expected = equivalent_input_disturbance(cfg.plant, spring, link)
    assert est[-1] == pytest.approx(expected, rel=0.02)
    assert abs(err[-1]) < 1e-3  # N m, at steady state
    # without the DOB the same disturbance leaves an error the weak PID has not removed
    err_no_dob, _ = run_hold(cfg, "ff_pid", spring=spring, link=link)
    assert abs(err_no_dob[-1] - err_no_dob[490]) > 10 * abs(err[-1] - err[490])


def test_estimate_is_zero_on_the_nominal_plant_at_rest(form_cfg):
    cfg = form_cfg
    nominal = NominalPlant.from_params(cfg.plant)
    dob = DisturbanceObserver.from_params(nominal, cfg.dob, cfg.sample_time_s)
    plant = SeaPlant(cfg.plant, cfg.sample_time_s, gravity_on=False, simulator=cfg.simulator)
    tau = 0.05
    for _ in range(3000):
        d = dob.compensation(dob.step(plant.deflection, plant.applied_torque), tau)
        plant.step(tau)
    assert abs(d) < 1e-6 * tau


def test_loop_is_stable_at_paper_cutoff(form_cfg):
    """Closed loop DOB + nominal plant: a torque kick decays."""
    err, est = run_hold(form_cfg, "ff_pid_dob", spring=1.0, seconds=3.0, ref_nm=0.0)
    assert np.all(np.isfinite(est))
    tail = np.abs(err[-500:])
    assert tail.max() < 1e-3


@pytest.mark.parametrize("form", DOB_FORMS)
def test_rejects_cutoff_above_nyquist(cfg, form):
    with pytest.raises(ValueError, match="Nyquist"):
        DisturbanceObserver(NominalPlant.from_params(cfg.plant), 600.0, 1e-3, form)


def test_rejects_an_unknown_form(cfg):
    with pytest.raises(ValueError, match="previous_torque, current_torque"):
        DisturbanceObserver(NominalPlant.from_params(cfg.plant), 150.0, 1e-3, "tustin")


def test_non_finite_input_gives_nan_and_keeps_state(form_cfg):
    cfg = form_cfg
    nominal = NominalPlant.from_params(cfg.plant)
    a = DisturbanceObserver.from_params(nominal, cfg.dob, cfg.sample_time_s)
    b = DisturbanceObserver.from_params(nominal, cfg.dob, cfg.sample_time_s)
    for k in range(5):
        a.step(1e-4 * k, 0.01)
        b.step(1e-4 * k, 0.01)
    assert np.isnan(a.step(float("nan"), 0.0))
    assert np.isnan(a.step(1e-4, float("inf")))
    assert a.step(6e-4, 0.02) == b.step(6e-4, 0.02)  # the bad samples left no trace


def test_the_building_blocks_refuse_what_would_give_nan_filters(cfg):
    """Below the schema (which keeps these out): a clear ValueError at build, not a
    NaN torque at 1 kHz."""
    import dataclasses
    import math

    from sea_control.discrete_filter import DiscreteFilter, tustin
    from sea_control.filters import butterworth2, critically_damped2
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="cut-off"):
            butterworth2(bad)
        with pytest.raises(ValueError, match="cut-off"):
            critically_damped2(bad)
    with pytest.raises(ValueError, match="not finite"):
        DiscreteFilter([1.0, math.inf], [1.0, 0.5], 1e-3)
    with pytest.raises(ValueError, match="sample time"):
        tustin([1.0], [1.0, 1.0], 0.0)
    with pytest.raises(ValueError, match="link_damping"):
        NominalPlant.from_params(dataclasses.replace(cfg.plant, link_damping=0.0))


@pytest.mark.parametrize("form", DOB_FORMS)
def test_estimate_stays_finite_just_below_nyquist(cfg, form):
    nominal = NominalPlant.from_params(cfg.plant)
    nyquist = 0.5 / cfg.sample_time_s
    dob = DisturbanceObserver(nominal, nyquist * (1 - 1e-9), cfg.sample_time_s, form)
    plant = SeaPlant(cfg.plant, cfg.sample_time_s, gravity_on=False, simulator=cfg.simulator)
    est = []
    for k in range(500):
        est.append(dob.step(plant.deflection, plant.applied_torque))
        plant.step(1.0 if k % 50 < 25 else -1.0)
    assert np.all(np.isfinite(est)) and max(map(abs, est)) < 1e3
