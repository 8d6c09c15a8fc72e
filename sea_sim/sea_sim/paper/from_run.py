"""Record an in-process run (``sea_control.scoring.RunResult``) as an MCAP file.

The file holds exactly the messages the lockstep ROS nodes publish for that run
(``sea_sim.sim.nodes.plant_node``, ``sea_control.nodes.reference_node``, ``dob_node``,
``controller_node``), in the order they arrive at a recorder:

====  ==============================  ===========================================
k     ``reference``  ForceReference   seq k, tau_ref[k], tau_ref[k] / K
k     ``state``      ActuatorState    seq k, theta_d[k], K theta_d[k], motor and
                                      link angles and speeds, tau[k-1] applied,
                                      answered_command_seq k-1, frame ``sea``
k     ``disturbance_estimate``        seq k, d_hat[k], header of state k
k     ``command``    MotorTorqueCmd   seq k, tau[k], u_c[k], d_hat used, mode,
                                      saturated, solver status, header of state k
====  ==============================  ===========================================

All stamps and log times are the simulated time k T_s (what a lockstep run
publishes on /clock). RunResult keeps only the torques, so the plant is re-run
from the recorded motor torques to recover the angles and speeds: the plant is
deterministic, and the re-run's spring torque is checked to equal the run's.

This is how tests and benchmarks get recordings without starting nodes.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sea_control.force_controller import SolverStatus, check_mode
from sea_control.params import StackConfig
from sea_control.recording.run_info import run_metadata
from sea_control.recording.writer import McapWriter
from sea_control.scenario import Scenario, load_scenario, scenario_path
from sea_control.scoring import RunResult
from sea_control.topics import COMMAND, DISTURBANCE, REFERENCE, STATE, TOPIC_TYPES, control_qos
from sea_msgs.msg import ActuatorState, DisturbanceEstimate, ForceReference, MotorTorqueCommand
from sea_sim.sim.inprocess import build_plant

__all__ = ["record_run", "FRAME_ID"]

FRAME_ID = "sea"   # the plant node's default ``frame_id``


def _stamp(header, t_ns: int) -> None:
    header.stamp.sec = t_ns // 1_000_000_000
    header.stamp.nanosec = t_ns % 1_000_000_000


def _plant_states(result, cfg: StackConfig, scenario):
    """Plant states 0..n-1 of the run, re-created by replaying its motor torques."""
    plant = build_plant(cfg, scenario)
    states = []
    for tau in result.motor_torque:
        states.append(plant.state())
        plant.step(float(tau), scenario.spring_disturbance, scenario.link_disturbance)
    replayed = np.array([s.spring_torque for s in states])
    if not np.array_equal(replayed, result.spring_torque):
        worst = float(np.max(np.abs(replayed - result.spring_torque)))
        raise ValueError(f"re-running the plant of scenario {scenario.name} does not reproduce "
                         f"the run (max spring torque difference {worst:.3g} N m): wrong "
                         "scenario or parameters for this RunResult")
    return states


def record_run(result: RunResult, path, cfg: StackConfig, scenario: Scenario | None = None, *,
               parameters_file: Path | str | None = None, **writer_options) -> Path:
    """Write ``result`` to ``path`` as the nodes' messages; returns the path.

    Parameters
    ----------
    result : sea_control.scoring.RunResult
    path : str or Path
        The ``.mcap`` file to write.
    cfg : StackConfig
        The parameters of the run (its YAML file goes into ``sea_run``).
    scenario : sea_control.scenario.Scenario, optional
        The run's scenario; default: the Table III scenario named ``result.scenario``.
    parameters_file : path, optional
        The parameter file to embed; default ``cfg.source``.
    **writer_options
        Passed to :class:`McapWriter` (compression, chunk_size, chunk_period_s).
    """
    if scenario is None:
        scenario = load_scenario(scenario_path(result.scenario))
    spec = check_mode(result.mode)
    states = _plant_states(result, cfg, scenario)
    k_spring = cfg.plant.spring_stiffness
    limit = cfg.plant.motor_torque_limit
    dt_ns = int(round(cfg.sample_time_s * 1e9))
    solve_us = result.solve_time_us if len(result.solve_time_us) == len(result.time_s) else None
    status = int(SolverStatus.OK if spec.law == "mpc" else SolverStatus.NONE)
    meta = run_metadata(result.scenario, result.mode, parameters_file or cfg.source or None,
                        recorder="sea_sim.paper.from_run")
    qos = control_qos()
    path = Path(path)
    ref, state, est, cmd = ForceReference(), ActuatorState(), DisturbanceEstimate(), \
        MotorTorqueCommand()
    with McapWriter(path, run_metadata=meta, **writer_options) as w:
        for topic in (REFERENCE, STATE, DISTURBANCE, COMMAND):
            w.add_topic("/" + topic, TOPIC_TYPES[topic], qos)
        for k, s in enumerate(states):
            t_ns = k * dt_ns
            tau_ref = float(result.reference_torque[k])
            _stamp(ref.header, t_ns)
            ref.seq, ref.spring_torque, ref.deflection = k, tau_ref, tau_ref / k_spring
            w.write_message("/" + REFERENCE, ref, t_ns)

            _stamp(state.header, t_ns)
            state.header.frame_id = FRAME_ID
            state.seq = k
            state.deflection, state.spring_torque = s.deflection, s.spring_torque
            state.motor_angle, state.motor_velocity = s.motor_angle, s.motor_velocity
            state.link_angle, state.link_velocity = s.link_angle, s.link_velocity
            state.applied_motor_torque = float(result.motor_torque[k - 1]) if k else 0.0
            state.answered_command_seq = max(k - 1, 0)
            state.valid, state.status = True, ActuatorState.STATUS_OK
            w.write_message("/" + STATE, state, t_ns)

            d_hat = float(result.disturbance_estimate[k])
            est.header = state.header
            est.seq, est.valid = k, math.isfinite(d_hat)
            est.disturbance_torque = d_hat if est.valid else 0.0
            w.write_message("/" + DISTURBANCE, est, t_ns)

            u_c = float(result.controller_output[k])
            d_used = d_hat if (spec.use_dob and math.isfinite(d_hat)) else 0.0
            cmd.header = state.header
            cmd.seq = k
            cmd.motor_torque = float(result.motor_torque[k])
            cmd.controller_output = u_c
            cmd.disturbance_compensation = d_used
            cmd.mode = result.mode
            cmd.saturated = not -limit <= u_c - d_used <= limit
            cmd.solver_status = status
            cmd.solve_time_us = float(solve_us[k]) if solve_us is not None else 0.0
            w.write_message("/" + COMMAND, cmd, t_ns)
    return path
