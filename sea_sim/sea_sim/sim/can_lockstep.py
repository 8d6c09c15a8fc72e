"""The in-process closed loop (``sea_sim.sim.inprocess.run_closed_loop``) through the CAN bus.

``CanPort`` puts the CAN driver, a python-can bus and a ``SimulatedModule``
behind the loop's plant port, in lockstep on a simulated clock. The
difference between the two runs is then exactly what the bus adds: the
DBC's quantisation.

    python -m sea_sim.sim.can_lockstep --scenario 4 --mode mpc_dob
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time

import can

from sea_control.can.codec import SeaCodec
from sea_control.can.config import CanParams, load_can_config
from sea_control.can.driver import CanDriver, StateRecord
from sea_control.params import StackConfig
from sea_control.params import load_stack_config
from sea_control.scenario import Scenario
from sea_control.scenario import load_scenario, scenario_path
from sea_sim.sim.can_module import DeviceGroup, FaultInjection, SimulatedModule
from sea_sim.sim.inprocess import RunResult, build_plant, run_closed_loop
from sea_sim.sim.inprocess import simulate
from sea_sim.sim.plant import SeaPlant

__all__ = ["CanPort", "SimClock",
           "virtual_pair", "virtual_bus", "simulate_over_can"]

_channels = itertools.count()


class SimClock:
    """Simulated monotonic time [s], shared by the driver and the module."""

    def __init__(self, t: float = 0.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


class CanPort:
    """Driver -> bus -> simulated module, one exchange per sample on a SimClock.

    Parameters
    ----------
    driver, module : sharing one bus channel and ``clock`` (the CiA 402 port,
        sea_sim.sim.cia402_drive.Cia402Port, is this with its driver and drive)
    clock : SimClock
    dt : float
        Sample time [s].
    timeout : float
        Wall time [s] to wait for an answer before giving up (RuntimeError).
    """

    CONTROLLER_ID = "can_lockstep"   # the port answers the driver's own run, as one writer
    DEVICE = "the simulated module"

    def __init__(self, driver: CanDriver, module: SimulatedModule, clock: SimClock, dt: float,
                 timeout: float = 1.0):
        self.driver, self.module, self.clock, self.dt, self.timeout = \
            driver, module, clock, dt, timeout
        self.records: list[StateRecord] = []
        self._boot()
        self._record = self._next_record()

    def _boot(self) -> None:
        self.module.boot()

    def _next_record(self) -> StateRecord:
        records = self.driver.poll(self.timeout)
        if not records:
            raise RuntimeError(f"no answer from {self.DEVICE}")
        self.records.extend(records)
        return records[-1]

    def sample(self) -> tuple[float, float]:
        r = self._record
        if not r.valid:
            raise RuntimeError(f"invalid sample {r}")
        return r.deflection, r.applied_motor_torque

    def apply(self, k: int, motor_torque: float) -> None:
        self.clock.t = k * self.dt
        self.driver.command(self._record.seq, motor_torque, run_id=self._record.run_id,
                            controller_id=self.CONTROLLER_ID)
        self.driver.tick()
        self.module.process_pending()
        self._record = self._next_record()


def virtual_pair(cfg: StackConfig, scenario: Scenario | None = None,
                 params: CanParams | None = None, faults: FaultInjection = FaultInjection(),
                 clock=None, node_id: int | None = None, **module_kwargs):
    """(driver, module, clock) on a fresh python-can ``virtual`` channel.

    With ``scenario`` the module's plant has its variation and disturbances;
    without, the nominal plant without disturbances.
    """
    params = params or load_can_config()
    channel = f"sea-can-{next(_channels)}-{time.monotonic_ns()}"
    params = dataclasses.replace(params, interface="virtual", channel=channel,
                                 node_id=node_id or params.node_id)
    clock = clock if clock is not None else SimClock()
    codec = SeaCodec(params.node_id)
    host_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    module_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    driver = CanDriver(host_bus, codec, params, cfg.plant.spring_stiffness,
                       cfg.plant.gear_ratio, clock=clock, safety=cfg.safety,
                       period_s=cfg.sample_time_s, plant=cfg.plant)
    if scenario is not None:
        plant = build_plant(cfg, scenario)
        module_kwargs.setdefault("spring_disturbance", scenario.spring_disturbance)
        module_kwargs.setdefault("link_disturbance", scenario.link_disturbance)
    else:
        plant = SeaPlant(cfg.plant, cfg.sample_time_s, simulator=cfg.simulator)
    module = SimulatedModule(module_bus, codec, plant, faults=faults, clock=clock,
                             **module_kwargs)
    return driver, module, clock


def virtual_bus(cfg: StackConfig, node_ids, params: CanParams | None = None, clock=None):
    """Several actuators on one fresh python-can ``virtual`` channel: (drivers, group,
    clock), a driver per node id (each its own bus object, as each driver process has
    its own socket) and a ``DeviceGroup`` of simulated modules, one per node id, each
    its own nominal plant, on one bus object (the modules' side of the cable)."""
    params = params or load_can_config()
    channel = f"sea-can-{next(_channels)}-{time.monotonic_ns()}"
    clock = clock if clock is not None else SimClock()
    drivers, modules = [], []
    group_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        for node_id in node_ids:
            p = dataclasses.replace(params, interface="virtual", channel=channel,
                                    node_id=node_id)
            codec = SeaCodec(node_id)
            drivers.append(CanDriver(can.Bus(interface="virtual", channel=channel,
                                             ignore_config=True), codec, p,
                                     cfg.plant.spring_stiffness, cfg.plant.gear_ratio,
                                     clock=clock, safety=cfg.safety,
                                     period_s=cfg.sample_time_s))
            modules.append(SimulatedModule(group_bus, codec, SeaPlant(
                cfg.plant, cfg.sample_time_s, simulator=cfg.simulator), clock=clock))
    except Exception:
        for d in drivers:
            d.close()
        group_bus.shutdown()
        raise
    return drivers, DeviceGroup(group_bus, modules), clock


def simulate_over_can(cfg: StackConfig, scenario: Scenario, mode: str,
                      params: CanParams | None = None) -> tuple[RunResult, CanDriver]:
    """``scenario`` under ``mode`` through driver + virtual bus + simulated module."""
    driver, module, clock = virtual_pair(cfg, scenario, params)
    try:
        port = CanPort(driver, module, clock, cfg.sample_time_s)
        return run_closed_loop(cfg, scenario, mode, port), driver
    finally:
        driver.close()
        module.bus.shutdown()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="1")
    ap.add_argument("--mode", default="mpc_dob")
    args = ap.parse_args(argv)
    cfg = load_stack_config()
    scenario = load_scenario(scenario_path(args.scenario))
    ref = simulate(cfg, scenario, args.mode)
    t0 = time.perf_counter()
    bus, driver = simulate_over_can(cfg, scenario, args.mode)
    wall = time.perf_counter() - t0
    print(json.dumps({"scenario": scenario.name, "mode": args.mode,
                      "rms_inprocess_nm": ref.rms_error, "rms_can_nm": bus.rms_error,
                      "ratio": bus.rms_error / ref.rms_error, "wall_s": round(wall, 2),
                      "frames_tx": driver.stats.tx_frames, "frames_rx": driver.stats.rx_frames}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
