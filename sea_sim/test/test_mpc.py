"""MPC: constraints, offset-free tracking under mismatch, and the closed form."""
import math

import numpy as np
import pytest

from sea_control.force_controller import ForceController
from sea_control.mpc import ModelPredictiveController
from sea_control.nominal_model import NominalPlant
from sea_sim.sim.plant import SeaPlant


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


# -- the exact fallback: a box-constrained solve checked against scipy's BVLS ------
def scipy_constrained_moves(mpc, c, z, ref_out):
    """Independent constrained optimum: the prediction simulated move by move (as
    ``brute_force_first_move``), the limits put on the absolute moves U = u_prev +
    cumsum(dU), and the least-squares problem in U solved by scipy's bounded-variable
    least squares."""
    from scipy.optimize import lsq_linear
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
    diff = np.eye(m) - np.eye(m, k=-1)          # dU = diff (U - u_prev e_0 ...)
    offset = np.zeros(m)
    offset[0] = mpc.u_prev                      # dU = diff U - offset
    weigh = np.eye(m) if c.mpc.input_weight_on == "u" else diff
    shift = np.zeros(m) if c.mpc.input_weight_on == "u" else offset
    a = np.vstack([np.sqrt(we) * g @ diff, np.sqrt(wu) * weigh])
    rhs = np.concatenate([np.sqrt(we) * (ref_out - free + g @ offset), np.sqrt(wu) * shift])
    lim = c.plant.motor_torque_limit
    res = lsq_linear(a, rhs, bounds=(-lim, lim), method="bvls", tol=1e-15, max_iter=1000)
    return np.diff(res.x, prepend=mpc.u_prev)


def random_states(mpc, c, rng, count):
    """States from which the limits bind: random estimator states, last inputs and
    references of up to twice what the motor can hold."""
    k = c.plant.spring_stiffness
    limit = c.plant.motor_torque_limit
    for _ in range(count):
        u_prev = rng.uniform(-limit, limit)
        mpc.reset(u_prev=u_prev)
        z = mpc._z_pred.copy()
        z[:-1] *= rng.uniform(-3.0, 3.0)
        z[-1] = rng.normal(scale=5.0 / k) * mpc.output_scale
        ref = rng.uniform(-2.0, 2.0) * limit * c.plant.gear_ratio / k * mpc.output_scale
        yield z, ref


@pytest.mark.parametrize("changes", [{}, {"input_weight_on": "u"},
                                     {"output_unit": "nm", "squared_weights": False}])
def test_constrained_moves_equal_an_independent_solve(cfg, changes):
    mpc, c = make_mpc(cfg, **changes)
    rng = np.random.default_rng(12)
    bound_somewhere = worst_iterations = 0
    for z, ref in random_states(mpc, c, rng, 300):
        moves, iterations, ok = mpc.constrained_moves(mpc.linear_cost(z, ref))
        assert ok and iterations <= mpc.box_iteration_budget
        expected = scipy_constrained_moves(mpc, c, z, ref)
        u = mpc.u_prev + np.cumsum(moves)
        assert np.all(np.abs(u) <= c.plant.motor_torque_limit * (1 + 1e-12))
        assert moves == pytest.approx(expected, abs=1e-7 * c.plant.motor_torque_limit)
        bound_somewhere += np.any(np.isclose(np.abs(u), c.plant.motor_torque_limit))
        worst_iterations = max(worst_iterations, iterations)
    assert bound_somewhere > 100  # the states did exercise the limits
    assert worst_iterations > 1


def test_the_fallback_is_the_constrained_optimum_when_only_a_later_move_binds(cfg):
    """OSQP capped at one iteration: the move sent is the constrained optimum. Here
    the first move is inside the limits, a later one is not, so the clipped
    unconstrained first move would differ from it."""
    mpc, c = make_mpc(cfg, osqp_max_iter=1, osqp_eps_abs=1e-12, osqp_eps_rel=1e-12)
    limit = c.plant.motor_torque_limit
    rng = np.random.default_rng(5)
    found = 0
    for z, ref in random_states(mpc, c, rng, 400):
        q = mpc.linear_cost(z, ref)
        plan = -np.linalg.solve(mpc.hessian, q)
        u_plan = mpc.u_prev + np.cumsum(plan)
        if abs(u_plan[0]) >= limit or np.all(np.abs(u_plan) <= limit):
            continue
        expected = mpc.u_prev + scipy_constrained_moves(mpc, c, z, ref)[0]
        clipped = min(max(u_plan[0], -limit), limit)
        if abs(expected - clipped) < 1e-3:
            continue
        mpc._z_pred = z.copy()  # measured output = prediction: no innovation
        y = float((mpc.C @ z).item()) / mpc.output_scale
        before = mpc.fallbacks
        sol = mpc.step(y, ref / mpc.output_scale)
        assert not sol.solved and mpc.fallbacks == before + 1
        assert sol.u == pytest.approx(expected, abs=1e-7 * limit)
        found += 1
        if found == 3:
            break
    assert found >= 1  # such a state was met (the seed gives one in ~400)


def test_box_qp_with_a_singular_hessian_and_bad_input():
    from sea_control.mpc import solve_box_qp
    h = np.array([[1.0, 1.0], [1.0, 1.0]])  # singular: a line of minimisers
    x, _, ok = solve_box_qp(h, np.array([-4.0, -4.0]), -1.0, 1.0, 20)
    assert ok and x == pytest.approx([1.0, 1.0])
    x, _, ok = solve_box_qp(np.eye(2), np.array([math.nan, 0.0]), -1.0, 1.0, 20)
    assert not ok and np.all(np.isfinite(x))


# -- the MPC's own sample time ------------------------------------------------------
def test_mpc_at_n_periods_holds_its_move_and_models_the_slower_rate(cfg):
    """At mpc.sample_time_s = 3 control periods the move changes only every third
    period, the prediction model is P_n discretised at 3 ms, and between solves the
    estimator's one-period predictions add up to the 3 ms model's one."""
    dt = cfg.sample_time_s
    mpc, c = make_mpc(cfg, sample_time_s=3 * dt)
    assert mpc.periods_per_sample == 3 and mpc.sample_time == pytest.approx(3 * dt)
    a3, b3, _, _ = NominalPlant.from_params(c.plant).discrete_state_space(3 * dt)
    assert mpc.A[:3, :3] == pytest.approx(a3, rel=1e-12, abs=1e-14)
    a1 = mpc.A_period[:3, :3]
    assert np.linalg.matrix_power(a1, 3) == pytest.approx(a3, rel=1e-9, abs=1e-12)
    plant = SeaPlant(c.plant, dt, gravity_on=False, simulator=c.simulator)
    moves, flags = [], []
    for k in range(60):
        sol = mpc.step(plant.deflection, 2.0 / c.plant.spring_stiffness)
        if sol.new_move:
            z_after_solve = mpc._z_pred.copy()  # one period ahead of the solve
            u_solve = sol.u
        elif k % 3 == 2:  # the last held period: 3 periods ahead of the solve
            z0 = np.linalg.solve(mpc.A_period, z_after_solve - mpc.B_period.ravel() * u_solve)
            three = mpc.A @ z0 + mpc.B.ravel() * u_solve
            assert mpc._z_pred == pytest.approx(three, rel=1e-9, abs=1e-15)
        moves.append(sol.u)
        flags.append(sol.new_move)
        plant.step(sol.u)
    assert flags == [k % 3 == 0 for k in range(60)]
    moves = np.array(moves).reshape(-1, 3)
    assert np.all(moves == moves[:, :1])
    assert len(np.unique(moves[:, 0])) > 10


def test_mpc_at_its_own_rate_tracks_offset_free(cfg):
    dt = cfg.sample_time_s
    slow = cfg.with_section("mpc", sample_time_s=2 * dt)
    plant = SeaPlant.with_variation(slow.plant, dt, 1.5, 0.75, gravity_on=False,
                                    simulator=slow.simulator)
    ctrl = ForceController(slow, "mpc")
    for k in range(4000):
        out = ctrl.step(6.0 / slow.plant.spring_stiffness, plant.deflection)
        plant.step(out.motor_torque, 0.5 if k > 500 else 0.0, 0.5 if k > 800 else 0.0)
    assert plant.state().spring_torque == pytest.approx(6.0, abs=1e-3)


def test_a_switch_to_the_mpc_solves_at_once(cfg):
    """An idle MPC tracks at its own rate; taking over between its samples it solves
    at the first period, not at its next sample instant."""
    dt = cfg.sample_time_s
    slow = cfg.with_section("mpc", sample_time_s=4 * dt)
    ctrl = ForceController(slow, "ff_pid")
    for k in range(6):
        ctrl.step(1e-4, 0.0)
    ctrl.set_mode("mpc", 1e-4, 0.0)
    ctrl.step(1e-4, 0.0)
    assert ctrl.mpc._countdown == 3  # it solved at this period


@pytest.mark.parametrize("value", [0.0015, 0.0005])
def test_an_mpc_sample_time_off_the_period_grid_is_refused(cfg, value):
    from sea_control.params import ConfigError
    with pytest.raises(ConfigError, match=r"mpc\.sample_time_s"):
        cfg.with_section("mpc", sample_time_s=value)
