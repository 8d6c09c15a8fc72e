"""Run an excitation open loop through the CAN driver core and record it as MCAP.

    sysid_excite --excitation multisine --params-file config/sea.yaml --params-file mine.yaml \\
        --can-file config/can.yaml --out ident/run.mcap

The excitation torque for sample k answers the state of sample k, as a
controller's command would, so every rule of the driver core stays active: its
arming, the command watchdog (zero torque when the loop falls behind), the
spring-torque envelope and the module's own limits (``sea_control.can.driver``,
``sea_control.safety``). What the recording holds is what the module measured
and applied, which is what ``sysid`` fits.

``excite`` is the loop, with hooks: the simulator runs it in lockstep with a
simulated module (``sea_sim.bench.sysid``); ``main`` runs it in real time on the
bus of ``--can-file`` (python-can: socketcan, udp_multicast, virtual). Python is
no real-time system: a late period is a held or zeroed torque, recorded as
applied, so the fit stays right; many late periods trip the watchdog (see
docs/identification.md).

Exit status: 0 recorded; 1 the module did not answer or a fault latched
(the recording holds what came); 2 bad arguments or configuration.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from sea_control.can.bus import open_bus
from sea_control.can.codec import SeaCodec
from sea_control.can.config import dbc_path, load_can_config
from sea_control.can.driver import CanDriver
from sea_control.force_controller import SolverStatus
from sea_control.params import ConfigError, StackConfig, load_layered, merged_parameters
from sea_control.recording.run_info import run_metadata
from sea_control.recording.writer import McapWriter
from sea_control.sysid.excitation import excitation_path, load_excitation
from sea_control.topics import COMMAND, STATE, TOPIC_TYPES, control_qos
from sea_msgs.msg import ActuatorState, MotorTorqueCommand

__all__ = ["CONTROLLER_ID", "excite", "write_recording", "excitation_metadata", "main"]

CONTROLLER_ID = "sysid_excitation"
_FIRST_SAMPLE_S = 2.0   # how long the module may take to send its first sample


def excite(driver, torque: np.ndarray, *, before: Callable[[int], None] | None = None,
           after: Callable[[int], None] | None = None, timeout_s: float = 0.5,
           first_timeout_s: float | None = None) -> list:
    """Drive ``torque`` (held over [k, k+1) for sample k) through ``driver`` (a
    ``CanDriver``); returns every StateRecord it produced.

    Per period k: ``before(k)`` (real time: wait for the period's start; lockstep:
    set the simulated clock), command the newest sample's seq with its torque,
    ``tick()``, ``after(k)`` (lockstep: let the module answer), ``poll`` for the
    answer (up to ``timeout_s``). Raises RuntimeError if sample 0 does not come
    within ``first_timeout_s`` (default ``timeout_s``).
    """
    torque = np.asarray(torque, dtype=float)
    n = len(torque)
    first_s = timeout_s if first_timeout_s is None else first_timeout_s
    records = list(driver.poll(0.0))   # a module that sends samples by itself
    deadline = time.monotonic() + first_s
    while not records and time.monotonic() < deadline:
        # a module that answers only commands: a frame of the disarmed run (zero
        # torque, Enable = 0) asks it for its first sample
        driver.tick()
        records = list(driver.poll(min(timeout_s, first_s)))
    if not records:
        raise RuntimeError(f"no answer from the module within {first_s:g} s (no first "
                           "sample: is it powered, on this bus, with this node id?)")
    newest = records[-1]
    for k in range(n):
        if before is not None:
            before(k)
        seq = newest.seq
        driver.command(seq, float(torque[seq]) if seq < n else 0.0, run_id=newest.run_id,
                       controller_id=CONTROLLER_ID)
        driver.tick()
        if after is not None:
            after(k)
        new = driver.poll(timeout_s)
        records.extend(new)
        if new:
            newest = new[-1]
    return records


def write_recording(path: Path, records: Sequence, torque: np.ndarray, cfg: StackConfig,
                    metadata: dict) -> Path:
    """The states (``/state``) and the excitation commands (``/command``, mode
    ``excitation``) as MCAP, stamped with the sample time k T_s."""
    dt_ns = int(round(cfg.sample_time_s * 1e9))
    state, cmd = ActuatorState(), MotorTorqueCommand()
    qos = control_qos()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with McapWriter(path, run_metadata=metadata) as w:
        for topic in (STATE, COMMAND):
            w.add_topic("/" + topic, TOPIC_TYPES[topic], qos)
        for r in records:
            t_ns = r.seq * dt_ns
            state.header.stamp.sec, state.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
            state.header.frame_id = "sea"
            state.seq, state.run_id = r.seq, r.run_id
            state.deflection, state.spring_torque = r.deflection, r.spring_torque
            state.motor_angle, state.motor_velocity = r.motor_angle, r.motor_velocity
            state.link_angle, state.link_velocity = r.link_angle, r.link_velocity
            state.applied_motor_torque = r.applied_motor_torque
            state.answered_command_seq = r.answered_command_seq
            state.valid, state.status = bool(r.valid), int(r.status)
            w.write_message("/" + STATE, state, t_ns)
            if r.seq < len(torque):
                cmd.header = state.header
                cmd.seq, cmd.run_id, cmd.controller_id = r.seq, r.run_id, CONTROLLER_ID
                cmd.motor_torque = cmd.controller_output = float(torque[r.seq])
                cmd.disturbance_compensation = 0.0
                cmd.mode = "excitation"
                cmd.saturated = abs(float(torque[r.seq])) > cfg.plant.motor_torque_limit
                cmd.solver_status = int(SolverStatus.NONE)
                w.write_message("/" + COMMAND, cmd, t_ns)
    return path


def excitation_metadata(excitation, parameters_file: Path, recorder: str) -> dict:
    """``sea_run`` for an excitation run: the parameter file (the base of the fit)
    and the excitation file's text."""
    meta = run_metadata(f"excitation_{excitation.name}", "excitation", parameters_file,
                        recorder=recorder)
    meta["excitation"] = Path(excitation.source).read_text() if excitation.source else ""
    return meta


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="sysid_excite", description=__doc__.splitlines()[0])
    ap.add_argument("--excitation", default="multisine",
                    help="config/scenarios/excitation_<name>.yaml, or a YAML path")
    ap.add_argument("--params-file", type=Path, action="append", required=True,
                    help="stack parameter file(s), layered in order (stored in the recording)")
    ap.add_argument("--can-file", type=Path, default=None, help="default: config/can.yaml")
    ap.add_argument("--out", type=Path, required=True, help="the .mcap file to write")
    args = ap.parse_args(argv)
    try:
        cfg = load_layered(args.params_file)
        excitation = load_excitation(excitation_path(args.excitation))
        excitation.check_sample_time(cfg.sample_time_s)
        can_params = load_can_config(args.can_file)
        codec = SeaCodec(can_params.node_id, dbc_path(can_params))
    except (ConfigError, OSError, ValueError) as err:
        print(f"sysid_excite: {err}", file=sys.stderr)
        return 2
    dt = cfg.sample_time_s
    torque = excitation.samples(dt)
    try:
        bus = open_bus(can_params, codec.receive_filters())
    except Exception as err:  # noqa: BLE001 - python-can raises many kinds here
        print(f"sysid_excite: cannot open {can_params.interface} channel "
              f"{can_params.channel!r}: {err}", file=sys.stderr)
        return 2
    driver = CanDriver(bus, codec, can_params, cfg.plant.spring_stiffness, cfg.plant.gear_ratio,
                       safety=cfg.safety, period_s=dt)
    start: list[float] = []

    def wait(k: int) -> None:
        """Period k starts k dt after the first sample came."""
        if not start:
            start.append(time.monotonic())
        delay = start[0] + k * dt - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    status = 0
    try:
        driver.start_run()
        records = excite(driver, torque, before=wait, timeout_s=dt,
                         first_timeout_s=_FIRST_SAMPLE_S)
    except RuntimeError as err:
        print(f"sysid_excite: {err}", file=sys.stderr)
        records, status = [], 1
    finally:
        driver.stop_run()
        for _ in range(5):   # its zero-torque frames (Enable = 0) before the bus closes
            driver.tick()
            driver.poll(dt)
        driver.close()
    if driver.fault is not None:
        print(f"sysid_excite: fault latched: {driver.fault}", file=sys.stderr)
        status = 1
    with tempfile.TemporaryDirectory() as tmp:
        merged = Path(tmp) / "parameters.yaml"
        merged.write_text(merged_parameters(args.params_file))
        meta = excitation_metadata(excitation, merged, "sea_control.sysid_excite")
    write_recording(args.out, records, torque, cfg, meta)
    late = sum(1 for r in records if not r.valid)
    print(f"recorded {len(records)} states ({late} invalid) to {args.out}; watchdog trips "
          f"{driver.guard.counts['watchdog_trips']}")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
