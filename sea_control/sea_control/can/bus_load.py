"""The CAN bus load of one actuator, and how many fit on a bus.

Classic CAN, 11-bit identifiers: a data frame of n bytes is 47 + 8 n bits on
the wire (SOF, identifier, RTR, IDE, r0, DLC, data, CRC, the delimiters, ACK,
EOF and the 3-bit interframe space); bit stuffing adds at most one bit per four
after the first of the 34 + 8 n bits from SOF to the CRC, so the worst case is
55 + 10 n (e.g. 135 bits for 8 bytes). An actuator's load is its frames per
period (the command and both answers; for a CiA 402 drive the RPDO, the SYNC
and the TPDOs) plus its slower frames (heartbeats) over the bit rate.

    python -m sea_control.can.bus_load        # the table of docs/can.md
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass

__all__ = ["frame_bits", "ActuatorLoad", "dbc_load", "cia402_load", "main"]


def frame_bits(data_bytes: int, worst_case: bool) -> int:
    """Bits on the wire of one classic 11-bit-id data frame of ``data_bytes`` bytes,
    with the interframe space; ``worst_case``: with the most stuff bits possible."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"a classic CAN frame carries 0..8 bytes, not {data_bytes}")
    stuffed = 34 + 8 * data_bytes
    return stuffed + 13 + ((stuffed - 1) // 4 if worst_case else 0)


@dataclass(frozen=True)
class ActuatorLoad:
    """One actuator's share of the bus [0..1], without and with worst-case stuffing."""
    protocol: str
    rate_hz: float
    bitrate: int
    nominal: float
    worst_case: float

    @property
    def fit(self) -> int:
        """How many such actuators fit on one bus, every frame in its period even at
        the worst-case stuffing (no margin for retransmissions after errors)."""
        return math.floor(1.0 / self.worst_case)

    def as_dict(self) -> dict:
        return {"protocol": self.protocol, "rate_hz": self.rate_hz, "bitrate": self.bitrate,
                "nominal_percent": round(100 * self.nominal, 1),
                "worst_case_percent": round(100 * self.worst_case, 1), "fit": self.fit}


def _load(protocol, period_s, bitrate, per_period, slow) -> ActuatorLoad:
    """``per_period``: data bytes of the frames sent every period; ``slow``: (data
    bytes, period [s]) of the others."""
    def bits_per_s(worst):
        return (sum(frame_bits(n, worst) for n in per_period) / period_s
                + sum(frame_bits(n, worst) / t for n, t in slow))
    return ActuatorLoad(protocol, 1.0 / period_s, bitrate, bits_per_s(False) / bitrate,
                        bits_per_s(True) / bitrate)


def dbc_load(period_s: float, bitrate: int, dbc_path=None) -> ActuatorLoad:
    """A DBC module (config/sea_module.dbc): SEA_Command, SEA_Kinematics and SEA_Status
    every period, SEA_Heartbeat at its GenMsgCycleTime (fault frames only on a change:
    left out)."""
    from sea_control.can.codec import FrameKind, SeaCodec
    db = SeaCodec(1, dbc_path).db
    per_period = [db.get_message_by_name(k.value).length
                  for k in (FrameKind.COMMAND, FrameKind.KINEMATICS, FrameKind.STATUS)]
    heartbeat = db.get_message_by_name(FrameKind.HEARTBEAT.value)
    return _load("sea_dbc", period_s, bitrate, per_period,
                 [(heartbeat.length, heartbeat.cycle_time * 1e-3)])


def cia402_load(period_s: float, bitrate: int, cia=None) -> ActuatorLoad:
    """A CiA 402 drive (config/cia402.yaml's mapping over its EDS): RPDO1, its own SYNC
    and the TPDOs every period; the drive's and the host's heartbeats."""
    from sea_control.can.cia402_config import layout, load_cia402_config, load_od
    cia = cia or load_cia402_config()
    pdo = layout(cia, load_od(cia, 1))
    rpdo = sum(m.bits for m in pdo.rpdos[1]) // 8
    per_period = [rpdo, 0] + [pdo.tpdo_bytes(n) for n in pdo.tpdos]
    return _load("cia402", period_s, bitrate, per_period,
                 [(1, cia.heartbeat_period_ms * 1e-3), (1, cia.host_heartbeat_period_ms * 1e-3)])


def main(argv=None) -> int:
    from sea_control.can.config import load_can_config
    from sea_control.params import load_stack_config
    period, bitrate = load_stack_config().sample_time_s, load_can_config().bitrate
    print(json.dumps([dbc_load(period, bitrate).as_dict(),
                      cia402_load(period, bitrate).as_dict()]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
