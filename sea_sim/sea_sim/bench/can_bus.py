"""CAN driver benchmark: throughput and latency, written to ``results/bench_can.json``.

    python -m sea_sim.bench.can_bus              # everything (~40 s)
    python -m sea_sim.bench.can_bus --quick      # no closed-loop scores, shorter runs

Measured (all on the python-can interfaces available here; SocketCAN itself
needs a vcan or can device):

* ``codec``: cantools encode of a command, decode of a status [us].
* ``virtual_inprocess``: driver + simulated module in one thread on a
  ``virtual`` bus, as fast as it goes: exchanges/s, frames/s (command +
  kinematics + status per exchange), latency status frame -> state record
  and -> published ActuatorState (rclpy, when available) p50/p99.
* ``udp_multicast_2proc``: the module in another process, the driver paced
  at 1 kHz on absolute deadlines for a few seconds: answered ratio,
  frames/s, round trip (command sent -> state record) and latency (status
  datagram's kernel timestamp -> state record) p50/p99; then unpaced.
* ``lockstep_scores``: Table III scenario 1, each paper mode, RMS error
  through driver + bus + module against ``sea_sim.sim.inprocess.simulate``.
* ``cia402``: the CANopen CiA 402 backend against the simulated drive
  (``sea_sim.sim.cia402_drive``): ``lockstep`` (scenario 1, each paper mode:
  ``rms_nm`` through driver + virtual bus + drive, ``inprocess_rms_nm``,
  ``relative``), and ``udp_multicast_answered_in_period``: the share of SYNC
  periods, paced at 1 kHz with the drive in another process, whose TPDOs came
  within the period (details under ``udp_multicast_2proc``).

A simulator tool (the module on the bus is ``sea_sim.sim.can_module``): run it where
both packages are importable (scripts/run.sh). Without rclpy the published
ActuatorState latency is left out.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import random
import signal
import subprocess
import sys
import time
import timeit
from pathlib import Path

import can
import cantools
import numpy as np

import sea_control
import sea_sim

from sea_control.can.bus import open_bus
from sea_control.can.cia402 import Cia402Driver, Cia402Error
from sea_control.can.cia402_config import load_cia402_config
from sea_control.can.codec import CommandFrame, SeaCodec, StatusFrame
from sea_control.can.config import load_can_config
from sea_control.can.driver import CanDriver
from sea_control.params import config_dir, load_stack_config
from sea_control.force_controller import PAPER_MODES
from sea_control.processes import stop_processes
from sea_control.scenario import load_scenario, scenario_path
from sea_sim.sim.can_lockstep import simulate_over_can, virtual_pair
from sea_sim.sim.cia402_drive import simulate_over_cia402
from sea_sim.sim.inprocess import simulate

try:  # optional: the latency up to a published ActuatorState
    import rclpy

    from sea_control.nodes.can_driver_node import record_to_msg
    from sea_control.topics import STATE, control_qos
    from sea_msgs.msg import ActuatorState
except ImportError:
    rclpy = None

__all__ = ["main", "bench_codec", "bench_virtual", "bench_udp", "bench_scores",
           "bench_cia402_lockstep", "bench_cia402_udp", "host_on_time_share"]

GROUP = "239.74.163.2"
CIA402_GROUP = "239.74.163.3"


def _pct(values_s) -> dict:
    a = np.asarray(values_s, dtype=float) * 1e6
    a = a[np.isfinite(a)]
    if not a.size:
        return {"p50": None, "p99": None, "n": 0}
    return {"p50": round(float(np.percentile(a, 50)), 1),
            "p99": round(float(np.percentile(a, 99)), 1), "n": int(a.size)}


def _package_path() -> str:
    """PYTHONPATH for a child process: where this sea_control and sea_sim live."""
    dirs = [str(Path(p.__file__).resolve().parent.parent) for p in (sea_control, sea_sim)]
    return os.pathsep.join(dirs + [os.environ.get("PYTHONPATH", "")])


def bench_codec() -> dict:
    codec = SeaCodec(1)
    cmd = CommandFrame(1.23456, True, False, 7)
    status = codec.encode(StatusFrame(0.001234, 1.23456, 7, True, False, False, False, 3, False))
    n = 20000
    return {"encode_command_us": round(timeit.timeit(lambda: codec.encode(cmd), number=n)
                                       / n * 1e6, 2),
            "decode_status_us": round(timeit.timeit(lambda: codec.decode(status), number=n)
                                      / n * 1e6, 2)}


def _ros_publisher():
    """(publish(record), close) through an rclpy publisher, or None without rclpy."""
    if rclpy is None:
        return None
    rclpy.init(domain_id=random.Random(os.getpid()).randrange(100, 200))
    node = rclpy.create_node("can_bench")
    pub = node.create_publisher(ActuatorState, STATE, control_qos())
    msg = ActuatorState()

    def publish(record):
        pub.publish(record_to_msg(record, "sea", msg))

    def close():
        node.destroy_node()
        rclpy.try_shutdown()
    return publish, close


def bench_virtual(cycles: int) -> dict:
    cfg = load_stack_config()
    driver, module, clock = virtual_pair(cfg, clock=time.monotonic)
    ros = _ros_publisher()
    state_latency, record_latency = [], []
    try:
        module.boot()
        driver.poll(0.1)
        t0 = time.perf_counter()
        for k in range(cycles):
            last = driver.last_record
            driver.command(last.seq, 0.01 * np.sin(k * 1e-3))
            driver.tick()
            module.process_pending()
            for record in driver.poll(0.1):
                record_latency.append(record.latency_s)
                if ros is not None:
                    ros[0](record)
                    state_latency.append(time.time() - record.rx_timestamp)
        wall = time.perf_counter() - t0
    finally:
        if ros is not None:
            ros[1]()
        driver.close()
        module.bus.shutdown()
    s = driver.stats
    out = {"exchanges": cycles, "wall_s": round(wall, 3),
           "exchanges_per_s": round(cycles / wall), "frames_per_s": round(
               (s.tx_frames + s.rx_frames) / wall),
           "latency_frame_to_record_us": _pct(record_latency),
           "answered": s.states - 1, "counter_errors": s.counter_errors}
    if state_latency:
        # without the first 200 (DDS set-up on the first publications)
        out["latency_frame_to_published_state_us"] = _pct(state_latency[200:])
    return out


def bench_udp(duration_s: float, unpaced_cycles: int) -> dict:
    cfg = load_stack_config()
    port = 43200 + random.Random(os.getpid()).randrange(700)
    node = 9
    params = dataclasses.replace(load_can_config(), interface="udp_multicast", channel=GROUP,
                                 udp_port=port, node_id=node)
    codec = SeaCodec(node)
    try:
        bus = open_bus(params)
    except (can.CanError, OSError) as err:
        return {"skipped": f"udp_multicast unusable: {err}"}
    driver = CanDriver(bus, codec, params, cfg.plant.spring_stiffness, cfg.plant.gear_ratio)
    env = dict(os.environ, PYTHONPATH=_package_path())
    proc = subprocess.Popen([sys.executable, "-m", "sea_sim.sim.can_module", "--interface",
                             "udp_multicast", "--channel", GROUP, "--port", str(port),
                             "--node-id", str(node)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20
        while driver.heartbeat is None and time.monotonic() < deadline:
            driver.poll(0.1)
        if driver.heartbeat is None:
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=10)
            return {"skipped": f"no heartbeat from the module process: {err.strip()[-500:]}"}
        # paced at 1 kHz, as the node runs
        period, n = cfg.sample_time_s, int(round(duration_s / cfg.sample_time_s))
        round_trip, latencies, answered = [], [], 0
        rx0, tx0, own0 = driver.stats.rx_frames, driver.stats.tx_frames, driver.stats.own_frames
        t_start = next_t = time.monotonic()
        for _ in range(n):
            last = driver.last_record
            driver.command(last.seq if last else 0, 0.0)
            sent = time.monotonic()
            driver.tick()
            got = driver.poll(0.8 * period)
            latencies += [r.latency_s for r in got]
            if got:
                answered += 1
                round_trip.append(time.monotonic() - sent)
            next_t += period
            pause = next_t - time.monotonic()
            if pause > 0:
                time.sleep(pause)
        paced_wall = time.monotonic() - t_start
        paced = {"target_hz": round(1.0 / period), "exchanges": n, "wall_s": round(paced_wall, 3),
                 "answered_within_period": answered, "answered_ratio": round(answered / n, 4),
                 # bus frames: sent + received, without our own commands looped back
                 "frames_per_s": round((driver.stats.rx_frames - rx0 + driver.stats.tx_frames
                                        - tx0 - (driver.stats.own_frames - own0)) / paced_wall),
                 "round_trip_us": _pct(round_trip),
                 "latency_frame_to_record_us": _pct(latencies)}
        # unpaced: the next command as soon as the answer is in
        rx0, tx0, own0 = driver.stats.rx_frames, driver.stats.tx_frames, driver.stats.own_frames
        t0 = time.perf_counter()
        done = 0
        for _ in range(unpaced_cycles):
            last = driver.last_record
            driver.command(last.seq, 0.0)
            driver.tick()
            done += bool(driver.poll(0.05))
        wall = time.perf_counter() - t0
        unpaced = {"exchanges": unpaced_cycles, "answered": done,
                   "exchanges_per_s": round(done / wall),
                   "frames_per_s": round((driver.stats.rx_frames - rx0 + driver.stats.tx_frames
                                          - tx0 - (driver.stats.own_frames - own0)) / wall)}
        return {"paced_1khz": paced, "unpaced": unpaced,
                "counter_errors": driver.stats.counter_errors,
                "lost_samples": driver.stats.lost_samples}
    finally:
        stop_processes([proc])
        driver.close()


def bench_scores(scenario_name: str = "1") -> dict:
    cfg = load_stack_config()
    scenario = load_scenario(scenario_path(scenario_name))
    rows = {}
    for mode in PAPER_MODES:
        ref = simulate(cfg, scenario, mode)
        t0 = time.perf_counter()
        bus, _ = simulate_over_can(cfg, scenario, mode)
        rows[mode] = {"rms_inprocess_nm": round(ref.rms_error, 6),
                      "rms_can_nm": round(bus.rms_error, 6),
                      "ratio": round(bus.rms_error / ref.rms_error, 9),
                      "wall_s": round(time.perf_counter() - t0, 2)}
    return {"scenario": scenario_name, "duration_s": scenario.duration_s, "rows": rows}


def bench_cia402_lockstep(scenario_name: str = "1") -> dict:
    """Each paper mode through the CiA 402 driver, the virtual bus and the simulated
    drive, against the in-process run (the difference: the CANopen units)."""
    cfg = load_stack_config()
    scenario = load_scenario(scenario_name if scenario_name.endswith(".yaml")
                             else scenario_path(scenario_name))
    rows = {}
    for mode in PAPER_MODES:
        ref = simulate(cfg, scenario, mode)
        t0 = time.perf_counter()
        run, driver = simulate_over_cia402(cfg, scenario, mode)
        rows[mode] = {"rms_nm": round(run.rms_error, 9),
                      "inprocess_rms_nm": round(ref.rms_error, 9),
                      "relative": float(f"{abs(run.rms_error / ref.rms_error - 1.0):.3g}"),
                      "torque_resolution_nm": driver.units.torque_nm_per_unit,
                      "wall_s": round(time.perf_counter() - t0, 2)}
    return rows


def host_on_time_share(duration_s: float = 1.0, period_s: float = 1e-3,
                       slack_s: float = 0.5e-3) -> float:
    """The share of a bare loop's periods (sleep to absolute deadlines) woken less
    than ``slack_s`` late: what this host allows any 1 kHz loop right now."""
    n, on_time = int(round(duration_s / period_s)), 0
    next_t = time.monotonic() + period_s
    for _ in range(n):
        pause = next_t - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        on_time += time.monotonic() - next_t < slack_s
        next_t += period_s
    return round(on_time / n, 4)


def bench_cia402_udp(duration_s: float) -> dict:
    """The drive in another process over udp_multicast; SYNC paced at 1 kHz on
    absolute deadlines: the share of periods answered (all TPDOs in) within the
    period, the round trip SYNC -> sample."""
    cfg = load_stack_config()
    port = 43900 + random.Random(os.getpid()).randrange(700)
    node = 9
    params = dataclasses.replace(load_can_config(), protocol="cia402",
                                 interface="udp_multicast", channel=CIA402_GROUP,
                                 udp_port=port, node_id=node)
    cia = dataclasses.replace(load_cia402_config(), boot_timeout_s=30.0)
    env = dict(os.environ, PYTHONPATH=_package_path())
    proc = subprocess.Popen([sys.executable, "-m", "sea_sim.sim.cia402_drive", "--interface",
                             "udp_multicast", "--channel", CIA402_GROUP, "--port", str(port),
                             "--node-id", str(node)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        driver = Cia402Driver.open(params, cia, cfg.plant.spring_stiffness,
                                   cfg.plant.gear_ratio, safety=cfg.safety,
                                   period_s=cfg.sample_time_s)
    except (can.CanError, OSError) as err:
        stop_processes([proc])
        return {"skipped": f"udp_multicast unusable: {err}"}
    try:
        proc.stdout.readline()             # the drive is listening
        period, n = cfg.sample_time_s, int(round(duration_s / cfg.sample_time_s))
        # before bring-up and start: a second without SYNC or host heartbeat after the
        # start would meet the drive's consumer (0x1016) and SYNC supervision
        on_time = host_on_time_share(1.0, period)
        try:
            driver.bring_up()
            driver.start_run()       # (the node's activate: NMT start, the host heartbeat)
        except Cia402Error as err:
            return {"skipped": f"bring-up failed: {err}"}
        last = driver.poll(1.0)
        last = last[-1] if last else driver.last_record
        round_trip, answered = [], 0
        cpu0 = time.process_time()
        t_start = next_t = time.monotonic()
        for _ in range(n):
            if last is not None:
                driver.command(last.seq, 0.0, run_id=last.run_id, controller_id="bench")
            sent = time.monotonic()
            driver.tick()
            got = driver.poll(0.8 * period)
            if got:
                last = got[-1]
                if time.monotonic() - sent <= period:
                    answered += 1
                    round_trip.append(time.monotonic() - sent)
            next_t += period
            pause = next_t - time.monotonic()
            if pause > 0:
                time.sleep(pause)
        wall = time.monotonic() - t_start
        cpu = time.process_time() - cpu0
        s = driver.stats
        return {"target_hz": round(1.0 / period), "periods": n, "wall_s": round(wall, 3),
                # the host's own CPU per period (driver + this loop, not the drive's process)
                "host_cpu_us_per_period": round(cpu / n * 1e6, 1),
                "answered_in_period": answered, "answered_share": round(answered / n, 4),
                "round_trip_us": _pct(round_trip), "late_answers": s.late_answers,
                "lost_samples": s.lost_samples, "duplicate_answers": s.duplicate_answers,
                "fault": driver.fault or "",
                # context: a bare 1 kHz loop's on-time share (< 0.5 ms late) just before
                "host_on_time_share": on_time,
                "load_average_1min": round(os.getloadavg()[0], 1)}
    finally:
        driver.shutdown()                  # the drive disabled, then the bus closed
        stop_processes([proc])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None,
                    help="default: results/bench_can.json in the repository")
    ap.add_argument("--quick", action="store_true", help="short runs, no closed-loop scores")
    args = ap.parse_args(argv)
    # config/ of the repository (sea_control/config is a symlink to it)
    out = args.out or config_dir().resolve().parent / "results" / "bench_can.json"
    result = {
        "generated_unix_s": round(time.time()),
        "host": {"python": platform.python_version(), "cpus": os.cpu_count(),
                 "python_can": can.__version__, "cantools": cantools.__version__},
        "codec": bench_codec(),
        "virtual_inprocess": bench_virtual(2000 if args.quick else 20000),
        "udp_multicast_2proc": bench_udp(1.0 if args.quick else 5.0,
                                         500 if args.quick else 5000),
    }
    if not args.quick:
        result["lockstep_scores"] = bench_scores("1")
    udp = bench_cia402_udp(1.0 if args.quick else 5.0)
    result["cia402"] = {"udp_multicast_answered_in_period": udp.get("answered_share"),
                        "udp_multicast_2proc": udp}
    if not args.quick:
        result["cia402"]["lockstep"] = bench_cia402_lockstep("1")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    os.replace(tmp, out)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
