"""The can_driver node: the plant node's topics and safety rules over a CAN bus.

In-process: the node on a python-can ``virtual`` channel, a SimulatedModule
serving that channel in a thread, and a test node playing the controller.
Conditions are awaited with generous deadlines (no timing assertions).
"""
import itertools
import math
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from shared_fixtures import installed_script

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import can  # noqa: E402
import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from lifecycle_msgs.srv import ChangeState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from sea_control.can.codec import CommandFrame, SeaCodec  # noqa: E402
from sea_control.can.driver import StateStatus  # noqa: E402
from sea_control.nodes.can_driver_node import CanDriverNode  # noqa: E402
from sea_control.nodes.runner import CONFIG_ERROR_EXIT  # noqa: E402
from sea_control.params import config_dir  # noqa: E402
from sea_control.topics import COMMAND, DIAGNOSTICS, STATE, control_qos  # noqa: E402
from sea_msgs.msg import ActuatorState, MotorTorqueCommand  # noqa: E402
from sea_sim.sim.can_module import FaultInjection, SimulatedModule  # noqa: E402
from sea_sim.sim.plant import SeaPlant  # noqa: E402

_channels = itertools.count()


@pytest.fixture(scope="module")
def ros(new_domain_id):
    """This module's ROS domain id, rclpy initialised on it."""
    domain_id = new_domain_id()
    rclpy.init(domain_id=domain_id)
    yield domain_id
    rclpy.try_shutdown()


class Controller(Node):
    """Answers every state with ``torque`` (None: stays silent), as the controller
    node does: the state's seq and run_id, its own controller_id."""

    def __init__(self, namespace="/"):
        super().__init__(f"fake_controller_{next(_channels)}", namespace=namespace)
        self.controller_id = self.get_fully_qualified_name()
        self.torque = 0.0
        self.states, self.diagnostics = [], []
        self._pub = self.create_publisher(MotorTorqueCommand, COMMAND, control_qos())
        self.create_subscription(ActuatorState, STATE, self._on_state, control_qos())
        # /diagnostics is global: keep only this graph's (other sessions may share the domain)
        self._driver_name = f"{namespace.rstrip('/')}/can_driver"
        self.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diagnostics, 10)
        self.reset = self.create_client(Trigger, f"{self._driver_name}/reset_fault")

    def _on_diagnostics(self, msg):
        if msg.status and msg.status[0].name == self._driver_name:
            self.diagnostics.append(msg)

    def _on_state(self, msg):
        self.states.append(msg)
        if self.torque is not None:
            self._pub.publish(MotorTorqueCommand(seq=msg.seq, run_id=msg.run_id,
                                                 controller_id=self.controller_id,
                                                 motor_torque=self.torque))


class Graph:
    def __init__(self, cfg, module=True, faults=FaultInjection(), **overrides):
        channel = f"node-test-{next(_channels)}-{time.monotonic_ns()}"
        # A generous watchdog: in one process on 2 shared cores the fake controller
        # answers up to ~15 samples late, and the watchdog also counts samples
        # (safety.CommandWatchdog), so the shipped 5 ms would hold zero torque here;
        # for the same reason its fresh share is low, and the starvation stop is off
        # (tested with a fixed period in test_can_driver.py).
        params = {"can.interface": "virtual", "can.channel": channel,
                  "safety.command_timeout_s": 0.05, "safety.stop_watchdog_trips": 0,
                  **overrides}
        # a namespace of its own: other sessions' graphs may share the ROS domain
        self.ns = f"/can_test_{os.getpid()}_{next(_channels)}"
        self.node = CanDriverNode(namespace=self.ns, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()])
        self.ctrl = Controller(self.ns)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.ex.add_node(self.ctrl)
        self.stop = threading.Event()
        self.module = None
        if module:
            bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
            plant = SeaPlant(cfg.plant, cfg.sample_time_s, simulator=cfg.simulator)
            self.module = SimulatedModule(bus, SeaCodec(1), plant, faults=faults)
            self.thread = threading.Thread(target=self.module.run, args=(self.stop,), daemon=True)
            self.thread.start()

    def spin_until(self, cond, timeout=10.0):
        """The loop of sea_control.nodes.runner: spin until the node's next
        deadline, then let it run its exchange."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            due = self.node.next_deadline()
            self.ex.spin_once(timeout_sec=min(0.01, max(0.0, due - time.monotonic())))
            self.node.on_deadline()
            if cond():
                return True
        return False

    def call_reset(self):
        assert self.ctrl.reset.wait_for_service(timeout_sec=5.0)
        future = self.ctrl.reset.call_async(Trigger.Request())
        assert self.spin_until(future.done)
        return future.result()

    def close(self):
        self.stop.set()
        if self.module is not None:
            self.thread.join(timeout=2.0)
            self.module.bus.shutdown()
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


def test_states_flow_and_commands_reach_the_module(graph):
    g = graph()
    g.ctrl.torque = 0.01
    assert g.spin_until(lambda: len(g.ctrl.states) > 200)
    # state 0 is resent (with the newest measurement) until a command answers it
    seqs = [s.seq for s in g.ctrl.states if s.seq > 0]
    assert all(b > a for a, b in zip(seqs, seqs[1:]))
    assert {s.run_id for s in g.ctrl.states} == {g.node.driver.run_id} != {0}
    answered = [s for s in g.ctrl.states if s.applied_motor_torque == pytest.approx(0.01)]
    assert answered and all(s.answered_command_seq < s.seq for s in answered)
    last = g.ctrl.states[-1]
    assert last.valid and last.spring_torque == pytest.approx(5000.0 * last.deflection)
    assert last.header.frame_id == "sea"


def test_silence_trips_the_watchdog_and_commands_revive_it(graph):
    g = graph()
    g.ctrl.torque = 0.01
    assert g.spin_until(lambda: len(g.ctrl.states) > 50)
    g.ctrl.torque = None
    stale = lambda: g.ctrl.states[-1].status & StateStatus.STALE_COMMAND \
        and g.ctrl.states[-1].applied_motor_torque == 0.0  # noqa: E731
    assert g.spin_until(stale)
    assert g.node.driver.guard.counts["watchdog_trips"] >= 1
    g.ctrl.torque = 0.02
    assert g.spin_until(lambda: g.ctrl.states[-1].applied_motor_torque == pytest.approx(0.02))
    g.ctrl.torque = math.nan
    assert g.spin_until(lambda: g.node.driver.guard.counts["nonfinite_commands"] > 10)


def test_limit_fault_latches_and_the_service_resets_it(graph):
    g = graph()
    g.ctrl.torque = 1.0          # winds the spring beyond 0.01 rad
    assert g.spin_until(lambda: g.ctrl.states and g.ctrl.states[-1].status & StateStatus.FAULT)
    assert not g.ctrl.states[-1].valid
    g.ctrl.torque = 0.0
    limit = g.node.params.deflection_limit_rad
    assert g.spin_until(lambda: abs(g.ctrl.states[-1].deflection) < 0.5 * limit)
    reply = g.call_reset()
    assert reply.success and "cleared" in reply.message
    assert g.spin_until(lambda: g.ctrl.states[-1].valid
                        and not g.ctrl.states[-1].status & StateStatus.FAULT)
    reply = g.call_reset()
    assert reply.success and reply.message == "no fault latched"


def test_a_latched_fault_is_reported_at_once_not_at_the_next_report(graph):
    """The 1 Hz report stopped: the ERROR of a latch still reaches /diagnostics, from
    the period that latched it."""
    g = graph()
    for t in g.node.timers:
        if t.timer_period_ns == 1_000_000_000:   # the 1 Hz diagnostics report
            t.cancel()
    g.ctrl.torque = 1.0          # winds the spring beyond the module's limit
    error = lambda: any(d.status[0].level == DiagnosticStatus.ERROR  # noqa: E731
                        for d in g.ctrl.diagnostics)
    assert g.spin_until(lambda: g.node.driver.fault is not None)
    assert g.spin_until(error, timeout=2.0), [d.status[0].message for d in g.ctrl.diagnostics]


class UnpluggedBus(can.BusABC):
    """What an unplugged SocketCAN adapter's socket does: every send and receive fails
    (ENODEV)."""

    def __init__(self, real):
        self.real = real
        super().__init__(channel=None)

    def send(self, msg, timeout=None):
        raise can.CanOperationError("Failed to transmit: [Errno 19] No such device", 19)

    def _recv_internal(self, timeout):
        raise can.CanOperationError("Failed to receive: [Errno 19] No such device", 19)

    def shutdown(self):
        self.real.shutdown()
        super().shutdown()


def test_a_lost_adapter_latches_is_reported_and_the_reset_reconnects(graph):
    g = graph(**{"can.reopen_after_errors": 0})   # only the reset reopens the bus
    g.ctrl.torque = 0.01
    assert g.spin_until(lambda: g.module.plant.applied_torque == pytest.approx(0.01))
    driver = g.node.driver
    driver.bus = UnpluggedBus(driver.bus)
    heard = g.module.commands
    error = lambda: any(d.status[0].level == DiagnosticStatus.ERROR  # noqa: E731
                        and "bus down" in d.status[0].message for d in g.ctrl.diagnostics)
    assert g.spin_until(error, timeout=5.0)
    assert driver.fault and "No such device" in driver.fault
    assert g.node.driver is driver and g.module.commands == heard   # alive, nothing sent
    seen = len(g.ctrl.states)
    reply = g.call_reset()
    assert reply.success and "reopened" in reply.message
    assert g.spin_until(lambda: g.module.commands > heard + 20 and len(g.ctrl.states) > seen
                        and g.ctrl.states[-1].valid)
    assert g.module.plant.applied_torque == pytest.approx(0.01)
    assert not isinstance(driver.bus, UnpluggedBus) and driver.stats.bus_reopens == 1


def test_accepted_and_refused_resets_in_any_order_keep_the_node(graph):
    """rclpy refuses a second severity at one log call site: an accepted reset then a
    refused one (or the reverse) once raised inside the service and ended the node."""
    import types

    from std_srvs.srv import Trigger
    g = graph()
    real = g.node.driver
    answers = iter([(True, "cleared"), (False, "refused"), (True, "cleared"), (False, "x")])
    g.node.driver = types.SimpleNamespace(reset=lambda: next(answers))
    try:
        got = [g.node._on_reset(Trigger.Request(), Trigger.Response()).success
               for _ in range(4)]
    finally:
        g.node.driver = real
    assert got == [True, False, True, False]


def test_parameters_are_checked_at_run_time(graph):
    g = graph(module=False)
    bad = {"can.deflection_limit_rad": (0.5, "DBC deflection range"),
           "safety.command_timeout_s": (-1.0, "out of range"),   # the descriptor's range
           "can.max_delay_s": (0.0005, "at least one period"),   # the driver's rule
           "can.status_timeout_s": (0.0, "must be > 0.0"),       # strict bound: our check
           "can.node_id": (3, "read-only"),
           "can.response_timeout_s": (0.002, "below the sample time"),
           "can.backoff_initial_s": (0.9, "must not exceed")}  # backoff_max_s is 0.5
    for name, (value, why) in bad.items():
        result = g.node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and why in result.reason, (name, result.reason)
    # the watchdog's timeout is the stack's (one value for the plant and the driver)
    result = g.node.set_parameters([Parameter("safety.command_timeout_s", value=0.01)])[0]
    assert result.successful and g.node.driver.watchdog.timeout_s == 0.01
    result = g.node.set_parameters([Parameter("safety.spring_torque_limit_nm", value=20.0)])[0]
    assert result.successful and g.node.driver.envelope.limit_nm == 20.0


def test_diagnostics_report_a_missing_module(graph):
    g = graph(module=False)
    assert g.spin_until(lambda: g.ctrl.diagnostics, timeout=5.0)
    status = g.ctrl.diagnostics[-1].status[0]
    assert status.level == DiagnosticStatus.ERROR and "module lost" in status.message
    assert status.hardware_id.startswith("virtual:") and status.hardware_id.endswith("node1")
    keys = {kv.key for kv in status.values}
    assert {"bus_state", "tx_frames_total", "rate_hz", "latency_p99_us"} <= keys


def _diagnostic(g, cond, timeout=15.0):
    """The first diagnostics status (after now) that satisfies ``cond``, else None."""
    seen = len(g.ctrl.diagnostics)
    found = []

    def check():
        for msg in g.ctrl.diagnostics[seen:]:
            if cond(msg.status[0]):
                found.append(msg.status[0])
                return True
        return False
    g.spin_until(check, timeout=timeout)
    return found[0] if found else None


def test_a_lossy_module_is_reported_at_warn(graph):
    g = graph(faults=FaultInjection(drop_probability=0.05, seed=2))
    g.ctrl.torque = 0.0
    status = _diagnostic(g, lambda st: "samples lost" in st.message)
    assert status is not None, [m.status[0].message for m in g.ctrl.diagnostics]
    assert status.level == DiagnosticStatus.WARN


def test_a_second_controller_is_ignored_and_reported_at_error(graph):
    g = graph()
    g.ctrl.torque = 0.01
    assert g.spin_until(lambda: g.ctrl.states and
                        g.ctrl.states[-1].applied_motor_torque == pytest.approx(0.01))
    other = Controller(g.ns)
    other.torque = 0.03
    g.ex.add_node(other)
    try:
        status = _diagnostic(g, lambda st: st.level == DiagnosticStatus.ERROR)
        assert status is not None
        assert "other writers" in status.message or "2 publishers" in status.message
        # the ERROR can come from the second publisher alone (its discovery), before
        # the driver has taken one of its commands: wait for those to be counted
        assert g.spin_until(lambda: g.node.driver.guard.counts["other_writer_commands"] > 0)
        values = {kv.key: kv.value for kv in status.values}
        assert values["following"] == g.ctrl.controller_id
        assert other.states and other.states[-1].controller_id == g.ctrl.controller_id
        # the motor kept the owner's torque throughout
        assert all(s.applied_motor_torque in (0.0, pytest.approx(0.01))
                   for s in g.ctrl.states)
    finally:
        g.ex.remove_node(other)
        other.destroy_node()


def test_a_second_command_publisher_alone_is_an_error(graph):
    """Even before it sends anything: count_publishers(command) > 1."""
    g = graph()
    g.ctrl.torque = 0.01
    assert g.spin_until(lambda: g.ctrl.states and
                        g.ctrl.states[-1].applied_motor_torque == pytest.approx(0.01))
    other = Controller(g.ns)
    other.torque = None                  # silent: only its publisher is there
    g.ex.add_node(other)
    try:
        status = _diagnostic(g, lambda st: st.level == DiagnosticStatus.ERROR)
        assert status is not None and "2 publishers on the command topic" in status.message
        assert g.node.driver.guard.counts["other_writer_commands"] == 0
    finally:
        g.ex.remove_node(other)
        other.destroy_node()


class Spy:
    """Every command frame on the channel, drained on demand."""

    def __init__(self, channel):
        self.bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.codec = SeaCodec(1)

    def frames(self):
        out = []
        while (msg := self.bus.recv(0.0)) is not None:
            frame = self.codec.decode(msg)
            if isinstance(frame, CommandFrame):
                out.append((frame.enable, frame.motor_torque_nm))
        return out


def test_lifecycle_transitions_by_hand_zero_torque_outside_active(graph):
    g = graph(autostart=False)
    spy = Spy(g.node.params.channel)
    g.ctrl.torque = 0.01
    try:
        assert g.node.lifecycle_state == "unconfigured" and g.node.driver is None
        g.spin_until(lambda: False, timeout=0.2)
        assert spy.frames() == [] and g.ctrl.states == []
        # configure through the service, as a lifecycle manager would
        change = g.ctrl.create_client(ChangeState, f"{g.ns}/can_driver/change_state")
        assert change.wait_for_service(timeout_sec=5.0)
        req = ChangeState.Request()
        req.transition.label = "configure"
        future = change.call_async(req)
        assert g.spin_until(future.done) and future.result().success
        assert g.node.lifecycle_state == "inactive" and g.node.driver is not None
        g.spin_until(lambda: False, timeout=0.2)
        assert spy.frames() == [] and g.ctrl.states == []    # bus open, nothing sent
        runs = []
        for _ in range(2):                                   # activate twice: two runs
            assert g.node.trigger_activate() == TransitionCallbackReturn.SUCCESS
            runs.append(g.node.driver.run_id)
            # the command must be on the bus: a state of the new run reporting 0.01
            # applied is not enough, since the module's answer to the last run's first
            # zero frame (0.01 over the period before it) may arrive after activate
            sent = []
            assert g.spin_until(lambda: sent.extend(spy.frames())
                                or (True, pytest.approx(0.01)) in sent
                                and g.ctrl.states[-1].run_id == runs[-1]
                                and g.ctrl.states[-1].answered_command_seq > 0
                                and g.ctrl.states[-1].applied_motor_torque
                                == pytest.approx(0.01))
            spy.frames()                                     # (drained)
            assert g.node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
            assert spy.frames() == [(False, 0.0)] * 3        # at once, and only those
            assert g.spin_until(lambda: g.module.plant.applied_torque == 0.0)
            states_out = g.node.driver.stats.states
            g.spin_until(lambda: False, timeout=0.2)   # (states in flight arrive)
            n_states = len(g.ctrl.states)
            g.spin_until(lambda: False, timeout=0.2)
            assert spy.frames() == [] and len(g.ctrl.states) == n_states
            assert g.node.driver.stats.states == states_out   # the exchange stopped
            assert g.module.plant.applied_torque == 0.0
        assert runs[0] != runs[1] and 0 not in runs
        assert g.node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        assert g.node.lifecycle_state == "unconfigured" and g.node.driver is None
        status = _diagnostic(g, lambda st: True, timeout=5.0)
        assert status.level == DiagnosticStatus.WARN and "unconfigured" in status.message
    finally:
        spy.bus.shutdown()


def test_an_error_in_a_transition_zeroes_the_torque_and_closes_the_bus(graph):
    g = graph()
    spy = Spy(g.node.params.channel)
    g.ctrl.torque = 0.01
    try:
        assert g.spin_until(lambda: g.ctrl.states and
                            g.ctrl.states[-1].applied_motor_torque == pytest.approx(0.01))
        driver = g.node.driver

        def broken():
            raise RuntimeError("deactivate broke")
        g.node.do_deactivate = broken            # the hook fails: on_error takes over
        spy.frames()
        assert g.node.trigger_deactivate() == TransitionCallbackReturn.ERROR
        assert spy.frames() == [(False, 0.0)] * 3
        assert g.node.lifecycle_state == "unconfigured" and g.node.driver is None
        assert not driver.running and "deactivate broke" in g.node.last_transition_error
    finally:
        spy.bus.shutdown()


def test_bad_startup_parameters_are_refused(ros):
    with pytest.raises(Exception, match="node_id"):
        CanDriverNode(parameter_overrides=[Parameter("can.interface", value="virtual"),
                                           Parameter("can.node_id", value=0)])
    with pytest.raises(ValueError, match="response_timeout_s"):
        CanDriverNode(parameter_overrides=[Parameter("can.interface", value="virtual"),
                                           Parameter("can.response_timeout_s", value=0.005)])


def test_console_script_refuses_a_bad_params_file(tmp_path):
    bad = tmp_path / "can.yaml"
    bad.write_text((config_dir() / "can.yaml").read_text().replace("torque_limit_nm: 10.0",
                                                                 "torque_limit_nm: -1.0"))
    proc = subprocess.run([sys.executable, "-m", "sea_control.nodes.can_driver_node",
                           "--ros-args", "--params-file", str(config_dir() / "sea.yaml"),
                           "--params-file", str(bad), "-p", "can.interface:=virtual"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == CONFIG_ERROR_EXIT and "torque_limit_nm" in proc.stderr




def test_console_scripts_run_over_udp_multicast_and_stop_cleanly(ros, tmp_path):
    """can_module and can_driver as the installed executables, two processes on
    loopback multicast; states reach this process; SIGINT ends both cleanly."""
    port = 44300 + os.getpid() % 500
    bus_args = ["--interface", "udp_multicast", "--channel", "239.74.163.2", "--port", str(port)]
    try:
        probe = can.Bus(interface="udp_multicast", channel="239.74.163.2", port=port,
                        ignore_config=True)
        probe.shutdown()
    except (can.CanError, OSError) as err:
        pytest.skip(f"udp_multicast unusable here: {err}")
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros))
    # a namespace of its own: a graph of another session on the same domain id must
    # not pass for this driver's states
    ns = f"/can_cli_{os.getpid()}"
    module = subprocess.Popen([installed_script("sea_sim", "can_module"), *bus_args],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    driver = subprocess.Popen(
        [installed_script("sea_control", "can_driver"), "--ros-args",
         "--params-file", str(config_dir() / "sea.yaml"),
         "--params-file", str(config_dir() / "can.yaml"),
         "-p", "can.interface:=udp_multicast", "-p", "can.channel:=239.74.163.2",
         "-p", f"can.udp_port:={port}", "-r", f"__ns:={ns}",
         # the listener answers when this process gets round to it, not every period:
         # the starvation stop would latch (it is tested in test_can_driver.py)
         "-p", "safety.stop_watchdog_trips:=0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    listener = Controller(ns)    # answers with zero torque
    try:
        deadline = time.monotonic() + 30.0
        while len(listener.states) < 200 and time.monotonic() < deadline:
            assert driver.poll() is None and module.poll() is None
            rclpy.spin_once(listener, timeout_sec=0.05)
        assert len(listener.states) >= 200
        assert all(s.valid for s in listener.states[-100:])
    finally:
        listener.destroy_node()
        for proc in (driver, module):
            proc.send_signal(signal.SIGINT)
        outputs = [proc.communicate(timeout=15) for proc in (driver, module)]
    assert driver.returncode == 0 and "Traceback" not in outputs[0][1], outputs[0][1][-2000:]
    assert module.returncode == 0 and '"commands"' in outputs[1][0]
