"""A CiA 402 drive's frames and units for the CAN driver core: the codec the
driver asks for ids, ranges and resolutions (``Cia402Codec``, for the PDO layout of
config/cia402.yaml), the physical value of each PDO unit (``Cia402Units``, from
the drive's object dictionary or its EDS) and the rules across the cia402, can and
period values. Plain Python, no rclpy; ``sea_control.can.cia402`` uses them."""
from __future__ import annotations

import math
from dataclasses import dataclass

import can
import canopen

from sea_control.can.cia402_config import CONTROLWORD, TARGET_TORQUE, Cia402Layout, Cia402Params
from sea_control.can.codec import FrameKind
from sea_control.can.config import CanParams

__all__ = ["SYNC_ID", "RESTRICTED_COB_IDS", "Cia402Error", "Cia402Units", "units_from_od",
           "check_cia402_params", "Cia402Codec", "INT32_MAX"]

SYNC_ID = 0x80      # CANopen's default COB-ID SYNC (cia402.sync_cob_id)
# CiA 301's restricted CAN-IDs (NMT, reserved, the default SDO channels, NMT error
# control): no configurable COB-ID, a SYNC's included, may use them
RESTRICTED_COB_IDS = ((0x000, 0x000), (0x001, 0x07F), (0x101, 0x180), (0x581, 0x5FF),
                      (0x601, 0x67F), (0x6E0, 0x6FF), (0x701, 0x77F), (0x780, 0x7FF))
_EMCY_IDS = (0x081, 0x0FF)   # the default EMCY COB-IDs of nodes 1..127
INT32_MAX = 2**31 - 1
_INT16_MAX = 2**15 - 1


class Cia402Error(RuntimeError):
    """Bring-up failed; the message says at which step and why (one line)."""


@dataclass(frozen=True)
class Cia402Units:
    """Physical value of one unit of each PDO object."""
    rated_torque_mnm: float           # 0x6076: torque objects are per mille of it
    motor_increments_per_rev: int     # 0x6064 units
    velocity_rad_s_per_unit: float    # 0x606C units, motor side
    second_increments_per_rad: float

    @property
    def rated_torque_nm(self) -> float:
        return self.rated_torque_mnm / 1e3

    @property
    def torque_nm_per_unit(self) -> float:
        return self.rated_torque_mnm / 1e6

    @property
    def motor_rad_per_increment(self) -> float:
        return 2.0 * math.pi / self.motor_increments_per_rev


def units_from_od(cia: Cia402Params, od, rated_torque_mnm: float | None = None,
                  increments: int | None = None) -> Cia402Units:
    """Units from config/cia402.yaml, the values read from the drive (``rated_torque_mnm``,
    ``increments``: 0x6076, 0x608F) or else the EDS defaults."""
    if rated_torque_mnm is None:
        rated_torque_mnm = _od_default(od, 0x6076, 0)
    if cia.motor_increments_per_rev:
        increments = cia.motor_increments_per_rev
    elif increments is None:
        inc, revs = _od_default(od, 0x608F, 1), _od_default(od, 0x608F, 2) or 1
        increments = int(inc / revs) if inc else 0
    if not rated_torque_mnm or rated_torque_mnm <= 0:
        raise ValueError("the drive's rated torque (0x6076) is unknown or zero: torque cannot "
                         "be scaled")
    if not increments or increments <= 0:
        raise ValueError("motor encoder increments unknown: set cia402.motor_increments_per_rev "
                         "(the EDS and the drive give no 0x608F)")
    velocity = cia.velocity_rad_s_per_unit or 2.0 * math.pi / increments
    return Cia402Units(float(rated_torque_mnm), int(increments), velocity,
                       cia.second_encoder_increments_per_rad)


def _od_default(od, index: int, sub: int):
    try:
        obj = od[index]
        if not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = obj[sub]
    except KeyError:
        return None
    return obj.value if obj.value is not None else obj.default


def check_cia402_params(p: CanParams, cia: Cia402Params, units: Cia402Units,
                        period_s: float) -> None:
    """Rules across the cia402, can and period values; ValueError naming the fields."""
    max_torque = _INT16_MAX * units.torque_nm_per_unit
    if p.torque_limit_nm > max_torque:
        raise ValueError(f"'can.torque_limit_nm' = {p.torque_limit_nm} N m is beyond what the "
                         f"target torque 0x6071 can carry: 32767 per mille of the rated torque "
                         f"{units.rated_torque_nm:g} N m = {max_torque:.3f} N m")
    if cia.heartbeat_timeout_s <= cia.heartbeat_period_ms * 1e-3:
        raise ValueError(f"'cia402.heartbeat_timeout_s' = {cia.heartbeat_timeout_s} s must "
                         f"exceed the heartbeat period 'cia402.heartbeat_period_ms' = "
                         f"{cia.heartbeat_period_ms} ms")
    sync = cia.sync_cob_id
    restricted = next((r for r in RESTRICTED_COB_IDS if r[0] <= sync <= r[1]), None)
    if restricted is not None:
        raise ValueError(f"'cia402.sync_cob_id' = 0x{sync:03X} lies in CiA 301's restricted "
                         f"CAN-IDs 0x{restricted[0]:03X}..0x{restricted[1]:03X}")
    if _EMCY_IDS[0] <= sync <= _EMCY_IDS[1]:
        raise ValueError(f"'cia402.sync_cob_id' = 0x{sync:03X} is the EMCY COB-ID of node "
                         f"{sync - 0x80}")
    if cia.host_node_id == p.node_id:
        raise ValueError(f"'cia402.host_node_id' = {cia.host_node_id} is the drive's node id "
                         f"'can.node_id': the host's heartbeat would pass for the drive's")
    if cia.drive_consumer_time_ms and \
            cia.drive_consumer_time_ms <= cia.host_heartbeat_period_ms:
        raise ValueError(f"'cia402.drive_consumer_time_ms' = {cia.drive_consumer_time_ms} ms "
                         f"must exceed the host's heartbeat period "
                         f"'cia402.host_heartbeat_period_ms' = {cia.host_heartbeat_period_ms} ms")
    if cia.disable_timeout_s < 2 * period_s:
        raise ValueError(f"'cia402.disable_timeout_s' = {cia.disable_timeout_s} s must be at "
                         f"least two periods ({2 * period_s} s): a transition takes one")
    if cia.enable_timeout_s < 2 * period_s:
        raise ValueError(f"'cia402.enable_timeout_s' = {cia.enable_timeout_s} s must be at "
                         f"least two periods ({2 * period_s} s): a transition takes one")


class Cia402Codec:
    """What the driver core asks of a codec (node id, ranges, resolutions, filters),
    for the PDO layout of config/cia402.yaml."""

    def __init__(self, node_id: int, pdo_layout: Cia402Layout, units: Cia402Units,
                 second_kind: str, path, host_node_id: int | None = None,
                 sync_id: int = SYNC_ID):
        self.node_id, self.layout, self.units, self.path = node_id, pdo_layout, units, path
        self.sync_id = sync_id
        self.second_kind = second_kind
        self.tpdo_ids = {0x180 + 0x100 * (n - 1) + node_id: n for n in pdo_layout.tpdos}
        self.rpdo_id = 0x200 + node_id
        self.emcy_id = 0x80 + node_id
        self.heartbeat_id = 0x700 + node_id
        self.sdo_tx_id, self.sdo_rx_id = 0x580 + node_id, 0x600 + node_id
        # the host's own heartbeat (0x700 + its node id), looped back on udp_multicast
        self.host_heartbeat_id = 0x700 + host_node_id if host_node_id else None
        # what only this driver sends: another host's frame on one of these is a
        # second driver for this drive (or this host node id, or this SYNC)
        self.exclusive_ids = {sync_id, self.rpdo_id} | \
            ({self.host_heartbeat_id} if host_node_id else set())
        self.own_ids = {0, self.sdo_rx_id} | self.exclusive_ids
        if sync_id in self.tpdo_ids or sync_id in (self.emcy_id, self.heartbeat_id,
                                                   self.sdo_tx_id):
            raise ValueError(f"'cia402.sync_cob_id' = 0x{sync_id:03X} is one of drive "
                             f"{node_id}'s own COB-IDs")
        self._rpdo = pdo_layout.rpdos[1]

    def resolution(self, kind: FrameKind, field: str) -> float:
        if field == "applied_torque_nm":
            return self.units.torque_nm_per_unit
        if field == "deflection_rad":
            return 1.0 / self.units.second_increments_per_rad
        raise KeyError(field)

    def value_range(self, kind: FrameKind, field: str) -> tuple[float, float]:
        if field == "deflection_rad":
            if self.second_kind != "deflection":
                return -math.inf, math.inf
            top = INT32_MAX / self.units.second_increments_per_rad
            return -top, top
        if field == "applied_torque_nm":
            top = _INT16_MAX * self.units.torque_nm_per_unit
            return -top, top
        raise KeyError(field)

    def cob_ids(self) -> list[int]:
        """Every COB-ID the drive or this driver sends (NMT aside: shared by all hosts)."""
        return sorted(set(self.tpdo_ids) | {self.emcy_id, self.heartbeat_id, self.sdo_tx_id,
                                            self.sdo_rx_id} | self.exclusive_ids)

    def receive_filters(self) -> list[dict]:
        """The drive's frames, and the ones only this driver sends (SocketCAN does not
        hand a socket its own: there one is another host's)."""
        ids = sorted(self.tpdo_ids) + [self.emcy_id, self.heartbeat_id, self.sdo_tx_id] + \
            sorted(self.exclusive_ids)
        return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]

    def torque_units(self, torque_nm: float) -> int:
        """Target torque 0x6071 [per mille of the rated torque], rounded, within INT16."""
        units = round(torque_nm / self.units.torque_nm_per_unit)
        return max(-_INT16_MAX, min(_INT16_MAX, units))

    def encode_nmt(self, command: int) -> can.Message:
        """An NMT command (1 start, 2 stop, 0x80 pre-operational) to this drive."""
        return can.Message(arbitration_id=0, data=bytes([command, self.node_id]),
                           is_extended_id=False)

    def encode_host_heartbeat(self) -> can.Message:
        """The host's heartbeat: its NMT state OPERATIONAL (5)."""
        return can.Message(arbitration_id=self.host_heartbeat_id, data=b"\x05",
                           is_extended_id=False)

    def encode_rpdo(self, controlword: int, torque_units: int) -> can.Message:
        values = {CONTROLWORD: controlword, TARGET_TORQUE: torque_units}
        data = b"".join(m.encode(values.get(m.key, 0)) for m in self._rpdo)
        return can.Message(arbitration_id=self.rpdo_id, data=data, is_extended_id=False)
