"""The can_driver node with ``can.protocol: cia402``: the same topics and safety rules
in front of a CANopen drive.

In-process: the node on a python-can ``virtual`` channel, the simulated CiA 402
drive (sea_sim.sim.cia402_drive) serving that channel in a thread, and a test node
playing the controller. Conditions are awaited with generous deadlines (no
timing assertions).
"""
import itertools
import os
import threading
import time

import pytest

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import can  # noqa: E402
import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from sea_control.can.cia402_state import FAULT, OPERATION_ENABLED  # noqa: E402
from sea_control.can.driver import StateStatus  # noqa: E402
from sea_control.nodes.can_driver_node import CanDriverNode  # noqa: E402
from sea_control.topics import COMMAND, DIAGNOSTICS, STATE, control_qos  # noqa: E402
from sea_msgs.msg import ActuatorState, MotorTorqueCommand  # noqa: E402
from sea_sim.sim.cia402_drive import Cia402Drive, DriveFaults  # noqa: E402
from sea_sim.sim.plant import SeaPlant  # noqa: E402

_names = itertools.count()


@pytest.fixture(scope="module")
def ros(new_domain_id):
    rclpy.init(domain_id=new_domain_id())
    yield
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
    def __init__(self, cfg, drive=True, faults=DriveFaults(), **overrides):
        channel = f"cia402-node-{next(_names)}-{time.monotonic_ns()}"
        # generous timeouts: one process on 2 shared cores answers late (see
        # test_can_driver_node.py, also why the starvation stop is off); the fault paths
        # have their fast tests in test_cia402_drive
        params = {"can.protocol": "cia402", "can.interface": "virtual", "can.channel": channel,
                  "safety.command_timeout_s": 0.05, "safety.stop_watchdog_trips": 0,
                  "cia402.heartbeat_timeout_s": 2.0,
                  "cia402.enable_timeout_s": 2.0, "cia402.boot_timeout_s": 1.0, **overrides}
        self.stop = threading.Event()
        self.drive = None
        if drive:
            bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
            plant = SeaPlant(cfg.plant, cfg.sample_time_s, simulator=cfg.simulator)
            self.drive = Cia402Drive(bus, 1, plant, faults=faults)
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
    assert not g.ctrl.states[-1].valid and g.drive.plant.applied_torque == 0.0
    assert g.ctrl.reset.wait_for_service(timeout_sec=5.0)
    future = g.ctrl.reset.call_async(Trigger.Request())
    assert g.spin_until(future.done)
    assert future.result().success, future.result().message
    assert g.spin_until(lambda: g.drive.state == OPERATION_ENABLED and g.ctrl.states[-1].valid)


def test_no_drive_fails_configure_with_the_reason(ros, cfg):
    # autostart: the runner prints this as one line and exits 2
    with pytest.raises(ValueError, match="configure failed: node 1: no boot-up message"):
        Graph(cfg, drive=False)
