"""What the CAN driver reports and the constants it reads frames with: the
STATUS_* bits, the bus states, SocketCAN's error classes, one sample as a record
(``StateRecord``, field for field a sea_msgs/ActuatorState), the bus and frame
counters (``DriverStats``), a diagnostics verdict, and the check across the
driver's parameters. Plain Python, no rclpy; ``sea_control.can.driver`` uses them."""
from __future__ import annotations

import enum
from dataclasses import dataclass, field, fields

from sea_control.can.codec import FrameKind, SeaCodec
from sea_control.can.config import CanParams, check_consistency
from sea_control.params import SafetyParams

__all__ = ["StateStatus", "BusState", "StateRecord", "DriverStats", "Diagnostics",
           "check_driver_params", "ERROR_CLASSES", "CAN_ERR_BUSOFF", "CAN_ERR_RESTARTED",
           "CAN_ERR_CRTL", "CRTL_WARNING", "CRTL_PASSIVE", "CRTL_ACTIVE", "RESET_FRAMES",
           "SentFrame"]


class StateStatus(enum.IntFlag):
    """The STATUS_* bits of sea_msgs/ActuatorState."""
    OK = 0
    STALE_COMMAND = 1
    FAULT = 2
    INVALID = 4


class BusState(enum.Enum):
    ACTIVE = "active"
    WARNING = "error_warning"      # controller error counters above 96
    PASSIVE = "error_passive"      # above 127
    BUS_OFF = "bus_off"            # above 255: the controller left the bus
    DOWN = "down"                  # sends or receives fail (interface down, ENETDOWN)


# Error classes of a SocketCAN error frame's ID (linux/can/error.h)
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
ERROR_CLASSES = {CAN_ERR_TX_TIMEOUT: "tx_timeout", CAN_ERR_LOSTARB: "lost_arbitration",
                 CAN_ERR_CRTL: "controller", CAN_ERR_PROT: "protocol",
                 CAN_ERR_TRX: "transceiver", CAN_ERR_ACK: "no_ack", CAN_ERR_BUSOFF: "bus_off",
                 CAN_ERR_BUSERROR: "bus_error", CAN_ERR_RESTARTED: "restarted"}
# data[1] of a CAN_ERR_CRTL frame
CRTL_WARNING = 0x04 | 0x08
CRTL_PASSIVE = 0x10 | 0x20
CRTL_ACTIVE = 0x40

RESET_FRAMES = 3  # FaultReset is repeated on this many command frames: one may be lost


@dataclass(frozen=True)
class StateRecord:
    """One sample, field for field a sea_msgs/ActuatorState (SI units)."""
    seq: int                      # sample index k
    rx_timestamp: float           # bus timestamp of the status frame [s, epoch]
    deflection: float             # theta_d [rad]
    spring_torque: float          # K theta_d [N m]
    motor_angle: float            # motor side [rad], N (theta_d + theta_l)
    motor_velocity: float         # motor side [rad/s]
    link_angle: float             # [rad]
    link_velocity: float          # [rad/s]
    applied_motor_torque: float   # applied over the period that ended at this sample [N m]
    answered_command_seq: int     # seq of the controller command that produced it
    run_id: int                   # the driver's run this sample belongs to
    valid: bool
    status: int                   # StateStatus bits
    controller_id: str            # the controller the guard follows ("" none: not armed)
    latency_s: float              # status frame on the bus -> this record [s]
    counter_verdict: str          # CounterVerdict value, for diagnostics


@dataclass
class DriverStats:
    """Bus and frame event counters since start (never reset); the command and
    period counters are the guard's (``CanDriver.guard.counts``)."""
    tx_frames: int = 0
    rx_frames: int = 0
    states: int = 0
    late_answers: int = 0          # periods whose answer had not come when poll() returned
    runs: int = 0                  # runs started (creation + start_run)
    counter_errors: int = 0        # repeated / out-of-order status counters
    lost_samples: int = 0          # counter gaps
    kinematics_missing: int = 0    # status without its kinematics frame
    unanswered_echo: int = 0       # status echoing a command counter this run did not send
    foreign_frames: int = 0        # frames of other modules (user-space interfaces)
    own_frames: int = 0            # our own command frames seen again (multicast loopback)
    other_host_frames: int = 0     # frames only this driver may send, from another host
    duplicate_answers: int = 0     # a second answer to one command frame / SYNC: dropped
    aliased_answers: int = 0       # an echo already answered, from the module's next sample:
                                   # answers 16 periods late (the 4-bit echo wrapped)
    malformed_frames: int = 0
    resets: int = 0
    resets_refused: int = 0
    status_timeouts: int = 0
    error_frames: int = 0
    bus_off_events: int = 0
    bus_recoveries: int = 0
    tx_errors: int = 0
    tx_queue_full: int = 0         # ENOBUFS / transmit buffer full
    tx_skipped_backoff: int = 0    # periods not sent while backing off
    rx_errors: int = 0
    bus_reopens: int = 0
    bus_reopen_failures: int = 0
    malformed: dict = field(default_factory=dict)      # reason -> count
    error_classes: dict = field(default_factory=dict)  # error class -> count

    def counters(self) -> dict[str, int]:
        """Flat name -> count (the per-reason dictionaries prefixed)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)
               if isinstance(getattr(self, f.name), int)}
        out.update({f"malformed_{k}": v for k, v in self.malformed.items()})
        out.update({f"error_{k}": v for k, v in self.error_classes.items()})
        return out


@dataclass(frozen=True)
class Diagnostics:
    """Level (0 OK, 1 WARN, 2 ERROR: diagnostic_msgs/DiagnosticStatus), message, values."""
    level: int
    message: str
    values: dict


def check_driver_params(p: CanParams, safety: SafetyParams, period_s: float,
                        codec: SeaCodec) -> None:
    """Every rule across the driver's parameters (the ``can`` fields, the ``safety``
    values it applies, the period, the DBC); ValueError naming the fields."""
    check_consistency(p)
    defl_max = codec.value_range(FrameKind.STATUS, "deflection_rad")[1]
    if p.deflection_limit_rad >= defl_max:
        raise ValueError(f"'can.deflection_limit_rad' = {p.deflection_limit_rad} rad must "
                         f"lie inside the DBC deflection range +-{defl_max} rad")
    if p.response_timeout_s >= period_s:
        raise ValueError(f"'can.response_timeout_s' = {p.response_timeout_s} s must be below "
                         f"the sample time {period_s} s")
    if safety.command_timeout_s < period_s:
        raise ValueError(f"'safety.command_timeout_s' = {safety.command_timeout_s} s must be "
                         f"at least one period ({period_s} s): it would trip every sample")
    if p.max_delay_s < period_s:
        raise ValueError(f"'can.max_delay_s' = {p.max_delay_s} s must be at least one period "
                         f"({period_s} s): every answer takes part of one")


@dataclass(frozen=True)
class SentFrame:
    """What a command frame carried, looked up again by the counter its answer echoes."""
    seq: int            # controller seq (the last one, for watchdog frames)
    torque: float
    timed_out: bool     # watchdog zero frame
    reset_epoch: int    # number of resets before this frame
    sent_at: float      # clock() when it went out [s], for the answer delay
