"""Two can_driver nodes on one CAN bus in real time (docs/can.md, "Several actuators
on one bus"): node ids 1 and 2, the second under its namespace's ``knee``; both
simulated devices served by one process-side bus object (``DeviceGroup``, what
``--node-id 1,2`` of sea_sim.sim.can_module and sea_sim.sim.cia402_drive serves).
DBC modules: each actuator's commands reach only its module, each reports its own
state; a third driver for node id 1 on the same bus is refused at configure. CiA
402 drives, each driver its own host node id and SYNC: both armed, each drive
answering only its own driver's SYNCs and applying only its torque, both disabled
by the stop. A few seconds of real time; conditions awaited with generous
deadlines, no timing assertions.

On python-can's ``virtual`` channel, in this process: ``udp_multicast`` reaches the
drives of another process, but its datagrams leave by the machine's multicast
route (not the loopback interface), which a test may not use.
"""
import itertools
import os
import struct
import time

import pytest

pytestmark = pytest.mark.ros

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

import can  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from sea_control.can.codec import SeaCodec  # noqa: E402
from sea_control.can.cia402_state import OPERATION_ENABLED, SWITCH_ON_DISABLED, \
    state_of  # noqa: E402
from sea_control.nodes import runner  # noqa: E402
from sea_control.nodes.can_driver_node import CanDriverNode  # noqa: E402
from sea_control.topics import COMMAND, STATE, control_qos  # noqa: E402
from sea_msgs.msg import ActuatorState, MotorTorqueCommand  # noqa: E402
from sea_sim.sim.can_module import DeviceGroup, SimulatedModule  # noqa: E402
from sea_sim.sim.cia402_drive import Cia402Drive  # noqa: E402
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


def _spin(ex, drivers, until, timeout_s=10.0) -> bool:
    """Spin the drivers' exchanges and the executor until ``until()`` or the timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not until():
        due = min(d.next_deadline() for d in drivers.values())
        ex.spin_once(timeout_sec=min(0.005, max(0.0, due - time.monotonic())))
        # a period brings four callbacks (two states, two commands): spin_once takes one
        for _ in range(3):
            ex.spin_once(timeout_sec=0.0)
        for d in drivers.values():
            d.on_deadline()
    return until()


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
            _spin(ex, drivers, lambda: applied(1) and applied(2)
                  and min(m.commands for m in modules) > 300)
            assert applied(1) and applied(2), [c.states[-1:] for c in ctrls.values()]
            # a third driver for node id 1 on this bus: refused at configure
            with pytest.raises(ValueError, match=r"configure failed: 'can.node_id': node id 1 "
                                                 r"on virtual:.* already held by the driver "
                                                 r"of node 1"):
                _driver(f"{root}/twin", channel, 1)
        finally:
            _tear_down(drivers, ctrls, ex)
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


def _disabled(drive) -> bool:
    """As a stop leaves a drive: SWITCH ON DISABLED, no torque, NMT pre-operational."""
    return (state_of(drive._measured()[(0x6041, 0)]) == SWITCH_ON_DISABLED
            and drive.output_torque_nm == 0.0 and drive.nmt_state == 127)


# each CiA 402 driver its own host node id and SYNC (0x500 + node id: docs/can.md)
OWN = {1: {}, 2: {"cia402.host_node_id": 126, "cia402.sync_cob_id": 0x502}}


def _cia402_drives(cfg, channel):
    """(bus, {node id: simulated drive}) for the drivers of OWN."""
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    drives = {n: Cia402Drive(bus, n, SeaPlant(cfg.plant, cfg.sample_time_s,
                                              simulator=cfg.simulator)) for n in (1, 2)}
    for n, drive in drives.items():
        # as the drive's own tool would set them: its SYNC loss timeout (0x2005), generous
        # as the timeouts below (two drivers, two controllers and the drives' thread on 2
        # shared cores; test_cia402_node.py), and its heartbeat consumer (0x1016:01) on its
        # own host, what it watches until its driver's bring-up writes the driver's own.
        # (The EDS's default watches host 127: drive 2 would take driver 1's heartbeat for
        # its host's; docs/can.md, a distinct host node id per driver.)
        drive.node.set_data(0x2005, 0, struct.pack("<H", 2000))
        host = OWN[n].get("cia402.host_node_id", 127)
        drive.node.set_data(0x1016, 1, struct.pack("<I", host << 16 | 2000))
    return bus, drives


def _tear_down(drivers: dict, ctrls: dict, ex) -> None:
    """Each driver's stop (zero torque, disabled), then every node and the executor."""
    for d in drivers.values():
        d.close()
    for node in list(drivers.values()) + list(ctrls.values()):
        node.destroy_node()
    ex.shutdown()


def _cia402_driver(namespace, channel, node_id):
    # generous timeouts, the drive's consumer time (0x1016:01, from activate on) among
    # them: two drivers, two controllers and the drives' thread share 2 loaded cores
    consumer = {"cia402.drive_consumer_time_ms": 2000}
    return _driver(namespace, channel, node_id, **{
        "can.protocol": "cia402", "cia402.heartbeat_timeout_s": 2.0,
        "cia402.enable_timeout_s": 2.0, "cia402.boot_timeout_s": 1.0, **consumer,
        **OWN.get(node_id, {})})


def test_two_cia402_drivers_on_one_bus_each_drive_only_their_drive(ros, cfg):
    channel = f"several-cia402-{os.getpid()}-{time.monotonic_ns()}"
    root = f"/several_cia402_{os.getpid()}_{next(_names)}"
    namespaces = {1: root, 2: f"{root}/knee"}
    bus, drives = _cia402_drives(cfg, channel)
    ex = SingleThreadedExecutor()
    drivers, ctrls = {}, {}
    with DeviceGroup(bus, drives.values()).serving():
        try:
            for n, ns in namespaces.items():
                drivers[n] = _cia402_driver(ns, channel, n)
                ctrls[n] = Controller(ns, TORQUE[n])
                ex.add_node(drivers[n])
                ex.add_node(ctrls[n])
            assert [drives[n].sync_cob_id for n in (1, 2)] == [0x080, 0x502]

            def running(n):
                return (drives[n].state == OPERATION_ENABLED and drives[n].syncs > 300
                        and drives[n].output_torque_nm == pytest.approx(TORQUE[n], abs=1e-3))
            assert _spin(ex, drivers, lambda: running(1) and running(2)), \
                [d.summary() for d in drives.values()]
            # the plants moved apart (torques of opposite signs): neither took the other's
            assert drives[1].plant.deflection * drives[2].plant.deflection < 0
            cores = {n: d.driver for n, d in drivers.items()}   # (close releases them)
            for d in drivers.values():
                assert d.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
            assert _spin(ex, drivers, lambda: all(_disabled(d) for d in drives.values()),
                         timeout_s=2.0), [d.summary() for d in drives.values()]
        finally:
            _tear_down(drivers, ctrls, ex)
    bus.shutdown()
    for n in (1, 2):
        driver, drive = cores[n], drives[n]
        # each drive answered only its own driver's SYNCs: taking the other's too it
        # would have answered about twice as many as its driver sent
        assert 300 < drive.syncs <= driver.stats.sync_frames, (drive.syncs, driver.stats)
        assert driver.guard.counts["arms"] == 1     # armed by its own controller, once
        # no frame of the other host taken for its own (a TPDO set answering late may
        # count as a duplicate answer in real time: not a fault unless three in a row)
        assert driver.stats.other_host_frames == 0 and driver.fault is None, driver.fault
        assert driver.stats.foreign_frames > 0      # while the other's frames were there
        # its states applied its own torque and no other, in one run
        states = [s for s in ctrls[n].states if s.seq > 0]
        assert {s.run_id for s in states} == {states[-1].run_id}
        torques = {round(s.applied_motor_torque, 3) for s in states}
        assert TORQUE[n] in torques and torques <= {0.0, TORQUE[n]}, torques
        assert _disabled(drive), drive.summary()


def test_a_group_configures_every_cia402_driver_before_it_activates_the_first(ros, cfg):
    """Two drivers made the way ``ros2 run sea_control group`` makes them
    (runner.start_nodes): the second's configure (its blocking bring-up) runs while
    the first is only configured, then both are activated, in their order."""
    channel = f"several-start-{os.getpid()}-{time.monotonic_ns()}"
    root = f"/several_start_{os.getpid()}_{next(_names)}"
    bus, drives = _cia402_drives(cfg, channel)
    nodes, seen = [], []

    def factory(ns, node_id):
        def make():
            # what the nodes made before this one are while this one is made (and so
            # configured, autostart being true)
            seen.append([n.lifecycle_state for n in nodes])
            nodes.append(_cia402_driver(ns, channel, node_id))
            return nodes[-1]
        return make
    with DeviceGroup(bus, drives.values()).serving():
        started = []
        try:
            started = runner.start_nodes([factory(root, 1), factory(f"{root}/knee", 2)])
            assert started == nodes
            assert seen == [[], ["inactive"]]
            assert [n.lifecycle_state for n in nodes] == ["active", "active"]
            assert all(n.driver.running and n.driver.fault is None for n in nodes)
        finally:
            for n in started:
                n.close()
                n.destroy_node()
    bus.shutdown()
    assert all(_disabled(d) for d in drives.values()), [d.summary() for d in drives.values()]


def test_a_group_of_cia402_drivers_starts_no_consumer_before_its_activate(ros, cfg):
    """Two drivers made as the group makes them (runner.start_nodes): configure sends no
    host heartbeat, so the first drive's consumer (0x1016:01) is not running while the
    second driver's bring-up holds the process (what lets the default
    cia402.drive_consumer_time_ms hold there: checked by state, not by time); activate
    starts both, and both track with no host lost (no EMCY 0x8130, no FAULT), under
    a generous consumer time, since the suite's load may stall this process."""
    channel = f"several-default-{os.getpid()}-{time.monotonic_ns()}"
    root = f"/several_default_{os.getpid()}_{next(_names)}"
    namespaces = {1: root, 2: f"{root}/knee"}
    bus, drives = _cia402_drives(cfg, channel)
    nodes, first_drive = [], []

    def factory(node_id):
        def make():
            if nodes:      # the first driver is configured, not yet activated
                first_drive.append((drives[1].nmt_state, drives[1]._host_heard_at))
            nodes.append(_cia402_driver(namespaces[node_id], channel, node_id))
            return nodes[-1]
        return make
    ex = SingleThreadedExecutor()
    ctrls, started = {}, []
    with DeviceGroup(bus, drives.values()).serving():
        try:
            started = runner.start_nodes([factory(1), factory(2)])
            # while the second driver was configured: drive 1 PRE-OPERATIONAL, its
            # consumer not started (no host heartbeat heard)
            assert first_drive == [(127, None)]
            assert [d.nmt_state for d in drives.values()] == [5, 5]
            drivers = dict(zip(namespaces, started))
            for n, ns in namespaces.items():
                ctrls[n] = Controller(ns, TORQUE[n])
                ex.add_node(drivers[n])
                ex.add_node(ctrls[n])

            def running(n):
                return (drives[n].state == OPERATION_ENABLED and drives[n].syncs > 100
                        and drives[n].output_torque_nm == pytest.approx(TORQUE[n], abs=1e-3))
            assert _spin(ex, drivers, lambda: running(1) and running(2)), \
                [d.summary() for d in drives.values()]
            cores = [d.driver for d in started]
        finally:
            for n in started:
                n.close()
            for node in started + list(ctrls.values()):
                node.destroy_node()
            ex.shutdown()
    bus.shutdown()
    for driver, drive in zip(cores, drives.values()):
        assert drive.host_losses == 0 and drive.emcys == 0, drive.summary()
        assert driver.fault is None and driver.last_emcy is None, driver.fault
        assert _disabled(drive), drive.summary()


def test_a_group_whose_second_driver_is_refused_stops_the_first(ros, cfg):
    """The group's start-up error: one ValueError naming the refused driver, and the
    driver already configured (its drive brought up, SWITCHED ON) stopped, its drive
    disabled, before the process goes on to report it."""
    channel = f"several-refused-{os.getpid()}-{time.monotonic_ns()}"
    root = f"/several_refused_{os.getpid()}_{next(_names)}"
    bus, drives = _cia402_drives(cfg, channel)
    with DeviceGroup(bus, drives.values()).serving():
        with pytest.raises(runner.StartFailed) as failed:
            runner.start_nodes([lambda: _cia402_driver(root, channel, 1),
                                lambda: _cia402_driver(f"{root}/twin", channel, 1)])
        # (the drives' thread still serving: the stop's quick stop was answered)
        first_disabled = _disabled(drives[1])
    bus.shutdown()
    assert failed.value.index == 1
    assert isinstance(failed.value.cause, ValueError)
    assert "configure failed: 'can.node_id': node id 1" in str(failed.value.cause)
    assert first_disabled, drives[1].summary()
