"""Two can_driver nodes on one CAN bus in real time (docs/can.md, "Several actuators
on one bus"): node ids 1 and 2, the second under its namespace's ``knee``; both
simulated modules served by one process-side bus object (``DeviceGroup``). Each
actuator's commands reach only its module, each reports its own state; a third
driver for node id 1 on the same bus is refused at configure. A second or two of
real time; conditions awaited with generous deadlines, no timing assertions.
"""
import itertools
import os
import time

import pytest

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import can  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from sea_control.can.codec import SeaCodec  # noqa: E402
from sea_control.nodes.can_driver_node import CanDriverNode  # noqa: E402
from sea_control.topics import COMMAND, STATE, control_qos  # noqa: E402
from sea_msgs.msg import ActuatorState, MotorTorqueCommand  # noqa: E402
from sea_sim.sim.can_module import DeviceGroup, SimulatedModule  # noqa: E402
from sea_sim.sim.plant import SeaPlant  # noqa: E402

_names = itertools.count()
TORQUE = {1: 0.02, 2: -0.03}      # each actuator's own command [N m, motor side]


@pytest.fixture(scope="module")
def ros(new_domain_id):
    rclpy.init(domain_id=new_domain_id())
    yield
    rclpy.try_shutdown()


class Controller(Node):
    """Answers every state of its namespace's driver with ``torque``."""

    def __init__(self, namespace, torque):
        super().__init__(f"fake_controller_{next(_names)}", namespace=namespace)
        self.torque, self.states = torque, []
        self._pub = self.create_publisher(MotorTorqueCommand, COMMAND, control_qos())
        self.create_subscription(ActuatorState, STATE, self._on_state, control_qos())

    def _on_state(self, msg):
        self.states.append(msg)
        self._pub.publish(MotorTorqueCommand(seq=msg.seq, run_id=msg.run_id,
                                             controller_id=self.get_fully_qualified_name(),
                                             motor_torque=self.torque))


def _driver(namespace, channel, node_id, **extra):
    # the generous watchdog of test_can_driver_node.py: two drivers and two fake
    # controllers share one executor on a loaded machine
    params = {"can.interface": "virtual", "can.channel": channel, "can.node_id": node_id,
              "safety.command_timeout_s": 0.05, "safety.stop_watchdog_trips": 0, **extra}
    return CanDriverNode(namespace=namespace, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])


def test_two_drivers_on_one_bus_each_drive_only_their_module(ros, cfg):
    channel = f"several-{os.getpid()}-{time.monotonic_ns()}"
    root = f"/several_{os.getpid()}_{next(_names)}"
    namespaces = {1: root, 2: f"{root}/knee"}
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    modules = [SimulatedModule(bus, SeaCodec(n), SeaPlant(cfg.plant, cfg.sample_time_s,
                                                          simulator=cfg.simulator))
               for n in (1, 2)]
    group = DeviceGroup(bus, modules)
    ex = SingleThreadedExecutor()
    drivers, ctrls = {}, {}
    with group.serving():
        try:
            for n, ns in namespaces.items():
                drivers[n] = _driver(ns, channel, n)
                ctrls[n] = Controller(ns, TORQUE[n])
                ex.add_node(drivers[n])
                ex.add_node(ctrls[n])
            assert drivers[2].get_fully_qualified_name() == f"{root}/knee/can_driver"

            def applied(n):
                s = ctrls[n].states
                return s and s[-1].applied_motor_torque == pytest.approx(TORQUE[n], abs=1e-5)
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and not (
                    applied(1) and applied(2) and min(m.commands for m in modules) > 300):
                due = min(d.next_deadline() for d in drivers.values())
                ex.spin_once(timeout_sec=min(0.005, max(0.0, due - time.monotonic())))
                # a period brings four callbacks (two states, two commands): spin_once
                # takes one
                for _ in range(3):
                    ex.spin_once(timeout_sec=0.0)
                for d in drivers.values():
                    d.on_deadline()
            assert applied(1) and applied(2), [c.states[-1:] for c in ctrls.values()]
            # a third driver for node id 1 on this bus: refused at configure
            with pytest.raises(ValueError, match=r"configure failed: 'can.node_id': node id 1 "
                                                 r"on virtual:.* already held by the driver "
                                                 r"of node 1"):
                _driver(f"{root}/twin", channel, 1)
        finally:
            for n in list(drivers):
                drivers[n].close()
            for node in list(drivers.values()) + list(ctrls.values()):
                node.destroy_node()
            ex.shutdown()
    bus.shutdown()
    for n in (1, 2):
        # each module applied its own driver's torque and no other (the applied torque
        # is the module's, from its status frames): a torque commanded to one moved
        # only that one. (Zero while not armed, or when a late controller tripped the
        # watchdog: two drivers and two controllers share one executor here.)
        states = [s for s in ctrls[n].states if s.seq > 0]
        assert {s.run_id for s in states} == {states[-1].run_id}
        torques = {round(s.applied_motor_torque, 5) for s in states}
        assert TORQUE[n] in torques and torques <= {0.0, TORQUE[n]}, torques
        assert all(s.spring_torque == pytest.approx(5000.0 * s.deflection) for s in states)
    assert min(m.commands for m in modules) > 300
