"""The CiA 402 power state machine, seen from the host: statusword -> state, and the
controlword that moves a drive one step toward the state wanted.

The tables are the canopen library's (``canopen.profiles.p402.State402``), so the
host, the simulated drive and canopen's own BaseNode402 read a statusword alike.
Both the host and the simulated drive use these functions; the drive's side of
the transitions is ``drive_transition``, where a quick stop ends is
``quick_stop_end`` (0x605A) and what a drive does when it loses the host is
``connection_lost_state`` (0x6007).
"""
from __future__ import annotations

from canopen.profiles.p402 import OperationMode, State402

__all__ = ["state_of", "controlword_toward", "drive_transition", "statusword_of",
           "quick_stop_end", "connection_lost_state", "POWERED", "QUICK_STOP_OPTIONS",
           "ABORT_OPTIONS", "QUICK_STOP_OPTION_DEFAULT", "CW_QUICK_STOP",
           "OPERATION_ENABLED", "SWITCHED_ON", "FAULT", "FAULT_REACTION", "SWITCH_ON_DISABLED",
           "READY", "NOT_READY", "QUICK_STOP", "CW_FAULT_RESET", "CST_MODE",
           "SW_INTERNAL_LIMIT", "SW_WARNING"]

NOT_READY = "NOT READY TO SWITCH ON"
SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
READY = "READY TO SWITCH ON"
SWITCHED_ON = "SWITCHED ON"
OPERATION_ENABLED = "OPERATION ENABLED"
QUICK_STOP = "QUICK STOP ACTIVE"
FAULT_REACTION = "FAULT REACTION ACTIVE"
FAULT = "FAULT"

CW_FAULT_RESET = State402.CW_SWITCH_ON_DISABLED    # bit 7: fault reset on its rising edge
CW_QUICK_STOP = State402.CW_QUICK_STOP              # 0x0002: quick stop (from OPERATION
                                                    # ENABLED), else to SWITCH ON DISABLED
CST_MODE = OperationMode.CYCLIC_SYNCHRONOUS_TORQUE  # 0x6060 = 10
SW_WARNING = 1 << 7
SW_INTERNAL_LIMIT = 1 << 11                          # e.g. the torque was limited

# the states with the power stage on (voltage enabled, statusword bit 4)
POWERED = frozenset({SWITCHED_ON, OPERATION_ENABLED, QUICK_STOP})

# 0x605A quick stop option code: 0 disable drive function; 1..4 a ramp (slow down,
# quick stop, current limit, voltage limit), then SWITCH ON DISABLED; 5..8 the same
# ramps, staying in QUICK STOP ACTIVE (CiA 402-2; negative codes are vendor-specific)
QUICK_STOP_OPTIONS = range(0, 9)
QUICK_STOP_OPTION_DEFAULT = 2       # CiA 402's default: quick stop ramp, SWITCH ON DISABLED
# 0x6007 abort connection option code: what a drive does when it loses the host
# (heartbeat, SYNC, bus-off): 0 nothing, 1 fault signal, 2 disable voltage, 3 quick stop
ABORT_OPTIONS = {0: "no action", 1: "fault", 2: "disable voltage", 3: "quick stop"}

# state -> statusword the simulated drive reports (voltage enabled, bit 4, once switched on;
# remote, bit 9, always)
_SW_VALUE = {NOT_READY: 0x0000, SWITCH_ON_DISABLED: 0x0240, READY: 0x0221,
             SWITCHED_ON: 0x0233, OPERATION_ENABLED: 0x0237, QUICK_STOP: 0x0217,
             FAULT_REACTION: 0x021F, FAULT: 0x0208}


def state_of(statusword: int) -> str:
    """The CiA 402 state a statusword reports ("UNKNOWN" for none)."""
    for name, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return name
    return "UNKNOWN"


def statusword_of(state: str, internal_limit: bool = False) -> int:
    """The statusword a drive in ``state`` sends (the simulated drive's)."""
    return _SW_VALUE[state] | (SW_INTERNAL_LIMIT if internal_limit else 0)


def controlword_toward(state: str, enable: bool, fault_reset: bool = False) -> int:
    """The controlword for this period: one transition from ``state`` toward OPERATION
    ENABLED (``enable``) or SWITCHED ON (torque off, power stage ready) otherwise.

    In FAULT only ``fault_reset`` leaves (bit 7; the caller sends it on consecutive
    periods after periods without it, so the drive sees a rising edge); otherwise
    the drive gets "disable voltage" and stays in FAULT.
    """
    if state in (FAULT, FAULT_REACTION):
        return CW_FAULT_RESET if fault_reset and state == FAULT else State402.CW_DISABLE_VOLTAGE
    target = OPERATION_ENABLED if enable else SWITCHED_ON
    if state == target:
        return State402.CW_OPERATION_ENABLED if enable else State402.CW_SWITCH_ON
    if state == OPERATION_ENABLED:           # transition 5: disable operation, torque off
        return State402.CW_SWITCH_ON
    if state == QUICK_STOP:                  # transition 12, then up again
        return State402.CW_DISABLE_VOLTAGE
    step = State402.next_state_indirect(state)
    if step is None or (state, step) not in State402.TRANSITIONTABLE:
        return State402.CW_DISABLE_VOLTAGE   # NOT READY / UNKNOWN: wait, no power
    return State402.TRANSITIONTABLE[(state, step)]


def drive_transition(state: str, controlword: int, previous_controlword: int) -> str:
    """The state a drive in ``state`` goes to on ``controlword`` (the simulated drive).

    Commands are decoded as in CiA 402 table 'device control commands' (bits 0-3
    and 7): shutdown, switch on, enable operation, disable voltage, quick stop,
    disable operation, and fault reset on the rising edge of bit 7.
    """
    if state == FAULT_REACTION:
        return FAULT
    if state == FAULT:
        rising = controlword & 0x80 and not previous_controlword & 0x80
        return SWITCH_ON_DISABLED if rising else FAULT
    if state == NOT_READY:
        return SWITCH_ON_DISABLED
    cw = controlword & 0x8F
    if cw & 0x80:                            # fault reset outside FAULT: no effect
        return state
    if cw & 0x02 == 0:                       # disable voltage (x x 0 x)
        return SWITCH_ON_DISABLED
    if cw & 0x06 == 0x02:                    # quick stop (x 0 1 x): 11, or 7 and 10
        return QUICK_STOP if state in (OPERATION_ENABLED, QUICK_STOP) else SWITCH_ON_DISABLED
    if cw & 0x07 == 0x06:                    # shutdown (x 1 1 0)
        return READY if state in (SWITCH_ON_DISABLED, READY, SWITCHED_ON,
                                  OPERATION_ENABLED) else state
    if cw & 0x0F == 0x07:                    # switch on / disable operation (0 1 1 1)
        return SWITCHED_ON if state in (READY, SWITCHED_ON, OPERATION_ENABLED) else state
    if cw & 0x0F == 0x0F:                    # enable operation (1 1 1 1)
        if state in (SWITCHED_ON, OPERATION_ENABLED, QUICK_STOP):
            return OPERATION_ENABLED
        if state == READY:                   # switch on + enable in one (3 then 4)
            return OPERATION_ENABLED
        return state
    return state


def quick_stop_end(option_code: int) -> str:
    """Where a drive ends after a quick stop under 0x605A ``option_code``: SWITCH ON
    DISABLED (0..4 and vendor codes) or QUICK STOP ACTIVE (5..8: it stays, torque held
    at zero, until disable voltage or enable operation)."""
    return QUICK_STOP if 5 <= option_code <= 8 else SWITCH_ON_DISABLED


def connection_lost_state(state: str, abort_option: int, quick_stop_option: int) -> str:
    """The state a drive in ``state`` goes to when it loses the host, under 0x6007
    ``abort_option`` and 0x605A ``quick_stop_option`` (the simulated drive: the
    reaction applies while the power stage is on; without power there is no torque
    to take away and the drive only reports the loss)."""
    if state not in POWERED:
        return state
    if abort_option == 1:
        return FAULT
    if abort_option == 2:
        return SWITCH_ON_DISABLED
    if abort_option == 3:
        return quick_stop_end(quick_stop_option) if state in (OPERATION_ENABLED, QUICK_STOP) \
            else SWITCH_ON_DISABLED
    return state
