"""Several actuators on one CAN bus, one driver each (docs/can.md, "Several actuators
on one bus"): in lockstep on a python-can ``virtual`` channel, the DBC modules and
the CiA 402 drives of node ids 1 and 2 each take only their own driver's commands
and report their own state; a node id held twice is refused.
"""
import dataclasses
import math

import can
import pytest

from sea_control.can.bus_claims import bus_name
from sea_control.can.cia402_config import load_cia402_config
from sea_control.can.codec import CommandFrame, SeaCodec
from sea_control.can.config import load_can_config
from sea_control.can.driver import CanDriver
from sea_sim.sim.can_lockstep import SimClock, virtual_bus
from sea_sim.sim.can_module import DeviceGroup, SimulatedModule
from sea_sim.sim.cia402_drive import virtual_cia402_bus
from sea_sim.sim.plant import SeaPlant

N = 200


def _torques(node_id, k):
    """Each actuator its own torque profile [N m, motor side]: node 1 a sine, node 2
    a constant of the other sign, so a frame taken by the wrong module shows."""
    return 0.05 * math.sin(0.05 * k) if node_id == 1 else -0.03


def _run(drivers, group, clock, dt, n=N):
    """n periods of every driver commanding its own profile; the records of each."""
    records = {d.codec.node_id: list(d.poll(0.0)) for d in drivers}
    for k in range(1, n + 1):
        clock.t = k * dt
        for d in drivers:
            last = records[d.codec.node_id][-1] if records[d.codec.node_id] else None
            d.command(last.seq if last else 0, _torques(d.codec.node_id, k))
            d.tick()
        group.process_pending()
        for d in drivers:
            records[d.codec.node_id] += d.poll(0.0)
    return records


def _check_each_its_own(drivers, devices, records, torque_lsb, deflection_lsb):
    """Each driver's states are its own device's, driven by its own commands only: a
    state per period, each (once the device is enabled) applying this driver's torque
    of that period, the last one the device's deflection; no frame of another host
    and no second answer seen, while the other actuator's frames were there."""
    for d, device in zip(drivers, devices):
        node = d.codec.node_id
        assert d.fault is None, d.fault
        recs = records[node]
        assert len(recs) == N + 1 and all(r.valid for r in recs)
        for k, r in enumerate(recs[-N // 2:], start=N + 1 - N // 2):
            assert r.applied_motor_torque == pytest.approx(_torques(node, k), abs=torque_lsb)
        assert recs[-1].deflection == pytest.approx(device.plant.deflection,
                                                    abs=deflection_lsb)
        assert d.stats.other_host_frames == 0 and d.stats.duplicate_answers == 0
        assert d.stats.foreign_frames > 0
    a, b = devices
    # the plants moved apart (torques of opposite signs): neither took the other's
    assert a.plant.deflection * b.plant.deflection < 0


def test_two_dbc_modules_on_one_bus_each_follow_only_their_driver(cfg):
    drivers, group, clock = virtual_bus(cfg, [1, 2])
    try:
        for m in group.devices:
            m.boot()
        records = _run(drivers, group, clock, cfg.sample_time_s)
        assert [m.commands for m in group.devices] == [N, N]
        _check_each_its_own(drivers, group.devices, records, torque_lsb=1e-5,
                            deflection_lsb=1e-8)
    finally:
        for d in drivers:
            d.close()
        group.bus.shutdown()


def test_two_cia402_drives_on_one_bus_each_follow_only_their_driver(cfg):
    cia = load_cia402_config()
    # each driver its own host node id and SYNC COB-ID (0x500 + node id: RPDO4's
    # default, unused by the mapping)
    actuators = [(1, cia), (2, dataclasses.replace(cia, host_node_id=126, sync_cob_id=0x502))]
    drivers, group, clock = virtual_cia402_bus(cfg, actuators)
    try:
        assert [d.sync_cob_id for d in group.devices] == [0x080, 0x502]
        records = _run(drivers, group, clock, cfg.sample_time_s)
        # one SYNC each per period: neither drive stepped on the other's
        assert [d.syncs for d in group.devices] == [N, N]
        _check_each_its_own(drivers, group.devices, records,
                            torque_lsb=drivers[0].codec.units.torque_nm_per_unit,
                            deflection_lsb=1.0 / cia.second_encoder_increments_per_rad)
    finally:
        for d in drivers:
            d.close()
        group.bus.shutdown()


def test_a_cia402_sync_or_host_node_id_held_twice_is_refused(cfg):
    cia = load_cia402_config()
    with pytest.raises(ValueError, match=r"'cia402.sync_cob_id': COB-ID 0x080 .* already "
                                         r"held by the driver of node 1"):
        virtual_cia402_bus(cfg, [(1, cia), (2, dataclasses.replace(cia, host_node_id=126))],
                           bring_up=False)
    with pytest.raises(ValueError, match=r"'cia402.host_node_id': node id 127 .* already "
                                         r"held by the driver of node 1"):
        virtual_cia402_bus(cfg, [(1, cia), (2, dataclasses.replace(cia, sync_cob_id=0x502))],
                           bring_up=False)


def test_a_node_id_held_twice_in_one_process_is_refused(cfg):
    params = dataclasses.replace(load_can_config(), interface="virtual",
                                 channel=f"twice-{id(cfg)}")

    def driver():
        bus = can.Bus(interface="virtual", channel=params.channel, ignore_config=True)
        return CanDriver(bus, SeaCodec(1), params, cfg.plant.spring_stiffness,
                         cfg.plant.gear_ratio, clock=SimClock(), safety=cfg.safety,
                         period_s=cfg.sample_time_s)
    first = driver()
    try:
        with pytest.raises(ValueError, match=rf"'can.node_id': node id 1 on "
                                             rf"{bus_name(params)} is already held by the "
                                             r"driver of node 1"):
            driver()
        # another bus, the same node id: fine
        other = CanDriver(can.Bus(interface="virtual", channel=params.channel + "-b",
                                  ignore_config=True), SeaCodec(1),
                          dataclasses.replace(params, channel=params.channel + "-b"),
                          cfg.plant.spring_stiffness, cfg.plant.gear_ratio, clock=SimClock(),
                          safety=cfg.safety, period_s=cfg.sample_time_s)
        other.close()
    finally:
        first.close()
    driver().close()     # released by close()


def test_another_host_commanding_the_node_is_heard_before_start(cfg):
    """What a second driver process for node 1 puts on the bus: node 1's command
    frames. A driver starting then hears them before it sends anything."""
    drivers, group, clock = virtual_bus(cfg, [1])
    other_host = can.Bus(interface="virtual", channel=drivers[0].params.channel,
                         ignore_config=True)
    try:
        for counter in range(3):
            other_host.send(SeaCodec(1).encode(CommandFrame(0.01, True, False, counter)))
        why = drivers[0].heard_another_host(0.01)
        assert why and "another host sends command frame 0x101 of node 1" in why
        assert drivers[0].fault == why and drivers[0].stats.other_host_frames == 3
    finally:
        other_host.shutdown()
        drivers[0].close()
        group.bus.shutdown()


def test_a_quiet_bus_is_not_another_host(cfg):
    drivers, group, clock = virtual_bus(cfg, [1, 2])
    try:
        for m in group.devices:
            m.boot()        # the modules' frames, the other driver's: none is ours only
        drivers[1].tick()
        group.process_pending()
        assert drivers[0].heard_another_host(0.005) is None and drivers[0].fault is None
    finally:
        for d in drivers:
            d.close()
        group.bus.shutdown()


def test_two_modules_answering_one_node_id_latch_a_fault(cfg):
    drivers, group, clock = virtual_bus(cfg, [1])
    twin = SimulatedModule(group.bus, SeaCodec(1), SeaPlant(cfg.plant, cfg.sample_time_s,
                                                             simulator=cfg.simulator),
                           clock=clock)
    both = DeviceGroup(group.bus, group.devices + [twin])
    driver = drivers[0]
    try:
        for k in range(1, 4):
            clock.t = k * cfg.sample_time_s
            driver.tick()
            both.process_pending()
            driver.poll(0.0)
        assert driver.fault and "a second module at this node id" in driver.fault
        assert driver.stats.duplicate_answers >= 2
    finally:
        driver.close()
        group.bus.shutdown()
