"""The CiA 402 parameters (config/cia402.yaml), the PDO layout checked against the EDS,
and the power state machine of sea_control.can.cia402_state (plain Python, no bus)."""
from __future__ import annotations

import dataclasses

import pytest

from sea_control.can.cia402_codec import check_cia402_params, units_from_od
from sea_control.can.cia402_config import (Cia402Params, layout, load_cia402_config, load_od,
                                           parse_object)
from sea_control.can.cia402_state import (CW_QUICK_STOP, FAULT, NOT_READY, OPERATION_ENABLED,
                                          QUICK_STOP, READY, SWITCH_ON_DISABLED, SWITCHED_ON,
                                          connection_lost_state, controlword_toward,
                                          drive_transition, quick_stop_end, state_of,
                                          statusword_of)
from sea_control.can.config import load_can_config
from sea_control.params import ConfigError, config_dir

STATES = (NOT_READY, SWITCH_ON_DISABLED, READY, SWITCHED_ON, OPERATION_ENABLED, QUICK_STOP,
          FAULT)


@pytest.fixture(scope="module")
def cia() -> Cia402Params:
    return load_cia402_config()


@pytest.fixture(scope="module")
def od(cia):
    return load_od(cia, 1)


def test_shipped_files_are_valid(cia, od):
    lay = layout(cia, od)
    assert [m.key for m in lay.rpdos[1]] == [(0x6040, 0), (0x6071, 0)]
    assert sorted(lay.tpdos) == [1, 2] and lay.second_encoder == (0x2001, 0)
    assert lay.tpdo_bytes(1) == 8 and lay.tpdo_bytes(2) == 8
    assert load_can_config().protocol == "sea_dbc"   # the DBC stays the default


@pytest.mark.parametrize("text, expected", [("0x6041", (0x6041, 0)), ("0x2001:01", (0x2001, 1)),
                                            ("0x6001:1A", (0x6001, 0x1A))])
def test_objects_parse(text, expected):
    assert parse_object(text, "k") == expected


@pytest.mark.parametrize("text", ["6041", "0x6041:", "0x16041", "0x6041:0x100", "x", "0x0"])
def test_bad_objects_are_refused_naming_the_key(text):
    with pytest.raises(ValueError, match="'cia402.tpdo1_mapping'"):
        parse_object(text, "cia402.tpdo1_mapping")


@pytest.mark.parametrize("change, message", [
    (dict(rpdo1_mapping="0x6040"), "target torque 0x6071"),
    (dict(tpdo1_mapping="0x6041 0x6077"), "position actual value 0x6064"),
    (dict(tpdo2_mapping="0x606C"), "second encoder 0x2001"),
    (dict(tpdo1_mapping="0x6041 0x6077 0x6064 0x606C"), "at most 64"),
    (dict(tpdo3_mapping="0x6064"), "more than once"),
    (dict(tpdo3_mapping="0x6076"), "not PDO mappable"),
    (dict(tpdo3_mapping="0x5000"), "not in the EDS"),
    (dict(second_encoder_object="0x2FFF"), "not in the EDS"),
])
def test_a_layout_the_driver_cannot_use_is_refused(cia, od, change, message):
    with pytest.raises(ValueError, match=message):
        layout(dataclasses.replace(cia, **change), od)


def test_the_link_encoder_layout_is_accepted(cia, od):
    p = dataclasses.replace(cia, tpdo2_mapping="0x606C 0x2002", second_encoder_object="0x2002",
                            second_encoder="link")
    assert layout(p, od).second_encoder == (0x2002, 0)


def test_bad_yaml_values_name_the_file_and_key(tmp_path):
    text = (config_dir() / "cia402.yaml").read_text()
    for old, new, key in (("second_encoder: deflection", "second_encoder: motor",
                           "cia402.second_encoder"),
                          ('tpdo3_mapping: ""', 'tpdo3_mapping: "0x60"', "cia402.tpdo3_mapping"),
                          ("heartbeat_timeout_s: 0.1", "heartbeat_timeout_s: -1",
                           "cia402.heartbeat_timeout_s"),
                          ("heartbeat_period_ms: 20", "heartbeat_period_ms: 20\n      x: 1",
                           "cia402.x")):
        assert old in text
        path = tmp_path / "cia402.yaml"
        path.write_text(text.replace(old, new))
        with pytest.raises(ConfigError, match=key) as err:
            load_cia402_config(path)
        assert str(path) in str(err.value)


def test_a_missing_eds_is_named(cia):
    with pytest.raises(ValueError, match="cia402.eds_file.*does not exist"):
        load_od(dataclasses.replace(cia, eds_file="/nonexistent/drive.eds"), 1)


_HEARTBEAT_1017 = ("[1017]\nParameterName=Producer heartbeat time\nObjectType=0x7\n"
                   "DataType=0x0006\nAccessType=rw\nDefaultValue=0")


@pytest.mark.parametrize("old, new, key", [
    (_HEARTBEAT_1017, _HEARTBEAT_1017[:-1] + "-20", "[1017]"),
    (_HEARTBEAT_1017, _HEARTBEAT_1017[:-1] + "fast", "[1017]"),
    ("DefaultValue=0x007F0064", "DefaultValue=0x1FFFFFFFF", "[1016sub1]"),
])
def test_a_bad_eds_value_names_the_file_and_the_entry(cia, tmp_path, old, new, key):
    """canopen reads "fast" as no value (the heartbeat silently off) and keeps -20 (an
    SDO that fails at bring-up): refused when the EDS is read, by the YAML loader too."""
    text = (config_dir() / "sea_cia402.eds").read_text()
    assert old in text
    eds = tmp_path / "drive.eds"
    eds.write_text(text.replace(old, new))
    with pytest.raises(ValueError) as err:
        load_od(dataclasses.replace(cia, eds_file=str(eds)), 1)
    assert str(eds) in str(err.value) and key in str(err.value)
    assert len(str(err.value).splitlines()) == 1
    yaml = tmp_path / "cia402.yaml"
    yaml.write_text((config_dir() / "cia402.yaml").read_text().replace(
        'eds_file: ""', f'eds_file: "{eds}"'))
    with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
        load_cia402_config(yaml)


@pytest.mark.parametrize("change, key", [
    (dict(host_node_id=1), "cia402.host_node_id"),
    (dict(drive_consumer_time_ms=20), "cia402.drive_consumer_time_ms"),
    (dict(disable_timeout_s=0.001), "cia402.disable_timeout_s"),
])
def test_host_heartbeat_and_stop_values_that_cannot_work_are_refused(cia, od, change, key):
    params = load_can_config()          # node id 1, the drive's
    units = units_from_od(cia, od)
    check_cia402_params(params, cia, units, 0.001)
    with pytest.raises(ValueError, match=key):
        check_cia402_params(params, dataclasses.replace(cia, **change), units, 0.001)


# -- the power state machine ---------------------------------------------------------------

@pytest.mark.parametrize("start", [SWITCH_ON_DISABLED, READY, SWITCHED_ON, OPERATION_ENABLED])
@pytest.mark.parametrize("option", range(0, 9))
def test_quick_stop_ends_where_the_option_code_says(start, option):
    """The stop's controlword from any state with no fault: no torque, and the end
    state of 0x605A once the drive is where quick stop leaves it."""
    state = drive_transition(start, CW_QUICK_STOP, 0x0F)
    if state == QUICK_STOP:
        state = quick_stop_end(option)
    assert state == (QUICK_STOP if start == OPERATION_ENABLED and option >= 5
                     else SWITCH_ON_DISABLED)
    # held: quick stop again changes nothing
    assert drive_transition(state, CW_QUICK_STOP, CW_QUICK_STOP) == state


@pytest.mark.parametrize("abort, expected", [(0, OPERATION_ENABLED), (1, FAULT),
                                             (2, SWITCH_ON_DISABLED), (3, SWITCH_ON_DISABLED)])
def test_losing_the_host_takes_the_0x6007_reaction_while_powered(abort, expected):
    assert connection_lost_state(OPERATION_ENABLED, abort, 2) == expected
    assert connection_lost_state(SWITCH_ON_DISABLED, abort, 2) == SWITCH_ON_DISABLED
    assert connection_lost_state(OPERATION_ENABLED, 3, 6) == QUICK_STOP

@pytest.mark.parametrize("state", STATES)
def test_statuswords_read_back_as_their_state(state):
    assert state_of(statusword_of(state)) == state
    assert state_of(statusword_of(state, internal_limit=True)) == state


def _walk(state, enable, steps=6):
    """Where a drive ends after ``steps`` periods of controlword_toward."""
    previous = 0
    for _ in range(steps):
        cw = controlword_toward(state, enable)
        state, previous = drive_transition(state, cw, previous), cw
    return state


@pytest.mark.parametrize("start", [SWITCH_ON_DISABLED, READY, SWITCHED_ON, OPERATION_ENABLED,
                                   QUICK_STOP, NOT_READY])
def test_the_controlword_leads_every_state_to_the_one_wanted(start):
    assert _walk(start, enable=True) == OPERATION_ENABLED
    assert _walk(start, enable=False) == SWITCHED_ON


def test_operation_enabled_is_one_step_from_switched_on():
    assert drive_transition(SWITCHED_ON, controlword_toward(SWITCHED_ON, True), 0x07) == \
        OPERATION_ENABLED
    # and disabling is one step back: torque off, power stage ready
    assert drive_transition(OPERATION_ENABLED, controlword_toward(OPERATION_ENABLED, False),
                            0x0F) == SWITCHED_ON


def test_fault_is_left_only_on_a_rising_edge_of_fault_reset():
    assert _walk(FAULT, enable=True) == FAULT          # no reset asked: stays
    cw = controlword_toward(FAULT, True, fault_reset=True)
    assert cw & 0x80
    assert drive_transition(FAULT, cw, 0x00) == SWITCH_ON_DISABLED
    assert drive_transition(FAULT, cw, cw) == FAULT    # held high: no edge, no reset
