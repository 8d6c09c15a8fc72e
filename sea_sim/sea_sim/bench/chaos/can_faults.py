"""The CAN path's bus faults, done to a running graph: ``can_bus_off`` (the simulated
module's bus-off, on SIGUSR1) and ``can_adapter_loss`` (the run's udp_multicast group
made unreachable, so that every send of the driver raises, as an unplugged adapter's
do), each followed, once the bus is back, by RESET_AFTER_S of the latched zero torque
and the bench's ``~/reset_fault`` (a reset that the driver's log shows done counts
even when its answer does not reach the bench: ``reset_in_log``).

The route is the run's own group's (``bus_route.unreachable``: root), its route
before put back after the fault.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

from sea_sim.bench.chaos import graph
from sea_sim.bench.chaos.bus_route import unreachable
from sea_sim.bench.chaos.faults import RESET_AFTER_S, STALL_S

__all__ = ["inject", "reset_in_log", "driver_log_findings", "BACK_TIMEOUT_S",
           "RESET_TRIES"]

BACK_TIMEOUT_S = 5.0    # the bus must be back (a state after the cause) this soon
RESET_TRIES = 3         # a refused reset is tried again this often, RESET_AFTER_S / 2 apart


def _module(case):
    for p in case.extra:
        if "sea_sim.sim.can_module" in p.args:
            return p
    raise RuntimeError("no simulated module in this run")


def _state_after(monitor, t: float, timeout_s: float) -> float | None:
    """Arrival time of the first state after monotonic ``t`` (None: none in time)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        later = [s[0] for s in monitor.states if s[0] > t]
        if later:
            return later[0]
        time.sleep(0.005)
    return None


def inject(case, end_wait: float) -> float:
    """The fault now, then the reset: ``res.t_clear`` (the bus back: the first state
    after the cause), ``res.t_resume`` (the request of the reset that was accepted).
    Returns the end of the run's wait, unchanged."""
    res, fault = case.res, case.fault
    if fault.action == "bus_off":
        os.kill(_module(case).pid, signal.SIGUSR1)   # its bus-off, --bus-off-duration long
        t_cause_end = time.monotonic()
    else:
        group = case.channel[0]
        try:
            with unreachable(group):
                time.sleep(STALL_S)
        except (OSError, subprocess.SubprocessError) as err:
            res.notes.append(f"the adapter could not be taken away: {err}")
            return end_wait
        t_cause_end = time.monotonic()
        res.info.append(f"{group} unreachable for {STALL_S:g} s")
    res.t_clear = _state_after(case.monitor, t_cause_end, BACK_TIMEOUT_S)
    if res.t_clear is None:
        res.notes.append(f"the bus was not back within {BACK_TIMEOUT_S:g} s")
        return end_wait
    time.sleep(max(res.t_clear + RESET_AFTER_S - time.monotonic(), 0.0))
    for _ in range(RESET_TRIES):
        # the driver resets between the request and its answer: the zero is owed up to
        # the request, the tracking from then on
        t_request = time.monotonic()
        ok, message = case.monitor.trigger("/can_driver/reset_fault")
        if not ok and (done := reset_in_log(graph.node_log(case, "can_driver"), t_request)):
            # the driver reset, its answer lost or late (a starved host, the client's
            # reply matched late): the reset is what the run is scored by
            ok, message = True, f"{done} (the driver's log; its answer did not come: {message})"
        if ok:
            res.t_resume = t_request
            res.info.append(f"reset {res.t_resume - res.t_fault:.2f} s after the injection: "
                            f"{message}"[:160])
            return end_wait
        res.info.append(f"reset refused: {message}"[:160])
        time.sleep(RESET_AFTER_S / 2)
    res.notes.append("no reset accepted")
    return end_wait


_RESET_DONE = re.compile(rb"\[INFO\] \[(\d+\.\d+)\] \[can_driver\]: reset_fault: ([^\n]*)")


def reset_in_log(log: Path, t_request: float) -> str | None:
    """What an accepted reset of the driver said (its INFO line: a refused one is a
    WARN), if its log has one stamped at or after monotonic ``t_request`` (the wall
    stamp read as ``graph.wait_armed`` reads the arming); None otherwise."""
    offset = time.time() - time.monotonic()
    try:
        text = log.read_bytes()
    except OSError:
        return None
    for m in _RESET_DONE.finditer(text):
        if float(m.group(1)) - offset >= t_request:
            return m.group(2).decode(errors="replace")
    return None


def driver_log_findings(log: Path) -> list[str]:
    """Reasons to fail in the driver's log: a traceback (the driver must contain
    whatever the bus raises)."""
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return []
    n = text.count("Traceback (most recent call last)")
    return [f"{n} traceback(s) in the driver's log"] if n else []
