"""Parameters of the CAN driver (``config/can.yaml``, section ``can``).

The command watchdog's timeout and the spring-torque limit are not here: they
are the stack's ``safety.command_timeout_s`` and ``safety.spring_torque_limit_nm``
(config/sea.yaml), one value for the plant simulator and the driver. A can.yaml
that still sets ``can.command_timeout_s`` is refused with a message saying so.

The schema uses the same field metadata as ``sea_control.params`` (unit,
description, range, read_only), so the YAML loader and the ROS node validate
with one set of rules. ``read_only`` marks what only takes effect on restart
(the bus, the node id, the DBC).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sea_control.params import (ConfigError, config_dir, load_params_section, load_yaml,
                                ros_parameters, spec)

__all__ = ["CanParams", "Cia402Params", "SECOND_ENCODER_KINDS", "INTERFACES", "PROTOCOLS",
           "load_can_config", "check_consistency", "dbc_path"]

INTERFACES = ("socketcan", "virtual", "udp_multicast")
# sea_dbc: config/sea_module.dbc; cia402: a CANopen CiA 402 drive (config/cia402.yaml)
PROTOCOLS = ("sea_dbc", "cia402")

# keys that moved to the stack's safety section (one source of truth)
_MOVED = {"command_timeout_s": "safety.command_timeout_s"}


@dataclass(frozen=True)
class CanParams:
    """Everything in the ``can`` section of ``config/can.yaml``."""
    protocol: str = spec("", "what is on the bus: sea_dbc (config/sea_module.dbc) or a CANopen "
                             "CiA 402 drive (config/cia402.yaml)", choices=PROTOCOLS,
                         read_only=True)
    interface: str = spec("", "python-can interface", choices=INTERFACES, read_only=True)
    channel: str = spec("", "channel: SocketCAN device (can0), virtual channel name, or "
                            "multicast group (udp_multicast)", read_only=True)
    udp_port: int = spec("", "UDP port of the multicast group (udp_multicast only)",
                         ge=1024, le=65535, read_only=True)
    bitrate: int = spec("bit/s", "CAN bit rate (SocketCAN: set with `ip link`, see README)",
                        ge=10_000, le=1_000_000, read_only=True)
    node_id: int = spec("", "module node id, added to the DBC base frame IDs", ge=1, le=127,
                        read_only=True)
    dbc_file: str = spec("", "CAN database; empty: sea_module.dbc in the config directory",
                         read_only=True)
    response_timeout_s: float = spec("s", "how long one period waits for the module's answer "
                                          "(below the sample time)", gt=0.0, le=0.1)
    status_timeout_s: float = spec("s", "no status frame for this long -> module lost "
                                        "(diagnostics ERROR)", gt=0.0, le=10.0)
    deflection_limit_rad: float = spec("rad", "the module's deflection limit (inside the DBC "
                                              "range): the driver's spring-torque envelope is "
                                              "the tighter of K times this and "
                                              "safety.spring_torque_limit_nm", gt=0.0, le=1.0)
    torque_limit_nm: float = spec("N m", "commands clipped to +-this; |applied torque| above "
                                         "it -> latched fault", gt=0.0, le=80.0)
    max_counter_jump: int = spec("", "largest alive-counter step read as lost frames; larger "
                                     "steps are out of order", ge=1, le=14)
    backoff_initial_s: float = spec("s", "first pause after a bus error (doubles per error)",
                                    gt=0.0, le=1.0)
    backoff_max_s: float = spec("s", "longest pause after repeated bus errors", gt=0.0, le=10.0)
    reopen_after_errors: int = spec("", "consecutive bus errors before the bus is reopened; "
                                        "0: never", ge=0, le=100_000)
    max_delay_s: float = spec("s", "module answer delay (p99 over the diagnostics window, "
                                   "command frame -> its status) above this -> WARN", gt=0.0,
                              le=1.0)
    max_loss_share: float = spec("", "share of samples lost (alive-counter gaps) in the "
                                     "diagnostics window above this -> WARN", ge=0.0, le=1.0)


SECOND_ENCODER_KINDS = ("deflection", "link")


@dataclass(frozen=True)
class Cia402Params:
    """Everything in the ``cia402`` section of ``config/cia402.yaml``, read when
    ``protocol`` is ``cia402`` (its loader and the PDO layout: can.cia402_config)."""
    eds_file: str = spec("", "the drive's EDS; empty: sea_cia402.eds in the config directory "
                             "(the simulated drive's)", read_only=True)
    reset_communication: bool = spec("", "bring-up starts with NMT reset communication and "
                                         "waits for the boot-up message", read_only=True)
    boot_timeout_s: float = spec("s", "wait for the boot-up message after the reset",
                                 gt=0.0, le=60.0, read_only=True)
    sdo_timeout_s: float = spec("s", "wait for one SDO answer during bring-up", gt=0.0,
                                le=10.0, read_only=True)
    heartbeat_period_ms: int = spec("ms", "producer heartbeat time written to the drive "
                                          "(0x1017)", ge=1, le=65535, read_only=True)
    heartbeat_timeout_s: float = spec("s", "heartbeat consumer: no heartbeat for this long "
                                           "-> latched fault, zero torque", gt=0.0, le=10.0,
                                      read_only=True)
    host_node_id: int = spec("", "the host's own CANopen node id: its heartbeat goes out on "
                                 "0x700 + this, and the drive's heartbeat consumer (0x1016:01) "
                                 "watches it", ge=1, le=127, read_only=True)
    host_heartbeat_period_ms: int = spec("ms", "the host's heartbeat producer time (the "
                                               "host's 0x1017), while the bus is open",
                                         ge=1, le=65535, read_only=True)
    sync_cob_id: int = spec("", "COB-ID of the SYNC this driver sends every period, written "
                                "to the drive's COB-ID SYNC 0x1005 at bring-up (CANopen's "
                                "default: 128 = 0x080); several drives on one bus: each "
                                "driver its own (docs/can.md, several actuators)",
                            ge=1, le=0x7FF, read_only=True)
    drive_consumer_time_ms: int = spec("ms", "written to the drive's consumer heartbeat time "
                                             "0x1016:01 for host_node_id: no host heartbeat "
                                             "for this long -> the drive's own "
                                             "communication-loss reaction (0x6007); 0: the "
                                             "drive's setting is left as it is", ge=0,
                                       le=65535, read_only=True)
    disable_timeout_s: float = spec("s", "every stop (deactivate, cleanup, shutdown, a stop "
                                         "signal) sends quick stop until the drive reports "
                                         "where its 0x605A ends (SWITCH ON DISABLED or QUICK "
                                         "STOP ACTIVE), for at most this long, then NMT "
                                         "pre-operational", gt=0.0, le=10.0, read_only=True)
    enable_timeout_s: float = spec("s", "the drive must reach OPERATION ENABLED (or, at "
                                        "bring-up, SWITCHED ON) this soon after it is asked "
                                        "to; else latched fault", gt=0.0, le=10.0,
                                   read_only=True)
    rpdo1_mapping: str = spec("", "RPDO1 objects, host -> drive, sent before each SYNC",
                              read_only=True)
    tpdo1_mapping: str = spec("", "TPDO1 objects, drive -> host after each SYNC",
                              read_only=True)
    tpdo2_mapping: str = spec("", "TPDO2 objects (empty: TPDO2 disabled)", read_only=True)
    tpdo3_mapping: str = spec("", "TPDO3 objects (empty: TPDO3 disabled)", read_only=True)
    second_encoder_object: str = spec("", "object of the second (spring-side) encoder, "
                                          "index[:sub]", read_only=True)
    second_encoder: str = spec("", "what the second encoder measures: the spring's "
                                   "deflection or the link angle", choices=SECOND_ENCODER_KINDS,
                               read_only=True)
    second_encoder_increments_per_rad: float = spec("1/rad", "second encoder resolution",
                                                    gt=0.0, le=1e12, read_only=True)
    motor_increments_per_rev: int = spec("", "motor encoder increments per motor revolution "
                                             "(0x6064 units); 0: read 0x608F from the drive",
                                         ge=0, le=2**31 - 1, read_only=True)
    velocity_rad_s_per_unit: float = spec("rad/s", "motor velocity of one unit of 0x606C; "
                                                   "0: increments/s of the motor encoder",
                                          ge=0.0, le=1e3, read_only=True)


def check_consistency(p: CanParams) -> None:
    """Cross-field rules; raises ValueError saying which fields disagree."""
    if p.backoff_initial_s > p.backoff_max_s:
        raise ValueError(f"'can.backoff_initial_s' = {p.backoff_initial_s} s must not exceed "
                         f"'can.backoff_max_s' = {p.backoff_max_s} s")


def load_can_config(path: Path | str | None = None) -> CanParams:
    """Load and validate ``config/can.yaml`` (or ``path``), a ROS 2 parameter file."""
    path = Path(path) if path is not None else config_dir() / "can.yaml"
    section = ros_parameters(load_yaml(path), str(path)).get("can")
    if isinstance(section, dict):
        for key, where in _MOVED.items():
            if key in section:
                raise ConfigError(f"{path}: 'can.{key}' was replaced by '{where}' "
                                  "(config/sea.yaml, shared with the plant): remove it here")
    p = load_params_section(path, "can", CanParams)
    try:
        check_consistency(p)
    except ValueError as err:
        raise ConfigError(f"{path}: {err}") from None
    return p


def dbc_path(p: CanParams) -> Path:
    """The DBC file ``p`` names (relative paths: against the config directory)."""
    if not p.dbc_file:
        return config_dir() / "sea_module.dbc"
    path = Path(p.dbc_file)
    return path if path.is_absolute() else config_dir() / path
