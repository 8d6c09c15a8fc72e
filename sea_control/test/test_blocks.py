"""Each small block against values computed by hand (as ros2_controllers tests its
PID): the Tustin discretisation, the nominal plant, the feedforward, the PID, the
loop statistics and the Table III score, down to the last digits a wrong constant
would move (a score scaled by 1.00005 fails here)."""
from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pytest

from sea_control.discrete_filter import DiscreteFilter, tustin
from sea_control.ff_pid import Feedforward, PidController
from sea_control.filters import butterworth2, critically_damped2
from sea_control.loop_stats import LoopStats
from sea_control.nominal_model import NominalPlant
from sea_control.scoring import RunResult, rms_tracking_error

DT = 1e-3


# ------------------------------------------------------------------ Tustin
def test_tustin_of_a_first_order_lag_by_hand():
    """1/(tau s + 1), s = 2/T (z-1)/(z+1):  b = T/(2 tau + T) [1, 1],
    a = [1, (T - 2 tau)/(2 tau + T)]."""
    tau = 0.01
    f = tustin([1.0], [tau, 1.0], DT)
    b0 = DT / (2 * tau + DT)
    a1 = (DT - 2 * tau) / (2 * tau + DT)
    assert f.b == pytest.approx([b0, b0], rel=1e-12)
    assert f.a == pytest.approx([1.0, a1], rel=1e-12)
    # unit step: y0 = b0, y1 = 2 b0 - a1 y0, y2 = 2 b0 - a1 y1
    y = [f.step(1.0) for _ in range(3)]
    y0 = b0
    y1 = 2 * b0 - a1 * y0
    y2 = 2 * b0 - a1 * y1
    assert y == pytest.approx([y0, y1, y2], rel=1e-12)
    assert f.dc_gain == pytest.approx(1.0, rel=1e-12)
    assert f.feedthrough == pytest.approx(b0, rel=1e-12)


def test_peek_is_the_next_output_less_the_feedthrough():
    f = tustin([1.0, 3.0], [1.0, 5.0, 6.0], DT)
    for x in (0.3, -1.0, 2.0):
        f.step(x)
    expected_next = DiscreteFilter(f.b, f.a, DT)
    expected_next._z = list(f._z)
    assert f.peek() + f.feedthrough * 0.7 == pytest.approx(expected_next.step(0.7), rel=1e-12)


def test_reset_to_a_steady_input_holds_the_dc_output():
    f = tustin([2.0], [0.05, 1.0], DT)   # DC gain 2
    f.reset(steady_input=1.5)
    assert [f.step(1.5) for _ in range(5)] == pytest.approx([3.0] * 5, rel=1e-12)


def test_every_reset_holds_its_own_input_and_zero_is_at_rest():
    """reset scales the steady state of a unit input it computed once: each later
    reset, to any input, still holds its DC output, and 0 leaves the state at rest."""
    f = tustin([4.0, 1.0], [1e-6, 3e-4, 0.03, 1.0], DT)   # third order, DC gain 1
    for u in (1.5, -0.4, 2e-3, 0.0):
        f.reset(steady_input=u)
        assert [f.step(u) for _ in range(5)] == pytest.approx([u * f.dc_gain] * 5,
                                                              rel=1e-12, abs=1e-15)
    assert f._z == [0.0] * f.order


@pytest.mark.parametrize("num, den, dt", [([1.0, 0.0, 0.0], [1.0, 1.0], DT),
                                          ([1.0], [1.0, 1.0], 0.0),
                                          ([1.0], [1.0, 1.0], math.nan)])
def test_tustin_refuses_what_it_cannot_realise(num, den, dt):
    with pytest.raises(ValueError):
        tustin(num, den, dt)


# ------------------------------------------------------------------ nominal plant
def test_nominal_plant_at_dc_and_at_high_frequency(cfg):
    p = cfg.plant
    plant = NominalPlant.from_params(p)
    n, k = p.gear_ratio, p.spring_stiffness
    # s = 0: P_n = (B_l/N) / (K B_m + K B_l/N^2)
    dc = (p.link_damping / n) / (k * p.motor_damping + k * p.link_damping / n**2)
    assert np.polyval(plant.num, 0) / np.polyval(plant.den, 0) == pytest.approx(dc, rel=1e-12)
    # s -> inf: P_n -> (J_l s / N) / (J_m J_l s^3) = 1 / (N J_m s^2)
    s = 1j * 1e6
    ratio = np.polyval(plant.num, s) / np.polyval(plant.den, s) * (n * p.motor_inertia * s**2)
    assert abs(ratio - 1.0) < 1e-3


# ------------------------------------------------------------------ filters, feedforward
@pytest.mark.parametrize("design, zeta", [(butterworth2, math.sqrt(0.5)), (critically_damped2, 1.0)])
def test_second_order_low_passes_by_hand(design, zeta):
    num, den = design(40.0)
    wc = 2 * math.pi * 40.0
    assert list(num) == pytest.approx([wc * wc], rel=1e-12)
    assert list(den) == pytest.approx([1.0, 2 * zeta * wc, wc * wc], rel=1e-12)


def test_feedforward_inverts_the_nominal_plant_through_q2():
    """P_n = 1/(s + 1) (a stand-in with one pole), Q2 critically damped at 5 Hz:
    u_ff(jw)/theta(jw) = (jw + 1) wc^2 / (jw + wc)^2; Tustin is exact up to the
    frequency warping, 1e-5 at 1 rad/s with T = 1 ms."""
    nominal = NominalPlant(num=np.array([1.0]), den=np.array([1.0, 1.0]))
    ff = Feedforward(nominal, "critically_damped", 5.0, DT)
    wc = 2 * math.pi * 5.0
    w = 1.0
    expected = (1j * w + 1) * wc**2 / (1j * w + wc) ** 2
    z = np.exp(1j * w * DT)
    got = np.polyval(ff.filter.b, z) / np.polyval(ff.filter.a, z)
    assert abs(got - expected) / abs(expected) < 1e-5
    assert ff.filter.dc_gain == pytest.approx(1.0, rel=1e-9)


# ------------------------------------------------------------------ PID
def _pid(cfg, **gains):
    return PidController(dataclasses.replace(cfg.ff_pid, **gains), DT, torque_limit=10.0)


def test_pi_sequence_by_hand(cfg):
    """Trapezoidal integral: I_k = I_(k-1) + K_i T (e_k + e_(k-1)) / 2."""
    kp, ki = 50.0, 2000.0
    pid = _pid(cfg, kp=kp, ki=ki, kd=0.0)
    errors = [0.01, 0.02, -0.005]
    integral, e_prev, expected = 0.0, 0.0, []
    for e in errors:
        integral += ki * DT * (e + e_prev) / 2
        e_prev = e
        expected.append(kp * e + integral)
    assert [pid.step(e)[0] for e in errors] == pytest.approx(expected, rel=1e-12)


def test_derivative_first_sample_by_hand(cfg):
    """K_d s/(T_f s + 1), Tustin: first output for a step e is 2 K_d e / (2 T_f + T)."""
    kd, f_hz = 0.5, 200.0
    pid = _pid(cfg, kp=0.0, ki=0.0, kd=kd, derivative_filter_hz=f_hz)
    tf = 1 / (2 * math.pi * f_hz)
    assert pid.step(0.01)[0] == pytest.approx(2 * kd * 0.01 / (2 * tf + DT), rel=1e-12)


def test_pid_integrator_holds_while_the_output_is_at_its_limit(cfg):
    pid = _pid(cfg, kp=2000.0, ki=1000.0, kd=0.0)
    out, applied = pid.step(0.01)            # kp e = 20 N m > 10 N m limit
    assert applied == pytest.approx(10.0)
    assert pid.integral == 0.0               # winding out: the integral held
    pid.step(-0.001)                         # back inside: it integrates again
    assert pid.integral == pytest.approx(1000.0 * DT * (-0.001 + 0.01) / 2, rel=1e-12)


# ------------------------------------------------------------------ loop statistics
def test_loop_stats_by_hand():
    times = iter([0.0,            # reset_window's start
                  0.0, 0.0002,    # tick, done
                  0.001, 0.0013,  # period 1.0 ms, busy 0.3 ms
                  0.0025, 0.0026,  # period 1.5 ms, busy 0.1 ms
                  0.004])          # summary
    stats = LoopStats(clock=lambda: next(times))
    for _ in range(3):
        stats.tick()
        stats.done()
    stats.count("late")
    stats.count("late", 2)
    s = stats.summary()
    assert s["rate_hz"] == pytest.approx(3 / 0.004)
    assert s["period_mean_us"] == pytest.approx(1250.0)
    assert s["period_jitter_us"] == pytest.approx(250.0)   # periods 1000, 1500 us
    assert s["period_max_us"] == pytest.approx(1500.0)
    assert s["callback_mean_us"] == pytest.approx(200.0)
    assert s["callback_max_us"] == pytest.approx(300.0)
    assert stats.window == {"late": 3} and stats.totals == {"late": 3}


# ------------------------------------------------------------------ the score
def test_rms_tracking_error_by_hand():
    assert rms_tracking_error([1.0, 2.0, 3.0], [1.0, 2.0, 5.0]) == \
        pytest.approx(math.sqrt(4.0 / 3.0), rel=1e-14)
    with pytest.raises(ValueError):
        rms_tracking_error([1.0, 2.0], [1.0])
    with pytest.raises(ValueError):
        rms_tracking_error([], [])


def test_run_result_rms_is_the_table_iii_metric():
    ref = np.array([0.0, 1.0, 1.0, -2.0])
    meas = np.array([0.5, 1.0, 0.0, -2.0])
    run = RunResult("1", "mpc", np.arange(4) * DT, ref, meas, *(np.zeros(4),) * 3)
    assert run.rms_error == pytest.approx(math.sqrt((0.25 + 0 + 1 + 0) / 4), rel=1e-14)


@pytest.mark.skipif(not os.environ.get("SEA_ENV"), reason="needs sea_msgs (scripts/run.sh)")
def test_score_of_a_recording_by_hand(tmp_path):
    """Five states and references written to an MCAP, one state invalid, one
    reference resent: the score is the RMS over the four valid, matched samples."""
    from sea_msgs.msg import ActuatorState, ForceReference

    from sea_control.recording.score import score_recording
    from sea_control.recording.writer import McapWriter

    state_torque = [0.0, 1.0, 2.0, 3.0, 4.0]
    reference_torque = [0.0, 1.5, 2.0, 2.0, 4.25]
    path = tmp_path / "hand.mcap"
    w = McapWriter(path, run_metadata={"scenario": "1", "mode": "mpc_dob"})
    w.add_topic("/state", "sea_msgs/msg/ActuatorState")
    w.add_topic("/reference", "sea_msgs/msg/ForceReference")
    for k, (tau_s, tau_r) in enumerate(zip(state_torque, reference_torque)):
        state = ActuatorState(seq=k, spring_torque=tau_s, valid=(k != 3))
        reference = ForceReference(seq=k, spring_torque=tau_r)
        w.write_message("/state", state, log_time_ns=k * 1_000_000)
        w.write_message("/reference", reference, log_time_ns=k * 1_000_000)
        if k == 1:   # a resend with another value: the first one counts
            w.write_message("/reference", ForceReference(seq=1, spring_torque=9.0),
                            log_time_ns=k * 1_000_000 + 1)
    w.close()
    (score,) = score_recording(path, warn=False)
    errors = [0.0, -0.5, 0.0, -0.25]           # k = 0, 1, 2, 4
    assert score.rms_nm == pytest.approx(math.sqrt(sum(e * e for e in errors) / 4), rel=1e-14)
    assert (score.matched, score.invalid_states, score.duplicates) == (4, 1, 1)
    assert (score.scenario, score.mode) == ("1", "mpc_dob")
