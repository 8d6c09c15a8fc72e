"""The can_driver node with ``can.protocol: cia402``: the same topics and safety rules
in front of a CANopen drive.

In-process: the node on a python-can ``virtual`` channel, the simulated CiA 402
drive (sea_sim.sim.cia402_drive) serving that channel in a thread, and a test node
playing the controller. Conditions are awaited with generous deadlines (no
timing assertions).
"""
import contextlib
import itertools
import os
import random
import signal
import struct
import subprocess
import threading
import time

import pytest
from shared_fixtures import installed_script

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import can  # noqa: E402
import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from sea_control.can.cia402_state import (FAULT, OPERATION_ENABLED,  # noqa: E402
                                          SWITCH_ON_DISABLED, state_of)
from sea_control.can.driver import StateStatus  # noqa: E402
from sea_control.nodes.can_driver_node import CanDriverNode  # noqa: E402
from sea_control.params import config_dir  # noqa: E402
from sea_control.topics import COMMAND, DIAGNOSTICS, STATE, control_qos  # noqa: E402
from sea_msgs.msg import ActuatorState, MotorTorqueCommand  # noqa: E402
from sea_sim.sim.cia402_drive import Cia402Drive, DriveFaults  # noqa: E402
from sea_sim.sim.plant import SeaPlant  # noqa: E402

_names = itertools.count()


@pytest.fixture(scope="module")
def ros(new_domain_id):
    """This module's ROS domain id, rclpy initialised on it."""
    domain_id = new_domain_id()
    rclpy.init(domain_id=domain_id)
    yield domain_id
    rclpy.try_shutdown()


class Controller(Node):
    """Answers every state with ``torque``, as the controller node does."""

    def __init__(self, namespace):
        super().__init__(f"fake_controller_{next(_names)}", namespace=namespace)
        self.torque = 0.0
        self.states, self.diagnostics = [], []
        self._pub = self.create_publisher(MotorTorqueCommand, COMMAND, control_qos())
        self.create_subscription(ActuatorState, STATE, self._on_state, control_qos())
        self._driver = f"{namespace}/can_driver"
        self.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diag, 10)
        self.reset = self.create_client(Trigger, f"{self._driver}/reset_fault")

    def _on_diag(self, msg):
        if msg.status and msg.status[0].name == self._driver:
            self.diagnostics.append(msg.status[0])

    def _on_state(self, msg):
        self.states.append(msg)
        self._pub.publish(MotorTorqueCommand(seq=msg.seq, run_id=msg.run_id,
                                             controller_id=self.get_fully_qualified_name(),
                                             motor_torque=self.torque))


class Graph:
    def __init__(self, cfg, drive=True, faults=DriveFaults(), sync_timeout_ms=2000,
                 **overrides):
        channel = f"cia402-node-{next(_names)}-{time.monotonic_ns()}"
        # generous timeouts: one process on 2 shared cores answers late (see
        # test_can_driver_node.py, also why the starvation stop is off); the fault paths
        # have their fast tests in test_cia402_drive
        params = {"can.protocol": "cia402", "can.interface": "virtual", "can.channel": channel,
                  "safety.command_timeout_s": 0.05, "safety.stop_watchdog_trips": 0,
                  "cia402.heartbeat_timeout_s": 2.0, "cia402.drive_consumer_time_ms": 2000,
                  "cia402.enable_timeout_s": 2.0, "cia402.boot_timeout_s": 1.0, **overrides}
        self.stop = threading.Event()
        self.drive = None
        if drive:
            bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
            plant = SeaPlant(cfg.plant, cfg.sample_time_s, simulator=cfg.simulator)
            self.drive = Cia402Drive(bus, 1, plant, faults=faults)
            # the drive's SYNC loss timeout (0x2005), as its own tool would set it
            self.drive.node.set_data(0x2005, 0, struct.pack("<H", sync_timeout_ms))
            self.thread = threading.Thread(target=self.drive.run, args=(self.stop,),
                                           daemon=True)
            self.thread.start()
        self.ns = f"/cia402_test_{os.getpid()}_{next(_names)}"
        self.node = CanDriverNode(namespace=self.ns, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()])
        self.ctrl = Controller(self.ns)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.ex.add_node(self.ctrl)

    def spin_until(self, cond, timeout=15.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            due = self.node.next_deadline()
            self.ex.spin_once(timeout_sec=min(0.01, max(0.0, due - time.monotonic())))
            self.node.on_deadline()
            if cond():
                return True
        return False

    def close(self):
        self.stop.set()
        if self.drive is not None:
            self.thread.join(timeout=2.0)
            self.drive.bus.shutdown()
        self.node.close()
        self.ex.shutdown()
        self.node.destroy_node()
        self.ctrl.destroy_node()


@pytest.fixture
def graph(ros, cfg):
    made = []

    def make(**kwargs):
        made.append(Graph(cfg, **kwargs))
        return made[-1]
    yield make
    for g in made:
        g.close()


def test_states_flow_through_canopen_and_commands_reach_the_drive(graph):
    g = graph()
    assert g.node.lifecycle_state == "active"
    g.ctrl.torque = 0.01
    assert g.spin_until(lambda: len(g.ctrl.states) > 100
                        and g.drive.state == OPERATION_ENABLED)
    answered = [s for s in g.ctrl.states if s.applied_motor_torque == pytest.approx(0.01)]
    assert answered and all(s.answered_command_seq < s.seq for s in answered)
    last = g.ctrl.states[-1]
    assert last.valid and last.run_id == g.node.driver.run_id
    assert last.spring_torque == pytest.approx(5000.0 * last.deflection)
    assert g.spin_until(lambda: g.ctrl.diagnostics)
    values = {kv.key: kv.value for kv in g.ctrl.diagnostics[-1].values}
    assert values["protocol"] == "cia402" and values["nmt_state"] == "OPERATIONAL"


def test_an_emcy_latches_and_the_service_resets_the_drive(graph):
    g = graph(faults=DriveFaults(emcy_at_s=0.05))
    g.ctrl.torque = 0.01
    assert g.spin_until(lambda: g.ctrl.states and g.ctrl.states[-1].status & StateStatus.FAULT)
    assert "EMCY" in g.node.driver.fault and g.drive.state == FAULT
    # what the drive applies from now on (its plant still holds the torque of the SYNC
    # it faulted at until the next one: reading that raced the drive's thread)
    assert not g.ctrl.states[-1].valid and g.drive.output_torque_nm == 0.0
    assert g.ctrl.reset.wait_for_service(timeout_sec=5.0)
    future = g.ctrl.reset.call_async(Trigger.Request())
    assert g.spin_until(future.done)
    assert future.result().success, future.result().message
    assert g.spin_until(lambda: g.drive.state == OPERATION_ENABLED and g.ctrl.states[-1].valid)


def test_no_drive_fails_configure_with_the_reason(ros, cfg):
    # autostart: the runner prints this as one line and exits 2
    with pytest.raises(ValueError, match="configure failed: node 1: no boot-up message"):
        Graph(cfg, drive=False)


def _disabled(drive):
    """The drive as a stop must leave it: its statusword SWITCH ON DISABLED, no torque,
    NMT pre-operational (no SYNC expected)."""
    return (state_of(drive._measured()[(0x6041, 0)]) == SWITCH_ON_DISABLED
            and drive.output_torque_nm == 0.0 and drive.nmt_state == 127)


def _enabled(g):
    g.ctrl.torque = 0.01
    assert g.spin_until(lambda: g.drive.state == OPERATION_ENABLED
                        and g.drive.output_torque_nm != 0.0)


@pytest.mark.parametrize("path", ["deactivate", "shutdown", "close", "error"])
def test_every_stop_from_active_disables_the_drive(graph, path):
    """deactivate, the shutdown transition, close (what sea_control.nodes.runner calls on
    SIGINT/SIGTERM) and a failed transition."""
    g = graph()
    _enabled(g)
    if path == "deactivate":
        assert g.node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    elif path == "shutdown":
        assert g.node.trigger_shutdown() == TransitionCallbackReturn.SUCCESS
    elif path == "close":
        g.node.close()
    else:
        def broken():
            raise RuntimeError("deactivate broke")
        g.node.do_deactivate = broken            # on_error takes over
        assert g.node.trigger_deactivate() == TransitionCallbackReturn.ERROR
    g.spin_until(lambda: _disabled(g.drive), timeout=2.0)   # (the drive thread's last frame)
    assert _disabled(g.drive), g.drive.summary()


def test_cleanup_without_a_run_disables_the_drive(graph):
    g = graph(autostart=False)
    assert g.node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    # bring-up's: SWITCHED ON, PRE-OPERATIONAL, no host heartbeat (the drive's consumer
    # starts at activate); the stop goes by SDO
    assert g.drive.state == "SWITCHED ON" and g.drive.nmt_state == 127
    assert g.drive._host_heard_at is None
    assert g.node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    g.spin_until(lambda: _disabled(g.drive), timeout=2.0)
    assert _disabled(g.drive), g.drive.summary()


def test_the_host_heartbeat_goes_on_between_runs_and_activate_restarts_the_drive(graph):
    g = graph(**{"cia402.drive_consumer_time_ms": 200})
    _enabled(g)
    assert g.node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    stopped_at = time.monotonic()
    g.spin_until(lambda: False, timeout=0.6)      # three consumer times, inactive
    assert g.drive._host_heard_at > stopped_at     # (the drive's clock is monotonic)
    assert g.drive.host_losses == 0 and _disabled(g.drive)
    assert g.node.driver.fault is None
    assert g.node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    n = len(g.ctrl.states)
    assert g.spin_until(lambda: g.drive.state == OPERATION_ENABLED and len(g.ctrl.states) > n
                        and g.ctrl.states[-1].valid)


@contextlib.contextmanager
def _driver_process_driving(ros, cfg, name, consumer_ms):
    """The can_driver executable (cia402 over udp_multicast) in a process of its own,
    the simulated drive serving the bus in this process and a test controller at a
    small torque; yields (the process, the drive) once the drive is enabled with
    torque. The drive's heartbeat consumer is ``consumer_ms``; its SYNC supervision
    5 s (a loaded host). On the way out the process is stopped if it still runs."""
    exe = installed_script("sea_control", "can_driver")
    group, port = "239.74.163.3", 44800 + random.Random(f"{os.getpid()}{name}").randrange(150)
    try:
        bus = can.Bus(interface="udp_multicast", channel=group, port=port, ignore_config=True)
    except (can.CanError, OSError) as err:
        pytest.skip(f"udp_multicast unusable here: {err}")
    drive = Cia402Drive(bus, 1, SeaPlant(cfg.plant, cfg.sample_time_s, simulator=cfg.simulator))
    drive.node.set_data(0x2005, 0, struct.pack("<H", 5000))   # a loaded host: no SYNC loss
    stop = threading.Event()
    thread = threading.Thread(target=drive.run, args=(stop,), daemon=True)
    thread.start()
    ns = f"/cia402_{name}_{os.getpid()}"
    proc = subprocess.Popen(
        [exe, "--ros-args", "--params-file", str(config_dir() / "sea.yaml"),
         "--params-file", str(config_dir() / "can.yaml"),
         "--params-file", str(config_dir() / "cia402.yaml"),
         "-p", "can.protocol:=cia402", "-p", "can.interface:=udp_multicast",
         "-p", f"can.channel:={group}", "-p", f"can.udp_port:={port}", "-r", f"__ns:={ns}",
         "-p", "safety.stop_watchdog_trips:=0", "-p", "safety.command_timeout_s:=0.5",
         "-p", "cia402.heartbeat_timeout_s:=5.0", "-p", "cia402.enable_timeout_s:=5.0",
         "-p", "cia402.boot_timeout_s:=20.0", "-p", f"cia402.drive_consumer_time_ms:={consumer_ms}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, ROS_DOMAIN_ID=str(ros)))
    ctrl = Controller(ns)
    ctrl.torque = 0.01
    try:
        try:
            deadline = time.monotonic() + 60.0
            while not (drive.state == OPERATION_ENABLED and drive.output_torque_nm != 0.0):
                # (communicate() only on an ended process: on a live one it waits for ever)
                assert proc.poll() is None, proc.communicate()
                assert time.monotonic() < deadline, \
                    f"the drive not enabled with torque within 60 s: {drive.summary()}"
                rclpy.spin_once(ctrl, timeout_sec=0.05)
        finally:
            ctrl.destroy_node()
        yield proc, drive
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=30)
        stop.set()
        thread.join(5.0)
        bus.shutdown()


@pytest.mark.slow   # the driver process imports rclpy and the stack: seconds on 2 cores
def test_sigint_of_the_driver_process_disables_the_drive(ros, cfg):
    """Ctrl-C of the can_driver executable (the runner's stop flag, then the node's
    close) leaves the drive, here in this process over udp_multicast, disabled."""
    with _driver_process_driving(ros, cfg, "sigint", consumer_ms=5000) as (proc, drive):
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
        time.sleep(0.2)                 # (the drive thread takes the last frames)
    assert proc.returncode == 0 and "Traceback" not in err, err[-2000:]
    assert _disabled(drive), drive.summary()
    assert drive.host_losses == 0


@pytest.mark.slow
def test_kill_9_of_the_driver_process_meets_the_drives_own_reaction(ros, cfg):
    """SIGKILL of the can_driver executable runs none of the host's stop: the drive's
    heartbeat consumer (0x1016:01, written at bring-up) misses the host for its time
    and the drive takes 0x6007's reaction by itself (the EDS default, 1: FAULT), EMCY
    0x8130, zero torque."""
    consumer_ms = 1000
    with _driver_process_driving(ros, cfg, "kill", consumer_ms=consumer_ms) as (proc, drive):
        assert drive.host_losses == 0 and drive._consumer()[1] == consumer_ms * 1e-3
        proc.kill()
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10 * consumer_ms * 1e-3
        while drive.host_losses == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        reacted = drive.summary()
    assert reacted["host_losses"] == 1, reacted
    assert drive.state == FAULT and drive.error_code == 0x8130, drive.summary()
    assert drive.output_torque_nm == 0.0
