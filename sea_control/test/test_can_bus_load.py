"""The bus load per actuator (sea_control.can.bus_load) and the figures docs/can.md
gives for it."""
from pathlib import Path

import pytest

from sea_control.can.bus_load import cia402_load, dbc_load, frame_bits
from sea_control.can.config import load_can_config
from sea_control.params import load_stack_config

DOC = Path(__file__).resolve().parents[2] / "docs" / "can.md"


def test_frame_bits_are_the_can_specifications():
    # an 8-byte standard frame: 111 bits unstuffed, 135 at worst (the CAN literature's
    # 55 + 10 n); a SYNC (no data) 47 / 55
    assert (frame_bits(8, False), frame_bits(8, True)) == (111, 135)
    assert (frame_bits(0, False), frame_bits(0, True)) == (47, 55)
    with pytest.raises(ValueError, match="0..8 bytes"):
        frame_bits(9, True)


def test_the_documented_loads_are_what_the_frames_give():
    period, bitrate = load_stack_config().sample_time_s, load_can_config().bitrate
    text = DOC.read_text()
    for load in (dbc_load(period, bitrate), cia402_load(period, bitrate)):
        d = load.as_dict()
        row = (f"| `{d['protocol']}` | {d['nominal_percent']} % | "
               f"{d['worst_case_percent']} % | {d['fit']} |")
        assert row in text, row
    # half the rate, more than twice as many (the heartbeats do not halve)
    assert dbc_load(2 * period, bitrate).fit > 2 * dbc_load(period, bitrate).fit
