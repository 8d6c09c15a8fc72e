"""A late command: hold its torque, or apply the move its MPC planned (safety.late_command).

The rule (``safety.late_command_torque``), the plan the MPC and the controller
hand out, and the plant node, the CAN driver and the starvation replay applying it.
"""
import dataclasses
import math
import os
import time

import numpy as np
import pytest

from sea_control.force_controller import ForceController
from sea_control.mpc import ModelPredictiveController
from sea_control.nominal_model import NominalPlant
from sea_control.params import ConfigError, load_stack_config
from sea_control.safety import MAX_PLANNED_PERIODS, late_command_torque, planned_periods
from sea_control.scenario import load_scenario_param
from sea_sim.bench.ros_graph import CUTS, params_variant
from sea_sim.bench.starvation import Starvation, run_starved


# -- the rule ----------------------------------------------------------------------------

def test_hold_keeps_the_torque_and_plan_takes_the_move_of_the_period():
    plan = (1.0, 2.0, 3.0)
    assert [late_command_torque(0.5, plan, m, "hold") for m in (1, 2, 5)] == [0.5] * 3
    assert [late_command_torque(0.5, plan, m, "plan") for m in (1, 2, 3, 4, 9)] == \
        [1.0, 2.0, 3.0, 3.0, 3.0]            # past its end: its last move, held
    assert late_command_torque(0.5, (), 2, "plan") == 0.5      # no plan (FF+PID): held
    assert late_command_torque(0.5, plan, 0, "plan") == 0.5    # not late


def test_a_command_carries_as_many_moves_as_the_watchdog_lets_a_late_one_act(cfg):
    dt = cfg.sample_time_s
    safety = cfg.with_section("safety", late_command="plan").safety
    assert planned_periods(safety, dt) == math.ceil(safety.command_timeout_s / dt - 1e-9)
    long = cfg.with_section("safety", late_command="plan", command_timeout_s=1.0).safety
    assert planned_periods(long, dt) == MAX_PLANNED_PERIODS
    hold = cfg.with_section("safety", late_command="hold").safety
    assert planned_periods(hold, dt) == 0


def test_the_bound_is_the_messages(cfg):
    pytest.importorskip("sea_msgs.msg", reason="needs the built workspace")
    from rclpy.serialization import serialize_message
    from sea_msgs.msg import MotorTorqueCommand
    serialize_message(MotorTorqueCommand(planned_motor_torque=[0.0] * MAX_PLANNED_PERIODS))
    with pytest.raises(Exception, match="serialize"):
        serialize_message(MotorTorqueCommand(
            planned_motor_torque=[0.0] * (MAX_PLANNED_PERIODS + 1)))


# -- the plan ----------------------------------------------------------------------------

def _mpc(cfg, **mpc):
    params = cfg.with_section("mpc", **mpc).mpc
    return ModelPredictiveController(NominalPlant.from_params(cfg.plant), params,
                                     cfg.sample_time_s, cfg.plant.spring_stiffness,
                                     cfg.plant.motor_torque_limit)


def test_the_plan_is_the_qps_own_moves(cfg):
    # unconstrained here (a small step): the moves are -H^-1 q, solved independently;
    # one move a period (the next test: three periods a move)
    mpc = _mpc(cfg, sample_time_s=cfg.sample_time_s)
    law = mpc.condensed_law()
    reference = 0.5 / cfg.plant.spring_stiffness
    for k in range(5):
        z = mpc._z_pred + mpc.kalman_gain.ravel() * (
            mpc.output_of(0.0) - float((mpc.C @ mpc._z_pred).item()))
        q = mpc.linear_cost(z, reference * mpc.output_scale)
        u_prev = mpc.u_prev
        moves = -law["hessian_inverse"] @ q
        sol = mpc.step(0.0, reference)
        expected = u_prev + np.cumsum(moves)
        assert sol.u == pytest.approx(expected[0], rel=1e-4, abs=1e-9)
        plan = mpc.planned_inputs()
        assert plan.shape == (mpc.moves - 1,)
        np.testing.assert_allclose(plan, expected[1:], rtol=1e-4, atol=1e-9)


def test_at_three_periods_a_sample_the_plan_holds_each_move_and_shifts(cfg):
    mpc = _mpc(cfg, sample_time_s=3 * cfg.sample_time_s)
    reference = 0.5 / cfg.plant.spring_stiffness
    mpc.step(0.0, reference)
    first = mpc.planned_inputs().copy()
    assert first.shape == (3 * mpc.moves - 1,)
    assert first[0] == first[1] == mpc.u_prev            # this move, two more periods
    assert first[2] == first[3] == first[4] != first[1]  # the next move, three periods
    mpc.step(0.0, reference)                             # between solves: held
    np.testing.assert_array_equal(mpc.planned_inputs(), first[1:])


def test_another_law_driving_clears_the_plan(cfg):
    mpc = _mpc(cfg)
    assert mpc.planned_inputs().size == 0               # before the first solve
    mpc.step(0.0, 0.001)
    assert mpc.planned_inputs().size > 0
    mpc.track(0.0, 0.2)
    assert mpc.planned_inputs().size == 0


def test_the_controller_plans_motor_torque_with_its_compensation(cfg):
    ctl = ForceController(cfg.with_section("safety", late_command="plan"), "mpc_dob")
    out = ctl.step(0.001, 0.0, disturbance_estimate=0.05)
    u_plan = ctl.mpc.planned_inputs()
    assert ctl.plan_periods == planned_periods(cfg.safety, cfg.sample_time_s) > 0
    assert len(u_plan) > ctl.plan_periods   # the command carries only what can act
    np.testing.assert_allclose(out.planned_motor_torque,
                               np.clip(u_plan[:ctl.plan_periods] - 0.05, -ctl.limit, ctl.limit))
    held = ForceController(cfg.with_section("safety", late_command="hold"), "mpc_dob")
    assert held.step(0.001, 0.0, disturbance_estimate=0.05).planned_motor_torque.size == 0
    assert out.motor_torque == pytest.approx(out.controller_output - 0.05)
    for mode in ("ff_pid", "ff_pid_dob", "pid"):
        assert ForceController(cfg, mode).step(0.001, 0.0).planned_motor_torque.size == 0


# -- the starvation replay ---------------------------------------------------------------

def test_an_unstarved_loop_never_uses_the_plan(cfg):
    plan = cfg.with_section("safety", late_command="plan")
    hold = cfg.with_section("safety", late_command="hold")
    s = Starvation(1.0, 1.0)
    scenario = load_scenario_param("1")
    assert run_starved(plan, scenario, "mpc", s, 0.6) == \
        run_starved(hold, scenario, "mpc", s, 0.6)


def test_a_starved_mpc_runs_on_its_plan(cfg):
    # the same starvation; held and planned late periods differ from the first gap on
    starved = Starvation(0.5, 5.0, onset_s=0.1)
    scenario = load_scenario_param("3")
    base = cfg.with_section("safety", min_fresh_share=0.0, stop_watchdog_trips=0,
                            late_command="hold")
    held = run_starved(base, scenario, "mpc", starved, 0.5)
    planned = run_starved(base.with_section("safety", late_command="plan"), scenario, "mpc",
                          starved, 0.5)
    assert planned.fresh_share == held.fresh_share
    assert planned.rms_error_nm != held.rms_error_nm


# -- the CAN driver ----------------------------------------------------------------------

@pytest.fixture
def driver_rig(cfg):
    pytest.importorskip("can")
    from sea_sim.sim.can_lockstep import virtual_pair
    made = []

    def make(late_command):
        safety = cfg.with_section("safety", late_command=late_command,
                                  command_timeout_s=1.0, stop_watchdog_trips=0)
        driver, module, clock = virtual_pair(safety)
        module.boot()
        made.append((driver, module))
        return driver, module, clock
    yield make
    for driver, module in made:
        driver.close()
        module.bus.shutdown()


@pytest.mark.parametrize("late_command", ["hold", "plan"])
def test_the_driver_applies_the_plan_while_no_command_comes(driver_rig, cfg, late_command):
    driver, module, clock = driver_rig(late_command)
    records = driver.poll(0.0)
    assert driver.command(records[-1].seq, 0.1, planned=[0.2, 0.3, 11.0])
    applied = []
    for k in range(1, 6):
        clock.t = k * cfg.sample_time_s
        driver.tick()
        module.process_pending()
        driver.poll(0.0)
        applied.append(module.plant.applied_torque)
    limit = driver.params.torque_limit_nm        # a planned move is clipped too
    expected = [0.1, 0.2, 0.3, limit, limit] if late_command == "plan" else [0.1] * 5
    assert applied == pytest.approx(expected, abs=2 * driver._torque_lsb)


def test_the_driver_refuses_a_non_finite_plan(driver_rig):
    driver, _, _ = driver_rig("plan")
    seq = driver.poll(0.0)[-1].seq
    assert not driver.command(seq, 0.1, planned=[0.2, math.nan])
    assert driver.guard.counts["nonfinite_commands"] == 1 and not driver.armed


# -- the plant node ----------------------------------------------------------------------

@pytest.mark.ros
@pytest.mark.skipif(not os.environ.get("SEA_ENV"), reason="ROS env not sourced")
@pytest.mark.parametrize("late_command", ["hold", "plan"])
def test_the_plant_node_applies_the_plan_while_no_command_comes(domain, late_command):
    import rclpy
    from rclpy.parameter import Parameter
    from sea_msgs.msg import MotorTorqueCommand
    from sea_sim.sim.nodes.plant_node import PlantNode

    rclpy.init(args=["--ros-args"], domain_id=domain)
    try:
        # a 1 s watchdog: wall time cannot expire it between these hand-made ticks
        plant = PlantNode(parameter_overrides=[
            Parameter("clock_mode", value="realtime"), Parameter("scenario", value="4"),
            Parameter("expected_subscribers", value=0), Parameter("duration_s", value=0.01),
            Parameter("safety.command_timeout_s", value=1.0),
            Parameter("safety.stop_watchdog_trips", value=0),
            Parameter("safety.late_command", value=late_command)])
        try:
            deadline = time.monotonic() + 10
            while not plant.started and time.monotonic() < deadline:
                rclpy.spin_once(plant, timeout_sec=0.01)
            assert plant.started

            def command(seq, torque, plan=()):
                plant._on_command(MotorTorqueCommand(
                    seq=seq, run_id=plant.run_id, controller_id="/c#1", motor_torque=torque,
                    planned_motor_torque=list(plan),
                    solver_status=MotorTorqueCommand.SOLVER_OK))
            command(0, 0.0)                                  # arms
            assert plant.armed
            plant.next_deadline()
            plant._t0 -= 1.0                                 # every tick due now
            plant.on_deadline()                              # tick 0: state 0
            command(0, 0.1, plan=(0.2, 0.3))
            for _ in range(4):
                plant.on_deadline()
            expected = [0.1, 0.2, 0.3, 0.3] if late_command == "plan" else [0.1] * 4
            assert plant.trajectory[2, :4].tolist() == expected
            command(4, 0.5, plan=(math.inf,))                # never reaches the motor
            assert plant.guard.counts["nonfinite_commands"] == 1
        finally:
            plant.destroy_node()
    finally:
        rclpy.try_shutdown()


# -- the bench's cuts ----------------------------------------------------------------------

def test_the_bench_cuts_run_the_stack_file_with_only_the_policy_changed(cfg):
    for cut, policy in (("late_hold", "hold"), ("late_plan", "plan"),
                        ("late_plan_busy2", "plan")):
        flags = CUTS[cut][0]()
        assert flags[0] == "--params-file"
        variant = load_stack_config(flags[1])
        assert variant.safety.late_command == policy
        same = variant.with_section("safety", late_command=cfg.safety.late_command)
        assert dataclasses.replace(same, source=cfg.source) == cfg
    with pytest.raises(ConfigError, match="late_command"):
        params_variant(late_command="extrapolate")
