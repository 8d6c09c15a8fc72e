"""The CAN-path run's routes for its udp_multicast group (sea_sim.bench.chaos.bus_route):
over lo for the run, unreachable for the adapter-loss fault, and back."""
from __future__ import annotations

import shutil
import subprocess
import time

import pytest

from sea_sim.bench.chaos.bus_route import Loopback, route_of, unreachable
from sea_sim.bench.chaos.processes import ChannelAllocator


def _device(group: str) -> str:
    """The interface the kernel sends ``group``'s datagrams out of ("" if none)."""
    out = subprocess.run(["ip", "route", "get", group], capture_output=True, text=True,
                         timeout=5)
    words = out.stdout.split()
    return words[words.index("dev") + 1] if "dev" in words else ""


@pytest.fixture
def channel():
    """A (group, port) no socket of the host holds now, its route removed after."""
    if shutil.which("ip") is None:
        pytest.skip("no ip(8) here")
    g, port = ChannelAllocator()()
    yield g, port
    subprocess.run(["ip", "route", "del", f"{g}/32"], capture_output=True, timeout=5)


@pytest.fixture
def group(channel):
    return channel[0]


def test_a_runs_group_goes_over_lo_and_an_adapter_loss_puts_that_route_back(group):
    default = _device(group)
    route = Loopback(group)
    if (why := route.add()) is not None:
        pytest.skip(f"ip route not permitted here: {why}")
    try:
        assert _device(group) == "lo"
        with unreachable(group):
            assert route_of(group).startswith("unreachable"), route_of(group)
            assert _device(group) == ""
        assert _device(group) == "lo"
    finally:
        route.remove()
    assert route_of(group) == ""
    assert _device(group) == default
    route.remove()   # twice: nothing


def test_a_lost_adapter_without_a_loopback_route_leaves_none_behind(group):
    try:
        with unreachable(group):
            assert route_of(group).startswith("unreachable")
    except subprocess.CalledProcessError as err:
        pytest.skip(f"ip route not permitted here: {err.stderr.strip()}")
    assert route_of(group) == ""


def test_the_simulated_bus_works_over_the_loopback_route(channel):
    """Two udp_multicast buses on the run's group, routed over lo, hear each other."""
    can = pytest.importorskip("can")
    group, port = channel
    route = Loopback(group)
    if (why := route.add()) is not None:
        pytest.skip(f"ip route not permitted here: {why}")
    a = b = None
    try:
        a = can.Bus(interface="udp_multicast", channel=group, port=port, ignore_config=True)
        b = can.Bus(interface="udp_multicast", channel=group, port=port, ignore_config=True)
        a.send(can.Message(arbitration_id=0x1A, data=[7], is_extended_id=False))
        t_end, got = time.monotonic() + 2.0, None
        while got is None and time.monotonic() < t_end:
            m = b.recv(0.1)
            if m is not None and m.arbitration_id == 0x1A:
                got = m
        assert got is not None and bytes(got.data) == b"\x07"
    finally:
        for bus in (a, b):
            if bus is not None:
                bus.shutdown()
        route.remove()
