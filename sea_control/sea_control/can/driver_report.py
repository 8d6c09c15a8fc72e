"""The CAN driver's diagnostics: the level, message and key values of one 1 s
window (ERROR for a latched fault, a watchdog trip, another command writer or
more than one publisher, bus-off or down (or a bus-off in the window), the module lost; WARN when degraded:
late or held commands above ``safety.degraded_late_share``, rejected commands,
late answers, an answer delay (p99) above ``can.max_delay_s``, sample loss above
``can.max_loss_share``, counter / frame / bus errors, not armed or stopped; OK only
when all of it is clean). The guard's part is ``ActuatorGuard.health``."""
from __future__ import annotations

import math

import numpy as np

from sea_control.can.records import BusState, Diagnostics
from sea_control.safety import Level, sole_publisher

__all__ = ["driver_report"]


def driver_report(driver, command_publishers: int | None = None) -> Diagnostics:
    """Level, message and key values; counters as totals and since the last call
    (the window). ``command_publishers``: publishers on the command topic, as
    the node counts them (more than one is an ERROR)."""
    now = driver._clock()
    counters, window = driver.window_so_far()
    driver._diag_prev = counters
    delays = np.fromiter(driver._delays, float) if driver._delays else np.zeros(0)
    driver._delays.clear()
    p = driver.params
    # the guard's verdict (fault, watchdog, other writers, late share, arming)
    health = driver.guard.health(window)
    errors = [m for lvl, m in health if lvl == Level.ERROR]
    warn = [m for lvl, m in health if lvl == Level.WARN]
    # ERROR: the motor is (or was, in the window) not under safe control
    if driver.bus_state in (BusState.BUS_OFF, BusState.DOWN):
        errors.append(f"bus {driver.bus_state.value}: {driver.last_error}")
    elif window.get("bus_off_events"):
        # a bus-off shorter than the window (restart-ms) is gone by the snapshot, and
        # its latch hidden behind a fault already latched: the window says it
        errors.append(f"bus-off {window['bus_off_events']}x in the window, the bus back")
    if driver.module_lost and driver.running:
        errors.append(f"module lost: no status for {now - driver._last_status_time:.3f} s")
    if command_publishers is not None and (extra := sole_publisher(
            command_publishers, "the command topic",
            f"only one controller may drive the motor; following {driver.guard.owner!r}")):
        errors.append(extra[1])
    # WARN: degraded (late, lost, erroneous answers)
    armed_periods = window.get("armed_periods", 0)
    late = window.get("late_commands", 0) + window.get("held_commands", 0)
    late_share = late / armed_periods if armed_periods else 0.0
    others = driver.guard.other_writers
    sent = window.get("tx_frames", 0)
    answers_late = window.get("late_answers", 0)
    answers_late_share = answers_late / sent if sent else 0.0
    if answers_late_share > driver.safety.degraded_late_share:
        warn.append(f"{answers_late} of {sent} answers later than the period's wait")
    delay_p99 = float(np.percentile(delays, 99)) if delays.size else math.nan
    if delays.size and delay_p99 > p.max_delay_s:
        warn.append(f"module answers {delay_p99 * 1e3:.1f} ms late (p99; bound "
                    f"{p.max_delay_s * 1e3:g} ms)")
    lost = window.get("lost_samples", 0)
    samples = lost + window.get("states", 0)
    loss_share = lost / samples if samples else 0.0
    if loss_share > p.max_loss_share:
        warn.append(f"{lost} of {samples} samples lost ({loss_share:.1%}; bound "
                    f"{p.max_loss_share:.1%})")
    warn += [f"{name} {window[name]}" for name in (
        "counter_errors", "other_host_frames", "malformed_frames", "tx_errors", "rx_errors",
        "kinematics_missing", "error_frames") if window.get(name)]
    if driver.bus_state in (BusState.WARNING, BusState.PASSIVE):
        warn.append(driver.bus_state.value)
    if errors:
        level, message = Level.ERROR, "; ".join(errors)
    elif warn:
        level, message = Level.WARN, "; ".join(warn)
    else:
        level, message = Level.OK, "armed, enabled"
    p50, p99 = driver.latency_percentiles()
    values = {"node_id": driver.codec.node_id, "interface": p.interface,
              "channel": p.channel, "bus_state": driver.bus_state.value,
              "run_id": f"{driver.run_id:08x}", "running": driver.running,
              "armed": driver.gate.armed, "following": driver.gate.writer.owner or "",
              "enabled": driver.enabled, "fault": driver.fault or "",
              "envelope_nm": f"{driver.envelope.limit_nm:g}",
              "command_timeout_ms": f"{driver.watchdog.timeout_s * 1e3:g}",
              "late_share": f"{late_share:.4f}", "loss_share": f"{loss_share:.4f}",
              "late_answer_share": f"{answers_late_share:.4f}",
              "answer_delay_p99_ms": f"{delay_p99 * 1e3:.3f}",
              "latency_p50_us": f"{p50 * 1e6:.1f}", "latency_p99_us": f"{p99 * 1e6:.1f}",
              "last_error": driver.last_error}
    if command_publishers is not None:
        values["command_publishers"] = command_publishers
    if others:
        values["other_writers"] = ", ".join(f"{w} ({n})" for w, n in sorted(others.items()))
    if driver.heartbeat is not None:
        hb = driver.heartbeat
        values.update(module_state=hb.state_name, motor_current_a=f"{hb.motor_current_a:.3f}",
                      temperature_c=f"{hb.temperature_c:.0f}",
                      bus_voltage_v=f"{hb.bus_voltage_v:.2f}",
                      module_tx_errors=hb.tx_error_count, module_rx_errors=hb.rx_error_count)
    values.update({f"{k}_total": v for k, v in counters.items()})
    values.update({f"{k}_window": v for k, v in window.items() if v})
    return Diagnostics(int(level), message, values)
