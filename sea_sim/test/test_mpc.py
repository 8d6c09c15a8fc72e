"""MPC: constraints, offset-free tracking under mismatch, and the closed form."""
import math

import numpy as np
import pytest

from sea_control.force_controller import ForceController
from sea_control.mpc import ModelPredictiveController
from sea_control.nominal_model import NominalPlant
from sea_sim.plant import SeaPlant


def make_mpc(cfg, **changes):
    c = cfg.with_section("mpc", **changes) if changes else cfg
    return ModelPredictiveController(NominalPlant.from_params(c.plant), c.mpc, c.sample_time_s,
                                     c.plant.spring_stiffness, c.plant.motor_torque_limit), c


@pytest.mark.parametrize("weight_on", ["delta_u", "u"])
def test_input_constraints_never_violated(cfg, weight_on):
    mpc, c = make_mpc(cfg, input_weight_on=weight_on)
    plant = SeaPlant(c.plant, c.sample_time_s, gravity_on=False, simulator=c.simulator)
    limit = c.plant.motor_torque_limit
    us = []
    for k in range(600):
        ref = (200.0 if (k // 150) % 2 == 0 else -200.0) / c.plant.spring_stiffness
        sol = mpc.step(plant.deflection, ref)
        us.append(sol.u)
        plant.step(sol.u)
    us = np.array(us)
    assert np.max(np.abs(us)) <= limit + 1e-9
    assert np.max(np.abs(us)) == pytest.approx(limit)  # the test did drive it to the limit


@pytest.mark.parametrize("jl, bl", [(1.5, 0.75), (0.75, 1.5)])
def test_no_steady_state_offset_under_model_mismatch(cfg, jl, bl):
    """Constant disturbances and a wrong J_l, B_l: the output-disturbance integrator
    removes the offset. (No gravity: on a spinning link it is a periodic
    disturbance, so there would be no steady state to check.)"""
    dt = cfg.sample_time_s
    plant = SeaPlant.with_variation(cfg.plant, dt, jl, bl, gravity_on=False,
                                    simulator=cfg.simulator)
    ctrl = ForceController(cfg, "mpc")
    ref_nm = 6.0
    for k in range(4000):
        ctrl_out = ctrl.step(ref_nm / cfg.plant.spring_stiffness, plant.deflection)
        plant.step(ctrl_out.motor_torque, 0.5 if k > 500 else 0.0, 0.5 if k > 800 else 0.0)
    assert plant.state().spring_torque == pytest.approx(ref_nm, abs=1e-3)


def brute_force_first_move(mpc, c, z, ref_out):
    """Independent closed form: build the prediction by simulating the augmented
    model for each unit move, then solve the weighted least-squares problem."""
    p, m = c.mpc.prediction_horizon, c.mpc.control_horizon

    def predict(z0, u_prev, moves):
        zs, u, ys = z0.copy(), u_prev, []
        for j in range(p):
            if j < m:
                u = u + moves[j]
            zs = mpc.A @ zs + mpc.B.ravel() * u
            ys.append(float((mpc.C @ zs).item()))
        return np.array(ys)

    free = predict(z, mpc.u_prev, np.zeros(m))
    g = np.column_stack([predict(np.zeros_like(z), 0.0, np.eye(m)[i]) for i in range(m)])
    we, wu = c.mpc.output_weight, c.mpc.input_weight
    if c.mpc.squared_weights:
        we, wu = we**2, wu**2
    a = np.vstack([np.sqrt(we) * g, np.sqrt(wu) * np.eye(m)])
    rhs = np.concatenate([np.sqrt(we) * (ref_out - free), np.zeros(m)])
    return np.linalg.lstsq(a, rhs, rcond=None)[0][0]


def test_equals_unconstrained_closed_form_when_no_constraint_active(cfg):
    mpc, c = make_mpc(cfg, osqp_eps_abs=1e-10, osqp_eps_rel=1e-10, osqp_max_iter=20000)
    mpc.reset(u_prev=0.02)
    z_pred = mpc._z_pred.copy()
    deflection, ref = 3e-4, 3.2e-4  # a small request: the +-10 N m limit stays far
    y = mpc.output_of(deflection)
    z = z_pred + mpc.kalman_gain.ravel() * (y - float((mpc.C @ z_pred).item()))
    expected = mpc.u_prev + brute_force_first_move(mpc, c, z, ref * mpc.output_scale)
    sol = mpc.step(deflection, ref)
    assert sol.solved
    assert abs(expected) < c.plant.motor_torque_limit
    assert sol.u == pytest.approx(expected, rel=1e-6, abs=1e-9)


def test_fallback_is_counted_and_bounded(cfg):
    mpc, c = make_mpc(cfg, osqp_max_iter=1, osqp_eps_abs=1e-12, osqp_eps_rel=1e-12)
    sol = mpc.step(0.0, 2e-3)
    assert not sol.solved and mpc.fallbacks == 1
    assert abs(sol.u) <= c.plant.motor_torque_limit


def test_horizon_consistency_is_checked(cfg):
    with pytest.raises(ValueError):
        make_mpc(cfg, control_horizon=40)


# -- numeric robustness: every accepted value builds a working MPC -----------------
def test_state_noise_enters_at_the_input_so_any_realisation_gives_the_same_filter(cfg):
    """Q_x = sigma^2 B B^T: the predicted output's gain C K does not depend on the
    state coordinates (a noise on each canonical state did, and made the Riccati
    equation unsolvable for most values)."""
    from sea_control.mpc import _kalman_gain
    c = cfg.with_section("mpc", estimator_state_variance=1.0, output_unit="nm")
    mpc, _ = make_mpc(c)
    gain = _kalman_gain(mpc.A, mpc.B, mpc.C, c.mpc)
    rng = np.random.default_rng(3)
    t = np.eye(4)
    t[:3, :3] = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    ti = np.linalg.inv(t)
    other = _kalman_gain(ti @ mpc.A @ t, ti @ mpc.B, mpc.C @ t, c.mpc)
    assert np.all(np.isfinite(gain))
    assert (mpc.C @ t @ other).item() == pytest.approx((mpc.C @ gain).item(), rel=1e-6)
    # it did act: without state noise only the disturbance state is corrected
    without = make_mpc(cfg, output_unit="nm")[0].kalman_gain
    assert np.abs(gain[:3]).max() > 1e6 * np.abs(without[:3]).max()


@pytest.mark.parametrize("variance", [1e-6, 1e-2, 1.0, 31.6, 999.0])
@pytest.mark.parametrize("unit", ["rad", "nm"])
def test_any_state_noise_in_range_builds(cfg, variance, unit):
    mpc, _ = make_mpc(cfg, estimator_state_variance=variance, output_unit=unit)
    assert np.all(np.isfinite(mpc.kalman_gain))


def test_the_shipped_tuning_is_not_rescaled(cfg):
    assert make_mpc(cfg)[0].qp_scale == 1.0


def test_huge_weights_are_scaled_for_osqp_and_give_the_closed_form(cfg):
    stiff = cfg.with_section("plant", spring_stiffness=1e6)
    mpc, c = make_mpc(stiff, output_weight=1e6, input_weight=1e-3, output_unit="nm",
                      osqp_eps_abs=1e-10, osqp_eps_rel=1e-10, osqp_max_iter=20000)
    assert mpc.qp_scale > 2.0 ** 40 and math.log2(mpc.qp_scale).is_integer()
    mpc.reset(u_prev=0.02)
    z_pred = mpc._z_pred.copy()
    deflection, ref = 1e-7, 1.01e-7  # small: no constraint active
    y = mpc.output_of(deflection)
    z = z_pred + mpc.kalman_gain.ravel() * (y - float((mpc.C @ z_pred).item()))
    expected = mpc.u_prev + brute_force_first_move(mpc, c, z, ref * mpc.output_scale)
    sol = mpc.step(deflection, ref)
    assert abs(expected) < c.plant.motor_torque_limit
    assert sol.solved and sol.u == pytest.approx(expected, rel=1e-4, abs=1e-9)


def test_zero_input_weight_builds_and_moves(cfg):
    mpc, c = make_mpc(cfg, input_weight=0.0, prediction_horizon=200, control_horizon=200)
    sol = mpc.step(0.0, 1e-3)
    assert math.isfinite(sol.u) and sol.u != 0.0
    assert np.isfinite(mpc.unconstrained_first_move(np.ones(200)))


def test_a_failed_solve_never_lets_a_nan_out(cfg):
    mpc, c = make_mpc(cfg)
    mpc._solver.solve = lambda q, lo, hi: (math.nan, -1, 0)
    mpc._hess_inv_first_row = np.full_like(mpc._hess_inv_first_row, math.nan)
    sol = mpc.step(1e-4, 2e-3)
    assert not sol.solved and mpc.fallbacks == 1
    assert math.isfinite(sol.u) and math.isfinite(mpc.u_prev)
    assert np.all(np.isfinite(mpc._z_pred))
