"""The deflection check (sea_control.deflection_check, the shipped config's values)
on the closed loop: every Table III scenario (disturbances on the link and in the
spring, gravity, the link moving, J_l and B_l varied) never trips it with a correct
sensor, also with the stress plants' deflection noise; a wrong sensor that the
controller itself reads (an offset, a scale error) is found within its window."""
from __future__ import annotations

import math

import pytest

from sea_control.deflection_check import DeflectionCheck
from sea_control.params import load_stack_config
from sea_control.scenario import list_scenarios, load_scenario_param
from sea_sim.analysis.perturbed import PerturbedPort
from sea_sim.paper.stress import load_stress_config
from sea_sim.sim.inprocess import run_closed_loop

CFG = load_stack_config()
DT, K = CFG.sample_time_s, CFG.plant.spring_stiffness
WINDOW = round(CFG.safety.deflection_check_window_s / DT)
MODES = ("mpc_dob", "ff_pid_dob", "mpc")


def noisy():
    """The stress plants' noisy sensor (config/stress_plants.yaml, deflection_noise)."""
    sc = load_stress_config()
    return sc.perturbation(dict(sc.plants)["deflection_noise"])


class CheckedPort(PerturbedPort):
    """The plant behind the closed loop with its deflection sensor checked every
    sample as the guard checks it; the sensor reads ``scale`` theta_d + ``offset_rad``
    (+ the noise) from sample ``fault_from`` on, and the controller reads the same."""

    def __init__(self, scenario, perturbation, offset_rad=0.0, scale=1.0,
                 fault_from=math.inf):
        super().__init__(CFG, scenario, perturbation)
        self.check = DeflectionCheck.from_params(CFG.plant, CFG.safety, DT)
        self.offset_rad, self.scale, self.fault_from = offset_rad, scale, fault_from
        self.steps = scenario.steps(DT)
        self.found: int | None = None
        self.worst_nm = {"kinematic": 0.0, "motor side": 0.0}
        self._judge()

    def sample(self):
        return self._read(), self.plant.applied_torque

    def _read(self) -> float:
        d, _ = super().sample()   # the true deflection + the noise
        if self._k >= self.fault_from:
            d = self.scale * d + self.offset_rad
        return d

    def _judge(self) -> None:
        s = self.plant.state()
        why = self.check.update(self._k, self._read(), s.motor_velocity,
                                self.plant.applied_torque, s.motor_angle, s.link_angle)
        if why and self.found is None:
            self.found = self._k
        for name, r in (("kinematic", self.check.kinematic_nm),
                        ("motor side", self.check.motor_side_nm)):
            if r is not None:
                self.worst_nm[name] = max(self.worst_nm[name], abs(r))

    def apply(self, k, motor_torque):
        super().apply(k, motor_torque)
        if self._k < self.steps:   # the run's last state is never read
            self._judge()


def run(scenario: str, mode: str, perturbation=None, **fault) -> CheckedPort:
    from sea_sim.analysis.perturbed import Perturbation
    sc = load_scenario_param(scenario)
    port = CheckedPort(sc, perturbation or Perturbation(), **fault)
    res = run_closed_loop(CFG, sc, mode, port)
    assert not res.diverged and res.time_s.size == sc.steps(DT)
    return port


@pytest.mark.parametrize("i, scenario", list(enumerate(list_scenarios())))
def test_a_correct_sensor_never_trips_it_over_a_table_iii_scenario(i, scenario):
    port = run(scenario, MODES[i % len(MODES)])
    assert port.found is None, port.check.inconsistent
    # what is left: the spring-side disturbance D_s (the motor side reads it) and the
    # trapezoid's error, well inside the tolerances
    assert port.worst_nm["kinematic"] < 1e-6
    assert port.worst_nm["motor side"] < 0.75 * CFG.safety.deflection_motor_side_tolerance_nm


@pytest.mark.parametrize("scenario, mode", [("1", "mpc_dob"), ("4", "ff_pid_dob")])
def test_nor_does_a_noisy_one(scenario, mode):
    port = run(scenario, mode, noisy())
    assert port.found is None, port.check.inconsistent
    assert port.worst_nm["kinematic"] < 0.5 * CFG.safety.deflection_kinematic_tolerance_nm


@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob"])
def test_an_offset_the_controller_reads_is_found_within_the_window(mode):
    """An offset of 5 N m of spring torque from 2 s on (scenario 3, the link moving,
    noise): the controller tracks the wrong force, the check finds it."""
    k0, offset_nm = 2000, 5.0
    port = run("3", mode, noisy(), offset_rad=offset_nm / K, fault_from=k0)
    assert port.found is not None and k0 <= port.found < k0 + WINDOW


def test_a_scale_error_is_found_once_the_spring_is_loaded():
    """The sensor reading half the deflection from 2 s on (scenario 3: the sine
    reference passes zero at 2 s); the controller then drives the spring to twice
    the reference, and the check finds it within a few N m of load."""
    port = run("3", "mpc_dob", scale=0.5, fault_from=2000)
    assert port.found is not None and 2000 <= port.found < 2000 + 100


def test_over_the_dbc_path_the_driver_finds_an_offset_against_the_motor_side():
    """The simulated CAN module's deflection sensor 5 N m wrong from 1 s on (the
    DBC carries no motor angle: the motor side alone can tell): the driver's guard
    latches zero torque within the window, and the sample goes out faulted and
    invalid (the controller holds zero; the lockstep port stops there)."""
    import dataclasses

    from sea_control.can.records import StateStatus
    from sea_control.actuator_guard import Source
    from sea_sim.sim.can_lockstep import CanPort, virtual_pair

    sc = dataclasses.replace(load_scenario_param("3"), duration_s=1.5)
    driver, module, clock = virtual_pair(CFG, sc)
    true_state, k0 = module.plant.state, 1000

    def wrong_sensor():
        s = true_state()
        if module.plant.periods >= k0:
            d = s.deflection + 5.0 / K
            s = dataclasses.replace(s, deflection=d, spring_torque=K * d)
        return s

    module.plant.state = wrong_sensor
    try:
        with pytest.raises(RuntimeError, match="invalid sample"):
            run_closed_loop(CFG, sc, "mpc_dob", CanPort(driver, module, clock, DT))
        record = driver.last_record
        assert "deflection against the motor side" in driver.guard.fault
        assert record.status & StateStatus.FAULT and not record.valid
        assert k0 <= record.seq <= k0 + WINDOW
        assert driver.guard.period(clock(), record.seq).source is Source.FAULT
    finally:
        driver.close()
        module.bus.shutdown()
