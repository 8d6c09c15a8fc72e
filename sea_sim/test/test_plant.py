"""The simulated SEA against eq. (5), computed independently from P_m and P_l."""
import numpy as np
import pytest
import scipy.signal as signal

from sea_control.nominal_model import NominalPlant
from sea_control.scenario import Signal
from sea_sim.sim.plant import SeaPlant, continuous_model


def eq5_responses(p, w):
    """theta_d per unit tau_m, D_l and D_s at s = jw, straight from eq. (1)-(5)."""
    s = 1j * w
    pm = 1.0 / (p.motor_inertia * s**2 + p.motor_damping * s)
    pl = 1.0 / (p.link_inertia * s**2 + p.link_damping * s)
    n, k = p.gear_ratio, p.spring_stiffness
    den = 1.0 + k * pl + k * pm / n**2
    return pm / n / den, -pl / den, -(pm / n**2 + pl) / den


def test_state_space_matches_eq5(cfg):
    a, b = continuous_model(cfg.plant)
    n = cfg.plant.gear_ratio
    c = np.array([1.0 / n, 0.0, -1.0, 0.0])
    w = np.logspace(-1, 4, 60)
    tau, d_l, d_s = eq5_responses(cfg.plant, w)
    ours = np.array([c @ np.linalg.solve(1j * wi * np.eye(4) - a, b) for wi in w])
    # our input columns: tau_m, D_s, D_l
    np.testing.assert_allclose(ours[:, 0], tau, rtol=1e-9)
    np.testing.assert_allclose(ours[:, 1], d_s, rtol=1e-9)
    np.testing.assert_allclose(ours[:, 2], d_l, rtol=1e-9)


def test_nominal_model_is_eq3(cfg):
    nominal = NominalPlant.from_params(cfg.plant)
    w = np.logspace(-1, 4, 40)
    np.testing.assert_allclose(nominal.frequency_response(w), eq5_responses(cfg.plant, w)[0],
                               rtol=1e-9)
    assert nominal.relative_degree == 2
    # the resonance and the real pole quoted in the notes
    poles = sorted(nominal.poles(), key=lambda z: abs(z.imag))
    assert poles[0].real == pytest.approx(-4.27, abs=0.01)
    assert abs(poles[1]) / (2 * np.pi) == pytest.approx(65.6, abs=0.1)


def test_integrated_step_response_matches_transfer_function(cfg):
    """Held motor torque, no gravity: the ZOH-integrated plant equals the exact
    continuous response of P_n at every sample."""
    dt = cfg.sample_time_s
    plant = SeaPlant(cfg.plant, dt, gravity_on=False, simulator=cfg.simulator)
    n = 500
    ours = []
    for _ in range(n):
        ours.append(plant.deflection)
        plant.step(0.05)
    t = np.arange(n) * dt
    _, expected, _ = signal.lsim((NominalPlant.from_params(cfg.plant).num,
                                  NominalPlant.from_params(cfg.plant).den), 0.05 * np.ones(n), t)
    np.testing.assert_allclose(ours, expected, atol=1e-9 * np.max(np.abs(expected)))


def test_gravity_restores_a_displaced_link(cfg):
    plant = SeaPlant(cfg.plant, cfg.sample_time_s, gravity_on=True, simulator=cfg.simulator)
    plant.x[:] = [cfg.plant.gear_ratio * 0.5, 0.0, 0.5, 0.0]  # link at 0.5 rad, spring relaxed
    for _ in range(200):
        plant.step(0.0)
    assert plant.x[2] < 0.5  # it swings back towards theta_l = 0


def test_torque_is_saturated_and_nan_refused(cfg):
    plant = SeaPlant(cfg.plant, cfg.sample_time_s, simulator=cfg.simulator)
    plant.step(1e3)
    assert plant.applied_torque == cfg.plant.motor_torque_limit
    with pytest.raises(ValueError, match="non-finite"):
        plant.step(float("nan"))


@pytest.mark.parametrize("signal_", [
    Signal("step", amplitude_nm=2.5, start_s=0.0123456),
    Signal("square", amplitude_nm=1.5, period_s=0.0104),
    Signal("square", amplitude_nm=1.5, period_s=0.0012),   # two edges within some periods
    Signal("sine", amplitude_nm=0.7, frequency_hz=40.0),
    Signal("none")], ids=lambda s: s.shape)
def test_a_signal_read_once_per_period_steps_the_plant_as_read_every_substep(cfg, signal_):
    """A disturbance held over a period is read once (Signal.value_if_constant); the
    plant must step exactly as when every substep reads it (a plain callable)."""
    once, every = (SeaPlant(cfg.plant, cfg.sample_time_s, simulator=cfg.simulator)
                   for _ in range(2))
    assert once.substeps > 1
    for k in range(60):
        torque = 0.3 * np.sin(0.2 * k)
        once.step(torque, signal_, signal_)
        every.step(torque, lambda t: signal_(t), lambda t: signal_(t))
        assert np.array_equal(once.x, every.x), k
