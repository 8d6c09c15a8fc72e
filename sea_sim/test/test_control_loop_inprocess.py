"""sea_control.control_loop fed a scenario sample by sample in lockstep, with plain
numbers: its motor torques equal the in-process run's (sea_sim.sim.inprocess.simulate)."""
import dataclasses

import numpy as np
import pytest

from sea_control.control_loop import ControlLoop
from sea_control.dob import DisturbanceObserver
from sea_control.nominal_model import NominalPlant
from sea_sim.sim.inprocess import build_plant, simulate


@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob", "mpc"])
def test_lockstep_sample_by_sample_equals_the_inprocess_run(cfg, scenario, mode):
    sc = dataclasses.replace(scenario("1"), duration_s=0.3)
    dt, K = cfg.sample_time_s, cfg.plant.spring_stiffness
    plant = build_plant(cfg, sc)
    dob = DisturbanceObserver.from_params(NominalPlant.from_params(cfg.plant), cfg.dob, dt)
    loop = ControlLoop(cfg, mode, "lockstep")
    loop.activate()                    # as the node does: from zero torque
    torques = []
    for k in range(sc.steps(dt)):
        y, applied = plant.deflection, plant.applied_torque
        d_hat = dob.step(y, applied)
        cmd = loop.step(reference_rad=sc.reference(k * dt) / K, reference_seq=k,
                        disturbance_estimate_nm=d_hat, estimate_seq=k,
                        seq=k, deflection_rad=y, applied_torque_prev_nm=applied,
                        answered_command_seq=k - 1)
        torques.append(cmd.motor_torque)
        plant.step(cmd.motor_torque, sc.spring_disturbance, sc.link_disturbance)
    ref = simulate(cfg, sc, mode)
    assert np.count_nonzero(ref.motor_torque) > 100
    np.testing.assert_array_equal(np.array(torques), ref.motor_torque)
    assert loop.stats.totals.get("degraded_switch", 0) == 0
