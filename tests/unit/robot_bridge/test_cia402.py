"""The CiA 402 tables (robot_bridge/canopen402/cia402.py) and the master's interpolation period."""

import pytest

from robot_bridge.canopen402 import cia402
from robot_bridge.canopen402.cia402 import State
from robot_bridge.canopen402.master import StartupError, _interpolation_period


@pytest.mark.parametrize("state", list(State))
def test_every_state_reads_back_from_the_statusword_it_reports(state):
    assert cia402.state_of(cia402.statusword_for(state)) is state
    assert cia402.state_of(cia402.statusword_for(state, following_error=True, target_reached=True)) is state


@pytest.mark.parametrize("word, state", [
    (0x0250, State.SWITCH_ON_DISABLED), (0x0231, State.READY_TO_SWITCH_ON), (0x0233, State.SWITCHED_ON),
    (0x0237, State.OPERATION_ENABLED), (0x0217, State.QUICK_STOP_ACTIVE), (0x0218, State.FAULT),
    (0x021F, State.FAULT_REACTION_ACTIVE), (0x0200, State.NOT_READY_TO_SWITCH_ON),
])
def test_statuswords_as_drives_send_them(word, state):
    # Bit 4 (voltage enabled), 9 (remote) and the others outside the masks do not change the state.
    assert cia402.state_of(word) is state


def test_an_undefined_pattern_is_none():
    assert cia402.state_of(0x0001) is None


@pytest.mark.parametrize("word, command", [
    (0x0006, "shutdown"), (0x000E, "shutdown"), (0x0007, "switch_on"), (0x000F, "enable_operation"),
    (0x0002, "quick_stop"), (0x000B, "quick_stop"), (0x0000, "disable_voltage"), (0x000D, "disable_voltage"),
    (0x0080, "fault_reset"), (0x008F, "fault_reset"),
])
def test_controlword_commands(word, command):
    assert cia402.command_of(word) == command


@pytest.mark.parametrize("start", [State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, State.SWITCHED_ON,
                                   State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE])
def test_the_master_reaches_operation_enabled_from_every_state_but_fault(start):
    state, steps = start, []
    while cia402.TOWARDS_ENABLED[state] is not None:
        word = cia402.TOWARDS_ENABLED[state]
        steps.append(word)
        state = cia402.next_state(state, word)
        assert len(steps) <= 4, steps
    assert state is State.OPERATION_ENABLED
    if start is State.SWITCH_ON_DISABLED:
        assert steps == [cia402.CW_SHUTDOWN, cia402.CW_SWITCH_ON, cia402.CW_ENABLE_OPERATION]


def test_fault_needs_a_rising_edge_of_bit_7():
    assert State.FAULT not in cia402.TOWARDS_ENABLED
    assert cia402.next_state(State.FAULT, cia402.CW_ENABLE_OPERATION) is State.FAULT
    assert cia402.next_state(State.FAULT, cia402.CW_FAULT_RESET, previous_controlword=0x0080) is State.FAULT
    assert cia402.next_state(State.FAULT, cia402.CW_FAULT_RESET, previous_controlword=0) is State.SWITCH_ON_DISABLED


def test_quick_stop_from_operation_enabled_holds_until_disable_voltage():
    state = cia402.next_state(State.OPERATION_ENABLED, cia402.CW_QUICK_STOP)
    assert state is State.QUICK_STOP_ACTIVE
    assert cia402.next_state(state, cia402.CW_ENABLE_OPERATION) is State.QUICK_STOP_ACTIVE
    assert cia402.next_state(state, cia402.CW_DISABLE_VOLTAGE) is State.SWITCH_ON_DISABLED


def test_emcy_payload_round_trip_and_names():
    data = cia402.encode_emcy(0x8611, 0x21, b"\x01\x02")
    assert len(data) == 8 and cia402.decode_emcy(data) == (0x8611, 0x21, b"\x01\x02\0\0\0")
    assert cia402.emcy_name(0x8611) == "following error"
    assert cia402.emcy_name(0x2399).startswith("current error")
    with pytest.raises(ValueError, match="8 bytes"):
        cia402.decode_emcy(b"\0\0")


@pytest.mark.parametrize("ts, expected", [(0.01, (10, -3)), (0.001, (1, -3)), (0.0025, (25, -4)),
                                          (0.1, (100, -3)), (0.5, (50, -2))])
def test_interpolation_period_as_value_and_index(ts, expected):
    value, index = _interpolation_period(ts)
    assert (value, index) == expected and value * 10.0 ** index == pytest.approx(ts)


def test_a_sample_time_without_an_exact_form_is_refused():
    with pytest.raises(StartupError, match="0x60C2"):
        _interpolation_period(0.0123456)
