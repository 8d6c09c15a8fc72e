"""The DBC codec (sea_control.can.codec): round trips, scaling, IDs, malformed frames, fuzz."""
import math

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sea_control.can.codec import (FAULT_FLAGS, AliveCounterCheck, CommandFrame, CounterVerdict,
                                   FaultFrame, FrameKind, HeartbeatFrame, KinematicsFrame,
                                   Rejected, RejectReason, SeaCodec, StatusFrame)

K_SPRING = 5000.0  # N m/rad, config/sea.yaml


@pytest.fixture(scope="module")
def codec():
    return SeaCodec(1)


def _status(**over):
    values = dict(deflection_rad=0.0123456, applied_torque_nm=-9.87654, command_counter=5,
                  enabled=True, command_timeout=False, fault=False, torque_limited=True,
                  counter=15, deflection_overrange=False)
    return StatusFrame(**(values | over))


RECORDS = [
    CommandFrame(motor_torque_nm=-3.14159, enable=True, fault_reset=False, counter=9),
    _status(),
    KinematicsFrame(link_angle_rad=-1.234567, motor_velocity_rad_s=123.45,
                    link_velocity_rad_s=-2.345, counter=4),
    FaultFrame(active=True, flags=frozenset({"DeflectionLimit", "OverCurrent"}), code=4, counter=2),
    HeartbeatFrame(state=2, motor_current_a=-1.234, temperature_c=41.0, bus_voltage_v=47.5,
                   tx_error_count=3, rx_error_count=250, counter=11),
]


@pytest.mark.parametrize("record", RECORDS, ids=lambda r: type(r).__name__)
def test_round_trip_on_the_grid_is_exact(codec, record):
    msg = codec.encode(record)
    assert msg.dlc == len(msg.data) and not msg.is_extended_id
    back = codec.decode(msg)
    assert type(back) is type(record)
    for name, value in vars(record).items():
        got = getattr(back, name)
        if isinstance(value, float):
            assert got == pytest.approx(value, abs=1e-12), name
        else:
            assert got == value, name


def test_scaling_covers_the_ranges_and_resolutions_asked_for(codec):
    res = codec.resolution(FrameKind.STATUS, "deflection_rad")
    lo, hi = codec.value_range(FrameKind.STATUS, "deflection_rad")
    assert res <= 1e-7 and lo <= -0.01 and hi >= 0.01
    # force quantisation added by the bus: one bit of deflection in spring torque
    assert K_SPRING * res == pytest.approx(5e-5)
    for kind, name in ((FrameKind.COMMAND, "motor_torque_nm"),
                       (FrameKind.STATUS, "applied_torque_nm")):
        lo, hi = codec.value_range(kind, name)
        assert codec.resolution(kind, name) <= 1e-4 and lo <= -10.0 and hi >= 10.0


@given(st.floats(-0.08, 0.08), st.floats(-80.0, 80.0))
def test_quantisation_error_is_at_most_half_a_bit(deflection, torque):
    codec = SeaCodec(1)
    back = codec.decode(codec.encode(_status(deflection_rad=deflection, applied_torque_nm=torque)))
    assert abs(back.deflection_rad - deflection) <= 0.5e-8 + 1e-15
    assert abs(back.applied_torque_nm - torque) <= 0.5e-5 + 1e-12


def test_encode_clips_to_the_signal_range_and_refuses_non_finite(codec):
    back = codec.decode(codec.encode(CommandFrame(1e6, True, False, 0)))
    assert back.motor_torque_nm == pytest.approx(codec.value_range(FrameKind.COMMAND,
                                                                   "motor_torque_nm")[1])
    with pytest.raises(ValueError, match="non-finite"):
        codec.encode(CommandFrame(math.nan, True, False, 0))
    with pytest.raises(ValueError, match="outside"):
        codec.encode(CommandFrame(0.0, True, False, 16))
    with pytest.raises(ValueError, match="unknown fault flag"):
        codec.encode(FaultFrame(True, frozenset({"Gremlins"}), 0, 0))


def test_node_id_is_added_to_the_dbc_base_ids():
    one, two = SeaCodec(1), SeaCodec(2)
    assert one.ids[FrameKind.STATUS] == 0x200 + 1 and two.ids[FrameKind.STATUS] == 0x200 + 2
    assert not set(one.ids.values()) & set(two.ids.values())
    # a frame of node 2 is "foreign" to node 1, not malformed
    got = one.decode(two.encode(_status()))
    assert isinstance(got, Rejected) and got.reason is RejectReason.FOREIGN_NODE
    assert one.receive_filters() == [{"can_id": one.ids[k], "can_mask": 0x7FF, "extended": False}
                                     for k in (FrameKind.FAULT, FrameKind.KINEMATICS,
                                               FrameKind.STATUS, FrameKind.HEARTBEAT,
                                               FrameKind.COMMAND)]


@pytest.mark.parametrize("node_id", [0, 128, -1, 1.0, True, "1"])
def test_bad_node_ids_are_refused(node_id):
    with pytest.raises(ValueError, match="node id"):
        SeaCodec(node_id)


def test_a_dbc_without_our_frames_is_refused(tmp_path):
    bad = tmp_path / "bad.dbc"
    bad.write_text('VERSION ""\n\nBS_:\n\nBU_: A\n\nBO_ 256 Other: 1 A\n'
                   ' SG_ X : 0|8@1+ (1,0) [0|255] "" A\n')
    with pytest.raises(ValueError, match="no message SEA_Fault"):
        SeaCodec(1, bad)
    with pytest.raises(ValueError, match="cannot load"):
        SeaCodec(1, tmp_path / "missing.dbc")


def _reason(codec, **fields):
    fields.setdefault("is_extended_id", False)  # python-can's default is True
    got = codec.decode(can.Message(check=False, **fields))
    assert isinstance(got, Rejected)
    return got.reason


def test_malformed_frames_are_typed_rejections(codec):
    sid = codec.ids[FrameKind.STATUS]
    good = codec.encode(_status()).data
    assert _reason(codec, arbitration_id=sid, data=good[:7], dlc=7) is RejectReason.WRONG_DLC
    assert _reason(codec, arbitration_id=sid, data=good + b"\0", dlc=9) is RejectReason.WRONG_DLC
    # DLC field and payload disagree
    assert _reason(codec, arbitration_id=sid, data=good, dlc=4) is RejectReason.WRONG_DLC
    assert _reason(codec, arbitration_id=0x555, data=good) is RejectReason.UNKNOWN_ID
    assert _reason(codec, arbitration_id=0x200, data=good) is RejectReason.UNKNOWN_ID  # node 0
    assert _reason(codec, arbitration_id=sid, data=good, is_extended_id=True) \
        is RejectReason.EXTENDED_ID
    assert _reason(codec, arbitration_id=sid, is_remote_frame=True, dlc=8) \
        is RejectReason.REMOTE_FRAME
    assert _reason(codec, arbitration_id=0x40, is_error_frame=True, data=bytes(8)) \
        is RejectReason.ERROR_FRAME
    assert _reason(codec, arbitration_id=sid, data=good, is_fd=True) is RejectReason.FD_FRAME
    assert codec.decode(object()).reason is RejectReason.NOT_A_FRAME
    assert codec.decode_raw("0x201", good).reason is RejectReason.NOT_A_FRAME


FRAME_FIELDS = dict(
    arbitration_id=st.one_of(st.integers(-2**40, 2**40), st.integers(0, 0x7FF),
                             st.sampled_from([0x81, 0x101, 0x181, 0x201, 0x701, 0x202])),
    data=st.one_of(st.none(), st.binary(max_size=72)),
    dlc=st.one_of(st.none(), st.integers(-5, 80)),
    is_extended_id=st.booleans(), is_remote_frame=st.booleans(),
    is_error_frame=st.booleans(), is_fd=st.booleans())


@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(**FRAME_FIELDS)
def test_fuzz_decoder_never_raises(codec, **frame):
    got = codec.decode(can.Message(check=False, **frame))
    assert isinstance(got, (Rejected, CommandFrame, StatusFrame, KinematicsFrame, FaultFrame,
                            HeartbeatFrame))
    got = codec.decode_raw(**frame)
    assert isinstance(got, (Rejected, CommandFrame, StatusFrame, KinematicsFrame, FaultFrame,
                            HeartbeatFrame))


@settings(max_examples=1000, deadline=None)
@given(kind=st.sampled_from(list(FrameKind)), payload=st.binary(min_size=8, max_size=8))
def test_fuzz_any_payload_of_the_right_length_decodes_within_range(codec, kind, payload):
    length = codec.encode(RECORDS[[FrameKind.COMMAND, FrameKind.STATUS, FrameKind.KINEMATICS,
                                   FrameKind.FAULT, FrameKind.HEARTBEAT].index(kind)]).dlc
    got = codec.decode_raw(codec.ids[kind], payload[:length], dlc=length)
    assert not isinstance(got, Rejected)
    assert 0 <= got.counter <= 15
    for name, value in vars(got).items():
        if isinstance(value, float):
            lo, hi = codec.value_range(kind, name)
            assert math.isfinite(value) and lo - 1e-9 <= value <= hi + 1e-9
    if isinstance(got, FaultFrame):
        assert got.flags <= set(FAULT_FLAGS)


def _verdicts(counters, max_jump=3):
    check = AliveCounterCheck(max_jump)
    return [check.check(c)[0] for c in counters]


def test_alive_counter_verdicts():
    V = CounterVerdict
    assert _verdicts([14, 15, 0, 1]) == [V.FIRST, V.OK, V.OK, V.OK]        # wraps at 16
    assert _verdicts([3, 5, 8]) == [V.FIRST, V.LOST, V.LOST]
    assert _verdicts([3, 3, 4]) == [V.FIRST, V.REPEATED, V.OK]              # stuck sender
    assert _verdicts([3, 2, 4]) == [V.FIRST, V.OUT_OF_ORDER, V.OK]          # one back
    # one corrupted frame invalidates itself only: the reference does not move
    assert _verdicts([3, 4, 12, 6, 7]) == [V.FIRST, V.OK, V.OUT_OF_ORDER, V.LOST, V.OK]
    # a sender that restarted its sequence is followed after two in a row
    assert _verdicts([3, 4, 10, 11, 12]) == [V.FIRST, V.OK, V.OUT_OF_ORDER, V.RESYNC, V.OK]
    assert not V.REPEATED.usable and not V.OUT_OF_ORDER.usable and V.LOST.usable
    with pytest.raises(ValueError):
        AliveCounterCheck(15)


@given(st.integers(0, 15), st.lists(st.integers(1, 3), max_size=50))
def test_alive_counter_steps_within_max_jump_are_always_usable(start, steps):
    check = AliveCounterCheck(3)
    check.check(start)
    c = start
    for s in steps:
        c = (c + s) % 16
        verdict, step = check.check(c)
        assert verdict.usable and step == s


def test_dbc_declares_cycle_times_and_node_bits(codec):
    attrs = {m.name: m.dbc.attributes["GenMsgCycleTime"].value
             for m in codec.db.messages if m.dbc and "GenMsgCycleTime" in m.dbc.attributes}
    assert attrs == {"SEA_Command": 1, "SEA_Kinematics": 1, "SEA_Status": 1,
                     "SEA_Heartbeat": 100}
    assert codec.node_id_bits == 7
