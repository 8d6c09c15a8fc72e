"""One script of faults through the plant node's path and through the CAN driver's:
the same torque, period for period (both ask sea_control.actuator_guard).

The plant node runs its real-time tick (``on_deadline``) on a hand-driven clock;
the CAN driver runs with the simulated module on a python-can ``virtual`` bus on
the same clock. Each period the script delivers what the controller sends before
the tick: a fresh command, a late one, nothing, a non-finite one, another
writer's, another run's, and finally a torque that takes the spring outside the
envelope. The torques applied (plant node) and sent (driver, at the DBC's
1e-5 N m grid) must agree, and so must the period the envelope latches in.
"""
from __future__ import annotations

import math

import pytest
from rclpy.parameter import Parameter

from sea_control.can.codec import CommandFrame
from sea_msgs.msg import MotorTorqueCommand
from sea_sim.sim.can_lockstep import virtual_pair
from sea_sim.sim.nodes import plant_node as plant_node_module
from sea_sim.sim.nodes.plant_node import PlantNode

pytestmark = pytest.mark.ros

DT = 0.001
WRITER = "/controller#a"
TORQUE_LSB_NM = 1e-5   # the DBC's command resolution


def fault_script(timeout_periods: int) -> list[tuple[str, float]]:
    """(what the controller sends before the tick of period k, its torque [N m])."""
    s = [("fresh", 0.01 * (k % 7)) for k in range(20)]
    s += [("late", 0.03)] * 3                      # answers to the state before
    s += [("none", 0.0)] * 2                       # missing: the newest command held
    s += [("fresh", 0.02)]
    s += [("nonfinite", math.nan), ("fresh", 0.04)]
    s += [("other_writer", 5.0), ("other_writer", 5.0), ("fresh", 0.05)]
    s += [("other_run", 5.0), ("fresh", 0.01)]
    s += [("none", 0.0)] * (timeout_periods + 3)   # the watchdog's zero
    s += [("fresh", 0.02)] * 5                     # back
    s += [("fresh", 1.0)] * 400                    # the spring driven out of the envelope
    return s


def command_for(kind: str, k: int, torque: float, run_id: int):
    """(seq, torque, run_id, writer) the controller sends for period ``k``, or None."""
    if kind == "none":
        return None
    seq = k - 1 if kind == "late" else k
    return (seq, torque, run_id + 1 if kind == "other_run" else run_id,
            "/controller#b" if kind == "other_writer" else WRITER)


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def run_plant_node(ros, monkeypatch, script) -> list[float]:
    ex, nodes = ros
    clock = Clock()
    monkeypatch.setattr(plant_node_module.time, "monotonic", clock)
    plant = PlantNode(parameter_overrides=[
        Parameter("clock_mode", value="realtime"), Parameter("scenario", value="1"),
        Parameter("expected_subscribers", value=0),
        Parameter("duration_s", value=(len(script) + 2) * DT)])
    nodes.append(plant)
    plant._try_start()
    plant._on_command(MotorTorqueCommand(seq=0, run_id=plant.run_id, controller_id=WRITER,
                                         motor_torque=0.0))
    assert plant.armed
    t0 = clock.t
    plant.on_deadline()                     # tick 0: state 0 again
    for k, (kind, torque) in enumerate(script):
        clock.t = t0 + (k + 0.5) * DT
        cmd = command_for(kind, k, torque, plant.run_id)
        if cmd is not None:
            seq, u, run_id, writer = cmd
            plant._on_command(MotorTorqueCommand(seq=seq, run_id=run_id, controller_id=writer,
                                                 motor_torque=u))
        clock.t = t0 + (k + 1) * DT
        plant.on_deadline()                 # tick k + 1 applies period k's torque
    return list(plant.trajectory[2, :len(script)]), plant


def run_can_driver(cfg, scenario, script) -> list[float]:
    driver, module, clock = virtual_pair(cfg, scenario)
    try:
        import can
        spy = can.Bus(interface="virtual", channel=driver.params.channel, ignore_config=True)
        module.boot()
        assert driver.poll(0.0)             # state 0
        driver.command(0, 0.0, driver.run_id, WRITER)
        assert driver.armed
        sent = []
        for k, (kind, torque) in enumerate(script):
            clock.t = (k + 0.5) * DT
            cmd = command_for(kind, k, torque, driver.run_id)
            if cmd is not None:
                seq, u, run_id, writer = cmd
                driver.command(seq, u, run_id, writer)
            clock.t = (k + 1) * DT
            driver.tick()
            module.process_pending()
            driver.poll(0.0)
            while (msg := spy.recv(0.0)) is not None:
                frame = driver.codec.decode(msg)
                if isinstance(frame, CommandFrame):
                    sent.append(frame.motor_torque_nm if frame.enable else 0.0)
        spy.shutdown()
        return sent, driver
    finally:
        driver.close()
        module.bus.shutdown()


def test_one_fault_script_gives_the_same_torques_on_both_paths(ros, monkeypatch, cfg,
                                                                 scenario):
    timeout_periods = round(cfg.safety.command_timeout_s / DT)
    script = fault_script(timeout_periods)
    plant_torques, plant = run_plant_node(ros, monkeypatch, script)
    driver_torques, driver = run_can_driver(cfg, scenario("1"), script)
    assert len(driver_torques) == len(plant_torques) == len(script)
    diff = [abs(a - b) for a, b in zip(plant_torques, driver_torques)]
    worst = max(range(len(diff)), key=diff.__getitem__)
    assert diff[worst] <= TORQUE_LSB_NM, (worst, script[worst], plant_torques[worst],
                                          driver_torques[worst])
    # both refused the same commands under the same names, and latched the envelope
    for name in ("nonfinite_commands", "other_writer_commands", "other_run_commands",
                 "watchdog_trips", "late_commands", "held_commands"):
        assert plant.guard.counts[name] == driver.guard.counts[name] > 0, name
    assert "envelope" in plant.guard.fault and "envelope" in driver.guard.fault
    # the script did exercise every branch: the zeros of the watchdog and of the latch
    first_big = len(script) - 400
    assert plant_torques[first_big] == 1.0 and plant_torques[-1] == 0.0
