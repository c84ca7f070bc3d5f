"""CAN frames, ids, fixed point and E2E protection of the robot bridge (robot_bridge/clarke_can/can_ids.py, e2e.py, frames.py)."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from can_support import reset, timed_out, unpack_command, unpack_feedback, unpack_heartbeat
from common.errors import ValidationError
from robot_bridge.clarke_can import (ACCEPTED, COUNTER_MODULUS, FD_LENGTHS, POSITION_MAX_M,
                                       POSITION_MIN_M, AliveCounter, AliveCounters, CommandFrame,
                                       E2EChecker, E2EStatus, FeedbackFrame, FeedbackStatus, Frame,
                                       HeartbeatFrame, Kind, NodeState, crc8_sae_j1850, decode,
                                       e2e_crc, frame_id, pack_command, pack_feedback,
                                       pack_heartbeat, parse_id, position_m_from_raw,
                                       raw_from_position_m)

robot_ids = st.none() | st.integers(0, 255)
segments = st.integers(0, 15)
joints = st.integers(0, 15)
counters = st.integers(0, COUNTER_MODULUS - 1)
# any finite displacement: mostly near the int16 range, sometimes far outside it
displacements = st.floats(-0.05, 0.05, allow_nan=False) | st.floats(allow_nan=False, allow_infinity=False)


def crc8_bitwise(data: bytes) -> int:
    """CRC-8 SAE J1850 written from its definition: MSB-first shift register, poly 0x1D, init/xorout 0xFF."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) if crc & 0x80 else (crc << 1)
            crc &= 0xFF
    return crc ^ 0xFF


def expected_raw(x: float) -> int:
    """The int16 a displacement must become: nearest LSB, clipped, never wrapped."""
    return int(min(max(np.rint(min(max(x, -1.0), 1.0) * 1e6), -32768), 32767))


def one_of_each_kind(robot_id=None):
    """A classic command, an FD command, a feedback and a heartbeat frame."""
    rng = np.random.default_rng(7)
    classic, _ = pack_command(3, rng.uniform(-0.02, 0.02, 5), 4, robot_id=robot_id)
    fd, _ = pack_command(3, rng.uniform(-0.02, 0.02, 7), 4, fd=True, robot_id=robot_id)
    return {"command": classic[0], "command_last": classic[1], "command_fd": fd[0],
            "feedback": pack_feedback(3, 2, 0.0123, FeedbackStatus.NOT_HOMED, 9, robot_id=robot_id),
            "heartbeat": pack_heartbeat(3, 2, NodeState.OPERATIONAL, 9, robot_id=robot_id)}


# --- CRC -----------------------------------------------------------------------------------------

def test_crc8_sae_j1850_check_value_is_0x4b_for_both_implementations():
    """CRC-8 SAE J1850 (init 0xFF, xorout 0xFF) of b"123456789" is 0x4B, bitwise and table-driven."""
    assert crc8_bitwise(b"123456789") == 0x4B
    assert crc8_sae_j1850(b"123456789") == 0x4B
    assert crc8_sae_j1850(b"") == 0x00  # init 0xFF xor final 0xFF


@given(st.binary(max_size=80))
def test_table_crc_equals_bitwise_crc_for_any_bytes(data):
    """The module's table-driven CRC equals the bitwise definition on arbitrary data."""
    assert crc8_sae_j1850(data) == crc8_bitwise(data)


def test_e2e_crc_covers_data_id_low_byte_then_high_byte_then_payload():
    """The CRC byte is taken over (id & 0xFF, (id >> 8) & 0xFF, data[1:]) of the 16-bit data id."""
    payload = bytes([0x05, 0x34, 0x12])
    assert e2e_crc(0x123, payload) == crc8_bitwise(bytes([0x23, 0x01]) + payload)
    assert e2e_crc(0x07_0123, payload) == crc8_bitwise(bytes([0x23, 0x01]) + payload)  # robot id not covered
    frame = pack_feedback(2, 3, 0.0, 0, 5)
    assert frame.data[0] == crc8_bitwise(bytes([frame.arbitration_id & 0xFF, frame.arbitration_id >> 8]) + frame.data[1:])


# --- identifiers ---------------------------------------------------------------------------------

def test_frame_id_follows_the_documented_bit_layout():
    """id = kind<<8 | segment<<4 | index, with robot_id<<16 for extended ids."""
    assert frame_id(Kind.COMMAND, 2, 3) == 0x123
    assert frame_id(Kind.FEEDBACK, 15, 15) == 0x2FF
    assert frame_id(Kind.HEARTBEAT, 0, 4) == 0x304
    assert frame_id(Kind.ESTOP, 0, 0) == 0x000
    assert frame_id(Kind.FEEDBACK, 1, 4, robot_id=7) == 0x07_0214
    assert frame_id(Kind.HEARTBEAT, 15, 15, robot_id=255) == 0xFF_03FF


@given(kind=st.sampled_from(list(Kind)), segment=segments, index=joints, robot_id=robot_ids)
def test_parse_id_inverts_frame_id(kind, segment, index, robot_id):
    """parse_id(frame_id(k, s, i, r), extended) == (k, s, i, r) for every valid field."""
    ident = frame_id(kind, segment, index, robot_id)
    assert parse_id(ident, robot_id is not None) == (kind, segment, index, robot_id)


def test_every_standard_id_either_parses_back_to_itself_or_is_rejected():
    """All 2048 standard ids: kinds 0..3 parse and rebuild the id, kinds 4..7 raise ValidationError."""
    for ident in range(0x800):
        if ident >> 8 >= 4:
            with pytest.raises(ValidationError):
                parse_id(ident, False)
        else:
            kind, segment, index, robot_id = parse_id(ident, False)
            assert robot_id is None and frame_id(kind, segment, index) == ident


@pytest.mark.parametrize("ident", [0x0400_0000, 0x1FFF_FFFF, 0x00_0400, 0x00_FF00])
def test_extended_ids_outside_the_scheme_are_rejected(ident):
    """An extended id with bits above the robot id or an unknown kind raises ValidationError."""
    with pytest.raises(ValidationError):
        parse_id(ident, True)


def test_commands_win_arbitration_over_feedback_and_heartbeats():
    """Every command id is lower (higher priority) than every feedback id, and those than heartbeats."""
    ids = {kind: [frame_id(kind, s, i) for s in range(16) for i in range(16)] for kind in Kind}
    assert max(ids[Kind.ESTOP]) < min(ids[Kind.COMMAND])
    assert max(ids[Kind.COMMAND]) < min(ids[Kind.FEEDBACK])
    assert max(ids[Kind.FEEDBACK]) < min(ids[Kind.HEARTBEAT])
    assert max(ids[Kind.HEARTBEAT]) <= 0x7FF


@pytest.mark.parametrize(("args", "named", "value"), [
    ((4, 0, 0), "kind", "4"), ((-1, 0, 0), "kind", "-1"), ((1, 16, 0), "segment", "16"),
    ((1, -1, 0), "segment", "-1"), ((1, 0, 16), "index", "16"), ((1, 0, 0, 256), "robot_id", "256"),
    ((1, 0, 0, -1), "robot_id", "-1"), ((1.0, 0, 0), "kind", "1.0"), ((True, 0, 0), "kind", "True"),
    ((1, "2", 0), "segment", "'2'"),
])
def test_frame_id_rejects_out_of_range_fields_naming_them(args, named, value):
    """frame_id raises ValidationError naming the field and its value."""
    with pytest.raises(ValidationError, match=named) as info:
        frame_id(*args)
    assert str(info.value).endswith(f"got {value}")


def test_frame_rejects_invalid_fields_with_validation_error():
    """Frame checks id range, bytes type and payload length (classic <= 8, FD lengths only)."""
    for bad in (dict(arbitration_id=0x800, data=b""), dict(arbitration_id=-1, data=b""),
                dict(arbitration_id=0x2000_0000, data=b"", is_extended_id=True),
                dict(arbitration_id=1, data=bytes(9)), dict(arbitration_id=1, data=bytes(9), is_fd=True),
                dict(arbitration_id=1, data="ab"), dict(arbitration_id=1, data=3),
                dict(arbitration_id=1, data=b"", is_fd=1)):
        with pytest.raises(ValidationError):
            Frame(**bad)
    assert Frame(1, bytearray(b"ab")).data == b"ab"
    assert Frame(0x1FFF_FFFF, bytes(64), True, True).data == bytes(64)


# --- fixed point ---------------------------------------------------------------------------------

def lsb(x: float) -> float:
    """The unclipped number of LSBs of a displacement (1 um each)."""
    return float(np.rint(min(max(x, -1.0), 1.0) * 1e6))


@given(displacements)
def test_fixed_point_rounds_to_the_nearest_micrometre_and_saturates_without_wrapping(x):
    """raw = clip(round(x / 1 um)); the flag is set exactly when clipping happened; decoding inverts it."""
    raw, saturated = raw_from_position_m(x)
    assert int(raw) == expected_raw(x)
    assert bool(saturated) == (not -32768 <= lsb(x) <= 32767)
    back = float(position_m_from_raw(raw))
    if saturated:
        assert back == (POSITION_MAX_M if x > 0 else POSITION_MIN_M)  # the sign survives: no wrap
    else:
        assert abs(back - x) <= 0.5e-6 + 1e-15


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_never_packed(bad):
    """NaN and Inf raise ValidationError from every packer, and no counter value is consumed."""
    bank = AliveCounters()
    with pytest.raises(ValidationError, match="finite"):
        pack_command(0, [0.0, bad, 0.0], bank)
    with pytest.raises(ValidationError, match="finite"):
        pack_feedback(0, 1, bad, 0, bank)
    with pytest.raises(ValidationError, match="finite"):
        raw_from_position_m([0.0, bad])
    assert bank.next(frame_id(Kind.COMMAND, 0, 0)) == 0 and bank.next(frame_id(Kind.FEEDBACK, 0, 1)) == 0


# --- command frames ------------------------------------------------------------------------------

@given(n=st.integers(3, 12), seed=st.integers(0, 2**32 - 1), segment=segments, robot_id=robot_ids,
       counter=counters, outside=st.floats(0.0, 1.0))
def test_classic_command_round_trip_for_any_n_and_any_values(n, seed, segment, robot_id, counter, outside):
    """pack_command -> unpack_command returns the clipped targets within 0.5 um, flags exactly the clipped joints."""
    rng = np.random.default_rng(seed)
    targets = rng.uniform(-0.03, 0.03, n)
    wild = rng.random(n) < outside
    targets[wild] = rng.uniform(-0.2, 0.2, wild.sum())
    frames, saturated = pack_command(segment, targets, counter, robot_id=robot_id)
    assert len(frames) == math.ceil(n / 3)
    assert [len(f.data) for f in frames] == [2 + 2 * min(3, n - 3 * k) for k in range(len(frames))]
    assert all(not f.is_fd and f.is_extended_id == (robot_id is not None) for f in frames)
    assert [parse_id(f.arbitration_id, f.is_extended_id) for f in frames] == [
        (Kind.COMMAND, segment, k, robot_id) for k in range(len(frames))]
    assert all(f.data[1] == counter for f in frames)  # counter | 0 << 4
    expected = np.array([expected_raw(x) for x in targets]) * 1e-6
    np.testing.assert_allclose(unpack_command(reversed(frames)), expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(unpack_command(frames, n=n), unpack_command(frames))
    assert saturated.tolist() == [not -32768 <= lsb(x) <= 32767 for x in targets]


@given(n=st.integers(1, 16), seed=st.integers(0, 2**32 - 1), robot_id=robot_ids)
def test_fd_command_is_one_frame_of_a_valid_fd_length_with_zero_padding(n, seed, robot_id):
    """With fd=True all n targets go in frame 0, DLC rounded up to an FD length, padded with zeros."""
    targets = np.random.default_rng(seed).uniform(-0.04, 0.04, n)
    frames, saturated = pack_command(5, targets, 3, fd=True, robot_id=robot_id)
    assert len(frames) == 1
    frame = frames[0]
    assert frame.is_fd and parse_id(frame.arbitration_id, frame.is_extended_id)[2] == 0
    assert len(frame.data) == min(size for size in FD_LENGTHS if size >= 2 + 2 * n)
    assert frame.data[2 + 2 * n:] == bytes(len(frame.data) - 2 - 2 * n)
    np.testing.assert_allclose(unpack_command(frames, n=n), [expected_raw(x) * 1e-6 for x in targets], atol=1e-12)
    assert saturated.tolist() == [not -32768 <= lsb(x) <= 32767 for x in targets]


def test_counter_argument_forms_give_each_frame_its_id_counter():
    """An int is used for every frame; AliveCounters advances per id; a list gives one per frame."""
    targets = np.zeros(7)
    frames, _ = pack_command(0, targets, 6)
    assert [f.data[1] & 0xF for f in frames] == [6, 6, 6]
    bank = AliveCounters()
    for cycle in range(20):
        frames, _ = pack_command(0, targets, bank)
        assert [f.data[1] & 0xF for f in frames] == [cycle % 15] * 3
    bank[frame_id(Kind.COMMAND, 0, 1)].next()  # one id runs ahead: only its frame shows it
    frames, _ = pack_command(0, targets, bank)
    assert [f.data[1] & 0xF for f in frames] == [5, 6, 5]
    single = AliveCounter(start=14)
    frames, _ = pack_command(0, targets, [1, single, 13])
    assert [f.data[1] & 0xF for f in frames] == [1, 14, 13] and single.value == 0


@pytest.mark.parametrize("counter", [15, -1, 1.0, None, "3", [1, 2], AliveCounter()])
def test_bad_counters_are_rejected(counter):
    """Counter 15, negative, non-int, a list of the wrong length and one AliveCounter for 3 ids raise."""
    with pytest.raises(ValidationError, match="counter"):
        pack_command(0, np.zeros(7), counter)


def test_alive_counter_runs_0_to_14_and_wraps_without_15():
    """AliveCounter.next yields 0..14 then 0 again; 15 is never produced."""
    counter = AliveCounter()
    values = [counter.next() for _ in range(45)]
    assert values == list(range(15)) * 3
    assert 15 not in values


@pytest.mark.parametrize(("kwargs", "named"), [
    (dict(segment=16, targets_m=[0.0] * 3), "segment"), (dict(segment=0, targets_m=[0.0] * 17), "shape"),
    (dict(segment=0, targets_m=[]), "shape"), (dict(segment=0, targets_m=[[0.0] * 3]), "shape"),
    (dict(segment=0, targets_m=["a", 0.0, 0.0]), "numeric"),
    (dict(segment=0, targets_m=[0.0] * 3, robot_id=256), "robot_id"),
])
def test_pack_command_rejects_bad_arguments_naming_them(kwargs, named):
    """Bad segment, joint count, shape, type or robot id raise ValidationError naming the problem."""
    with pytest.raises(ValidationError, match=named):
        pack_command(counter=0, **kwargs)


def test_unpack_command_rejects_incomplete_or_mixed_frame_sets():
    """A missing, duplicated, foreign or n-inconsistent frame set raises ValidationError."""
    frames, _ = pack_command(1, np.full(7, 0.001), 0)
    other, _ = pack_command(2, np.full(7, 0.001), 0)
    for bad in ([], frames[1:], frames[:1] + frames[:1] + frames[2:], [frames[0], other[1], frames[2]],
                [frames[0], frames[2], frames[1], frames[0]]):
        with pytest.raises(ValidationError):
            unpack_command(bad)
    with pytest.raises(ValidationError, match="n = 6"):
        unpack_command(frames, n=6)
    fd, _ = pack_command(1, np.full(5, 0.001), 0, fd=True)
    with pytest.raises(ValidationError, match="padding"):
        unpack_command(fd, n=4)
    with pytest.raises(ValidationError):
        unpack_command([pack_feedback(1, 0, 0.0, 0, 0)])


# --- feedback and heartbeat ----------------------------------------------------------------------

@given(segment=segments, joint=joints, position=displacements, status=st.integers(0, 7),
       counter=counters, robot_id=robot_ids)
def test_feedback_round_trip_sets_the_saturated_flag_when_the_position_clips(segment, joint, position, status,
                                                                            counter, robot_id):
    """unpack_feedback(pack_feedback(...)) returns the fields; a clipped position adds SATURATED."""
    frame = pack_feedback(segment, joint, position, status, counter, robot_id=robot_id)
    assert len(frame.data) == 4 and not frame.is_fd
    seg, jnt, pos, got_status, got_counter = unpack_feedback(frame)
    _, clipped = raw_from_position_m(position)
    assert (seg, jnt, got_counter) == (segment, joint, counter)
    assert pos == expected_raw(position) * 1e-6
    assert got_status == (status | (FeedbackStatus.SATURATED if clipped else 0))
    assert isinstance(got_status, FeedbackStatus)


@given(segment=segments, joint=joints, state=st.sampled_from(list(NodeState)), counter=counters,
       robot_id=robot_ids)
def test_heartbeat_round_trip(segment, joint, state, counter, robot_id):
    """unpack_heartbeat(pack_heartbeat(...)) returns segment, joint, state and counter; DLC is 2."""
    frame = pack_heartbeat(segment, joint, state, counter, robot_id=robot_id)
    assert len(frame.data) == 2 and frame.data[1] == counter | state << 4
    assert unpack_heartbeat(frame) == (segment, joint, state, counter)


def test_decode_dispatches_by_kind_to_a_dataclass():
    """decode returns CommandFrame, FeedbackFrame or HeartbeatFrame by the id's kind, robot id included."""
    frames = one_of_each_kind(robot_id=9)
    command = decode(frames["command_last"])
    assert isinstance(command, CommandFrame) and command.first_joint == 3 and len(command.targets_m) == 2
    assert command.robot_id == 9 and command.frame_index == 1 and not command.is_fd
    fd = decode(frames["command_fd"])
    assert isinstance(fd, CommandFrame) and fd.is_fd and len(fd.targets_m) == 7  # 2 + 14 = 16 bytes, no padding
    assert decode(frames["feedback"]) == FeedbackFrame(3, 2, 0.0123, FeedbackStatus.NOT_HOMED, 9, 9)
    assert decode(frames["heartbeat"]) == HeartbeatFrame(3, 2, NodeState.OPERATIONAL, 9, 9)


@pytest.mark.parametrize(("data", "why"), [
    (lambda b: bytes([b[0], b[1] | 0xF0]) + b[2:], "bits 4..7"),      # command nibble must be 0
    (lambda b: bytes([b[0], (b[1] & 0xF0) | 15]) + b[2:], "0..14"),   # counter 15
])
def test_decode_rejects_reserved_fields_even_with_a_valid_crc(data, why):
    """A command with a non-zero high nibble or any frame with counter 15 raises, although its CRC is right."""
    frame = one_of_each_kind()["command"]
    body = data(frame.data)[1:]
    with pytest.raises(ValidationError, match=why):
        decode(Frame(frame.arbitration_id, bytes([e2e_crc(frame.arbitration_id, body)]) + body))


def test_decode_rejects_unknown_heartbeat_states_and_the_reserved_estop_kind():
    """Heartbeat state 3..15 and kind 0 (reserved emergency stop) raise ValidationError."""
    ident = frame_id(Kind.HEARTBEAT, 0, 0)
    body = bytes([0x30])
    with pytest.raises(ValidationError, match="state"):
        decode(Frame(ident, bytes([e2e_crc(ident, body)]) + body))
    with pytest.raises(ValidationError, match="reserved"):
        decode(Frame(frame_id(Kind.ESTOP, 0, 0), bytes(2)))


# --- corruption ----------------------------------------------------------------------------------

@pytest.mark.parametrize("which", ["command", "command_last", "command_fd", "feedback", "heartbeat"])
@pytest.mark.parametrize("robot_id", [None, 200])
def test_crc_detects_every_single_bit_flip_of_every_frame_kind(which, robot_id):
    """Flipping any one payload bit, or any one bit of the 16-bit data id, is caught: decode raises, the checker rejects."""
    frame = one_of_each_kind(robot_id)[which]
    for bit in range(8 * len(frame.data)):
        data = bytearray(frame.data)
        data[bit // 8] ^= 1 << (bit % 8)
        bad = Frame(frame.arbitration_id, bytes(data), frame.is_extended_id, frame.is_fd)
        with pytest.raises(ValidationError):
            decode(bad)
        assert E2EChecker().check(bad, 0.0) == E2EStatus.CRC
    id_bits = 16 if frame.is_extended_id else 11
    for bit in range(id_bits):
        try:
            bad = Frame(frame.arbitration_id ^ (1 << bit), frame.data, frame.is_extended_id, frame.is_fd)
            status = E2EChecker().check(bad, 0.0)
        except ValidationError:
            continue  # the flipped id is not one of the protocol: rejected before any use
        assert status in (E2EStatus.CRC, E2EStatus.BAD_LENGTH)
        with pytest.raises(ValidationError):
            decode(bad)


def test_robot_id_bits_are_outside_the_e2e_data_id():
    """Documented limitation: the data id is id & 0xFFFF, so a frame moved to another robot id keeps a valid CRC."""
    frame = pack_heartbeat(0, 0, NodeState.OPERATIONAL, 1, robot_id=1)
    moved = Frame(frame.arbitration_id ^ (0b11 << 16), frame.data, True)
    assert decode(moved).robot_id == 2


# --- receiver-side checker -----------------------------------------------------------------------

def _heartbeats(counters_seq, joint=0):
    return [pack_heartbeat(0, joint, NodeState.OPERATIONAL, c) for c in counters_seq]


def _classify(frames, checker=None, t0=0.0, dt=0.01):
    checker = checker or E2EChecker()
    return [checker.check(f, t0 + k * dt) for k, f in enumerate(frames)]


def test_checker_accepts_a_clean_sequence_through_the_counter_wrap():
    """First frame 'initial', then every +1 step (14 -> 0 included) 'ok'."""
    statuses = _classify(_heartbeats([12, 13, 14, 0, 1, 2]))
    assert statuses == ["initial"] + ["ok"] * 5


def test_checker_rejects_a_repeated_counter_and_keeps_its_reference():
    """The same counter twice is 'repeated' (rejected); the next +1 frame is 'ok'."""
    assert _classify(_heartbeats([3, 4, 4, 4, 5])) == ["initial", "ok", "repeated", "repeated", "ok"]


def test_checker_accepts_lost_frames_up_to_max_delta_counter():
    """A jump of 2..max_delta_counter is 'ok_lost' (accepted); one more is 'wrong_sequence'."""
    assert _classify(_heartbeats([0, 2, 3])) == ["initial", "ok_lost", "ok"]
    assert _classify(_heartbeats([0, 3])) == ["initial", "wrong_sequence"]
    assert _classify(_heartbeats([14, 3, 4, 9]), E2EChecker(max_delta_counter=4)) == [
        "initial", "ok_lost", "ok", "wrong_sequence"]


def test_checker_rejects_backward_steps_and_big_jumps_then_resynchronises():
    """A backwards or too large step is 'wrong_sequence'; the next frame in sequence with it is accepted."""
    assert _classify(_heartbeats([5, 6, 4, 5, 6])) == ["initial", "ok", "wrong_sequence", "ok", "ok"]
    assert _classify(_heartbeats([5, 6, 12, 13])) == ["initial", "ok", "wrong_sequence", "ok"]
    # a single stray old frame costs at most one more rejection before the live stream is back
    assert _classify(_heartbeats([5, 6, 1, 7, 8])) == ["initial", "ok", "wrong_sequence", "wrong_sequence", "ok"]


def test_checker_rejects_corrupted_frames_without_touching_the_sequence():
    """A CRC mismatch is 'crc'; the state is unchanged, so the next frame in sequence is 'ok'."""
    good = _heartbeats([1, 2, 3])
    corrupt = Frame(good[1].arbitration_id, bytes([good[1].data[0] ^ 0x01]) + good[1].data[1:])
    assert _classify([good[0], corrupt, good[1], good[2]]) == ["initial", "crc", "ok", "ok"]


def test_checker_rejects_bad_lengths_for_each_kind():
    """Payload lengths other than 4/6/8 (command), 4 (feedback), 2 (heartbeat) are 'bad_length'."""
    checker = E2EChecker()
    for kind, lengths in ((Kind.COMMAND, (0, 1, 2, 3, 5, 7)), (Kind.FEEDBACK, (0, 2, 3, 5, 8)),
                          (Kind.HEARTBEAT, (0, 1, 3, 4, 8))):
        for length in lengths:
            assert checker.check(Frame(frame_id(kind, 0, 0), bytes(length)), 0.0) == E2EStatus.BAD_LENGTH
            with pytest.raises(ValidationError, match="length"):
                decode(Frame(frame_id(kind, 0, 0), bytes(length)))
    assert checker.check(Frame(frame_id(Kind.COMMAND, 0, 0), bytes(5), is_fd=True), 0.0) == E2EStatus.BAD_LENGTH
    assert checker.counts[E2EStatus.BAD_LENGTH] == 17


def test_checker_treats_counter_15_as_wrong_sequence_and_restarts():
    """Counter 15 (never sent) with a valid CRC is 'wrong_sequence'; the next frame is 'initial'."""
    ident = frame_id(Kind.HEARTBEAT, 0, 0)
    body = bytes([0x1F])
    fifteen = Frame(ident, bytes([e2e_crc(ident, body)]) + body)
    frames = _heartbeats([3]) + [fifteen] + _heartbeats([9, 10])
    assert _classify(frames) == ["initial", "wrong_sequence", "initial", "ok"]


def test_checker_keeps_independent_state_per_id():
    """Counters of different ids do not interfere."""
    a, b = _heartbeats([0, 1, 2], joint=0), _heartbeats([7, 8, 9], joint=1)
    assert _classify([a[0], b[0], a[1], b[1], a[2], b[2]]) == ["initial", "initial", "ok", "ok", "ok", "ok"]


def test_checker_times_out_silent_and_stale_ids():
    """timed_out is True for an id never accepted, False within the timeout, True after it or when only repeats arrive."""
    checker = E2EChecker()
    frames = _heartbeats([0, 1])
    ident = frames[0].arbitration_id
    assert timed_out(checker, ident, 0.0, 0.1)
    assert checker.check(frames[0], 1.00) == "initial"
    assert not timed_out(checker, ident, 1.05, 0.1)
    assert timed_out(checker, ident, 1.11, 0.1)                      # silent
    assert checker.check(frames[1], 1.20) == "ok"
    for t in (1.25, 1.30, 1.35):
        assert checker.check(frames[1], t) == "repeated"            # stale: the node repeats itself
    assert timed_out(checker, ident, 1.35, 0.1)
    assert checker.counts == {"initial": 1, "ok": 1, "repeated": 3}
    with pytest.raises(ValidationError):
        timed_out(checker, ident, 1.0, 0.0)
    with pytest.raises(ValidationError):
        checker.check(frames[0], math.nan)


def test_checker_reset_forgets_an_id():
    """After reset(id) the next frame of that id is 'initial' and the id is silent again."""
    checker = E2EChecker()
    frames = _heartbeats([4, 5])
    checker.check(frames[0], 0.0)
    reset(checker, frames[0].arbitration_id)
    assert timed_out(checker, frames[0].arbitration_id, 0.0, 1.0)
    assert checker.check(frames[1], 0.1) == "initial"


def test_accepted_statuses_are_initial_ok_and_ok_lost():
    """The statuses whose data a receiver uses are exactly initial, ok and ok_lost."""
    assert ACCEPTED == {"initial", "ok", "ok_lost"}
    assert {s.value for s in E2EStatus} == {"ok", "ok_lost", "repeated", "wrong_sequence", "crc", "initial",
                                            "bad_length"}


# --- decoders never crash ------------------------------------------------------------------------

frame_fields = st.tuples(st.integers(-10, 2**30), st.binary(max_size=70), st.booleans(), st.booleans())


def _sealed(ident, data, extended, fd):
    """Arbitrary fields, but with a correct CRC byte so the decoders get past the checksum."""
    body = data[1:]
    return ident, bytes([e2e_crc(ident & 0xFFFF if ident >= 0 else 0, body)]) + body, extended, fd


def _all_decoders(fields):
    frame = Frame(*fields)
    checker = E2EChecker()
    for run in (lambda: decode(frame), lambda: unpack_feedback(frame), lambda: unpack_heartbeat(frame),
                lambda: unpack_command([frame]), lambda: unpack_command([frame], n=5),
                lambda: checker.check(frame, 0.0)):
        try:
            run()
        except ValidationError:
            pass


@given(frame_fields)
def test_decoders_raise_only_validation_error_on_arbitrary_frames(fields):
    """Frame(), decode, unpack_* and E2EChecker.check never raise anything but ValidationError."""
    try:
        _all_decoders(fields)
    except ValidationError:
        pass


@given(frame_fields.map(lambda f: _sealed(*f)))
def test_decoders_raise_only_validation_error_on_arbitrary_frames_with_valid_crc(fields):
    """Arbitrary payloads that pass the CRC reach the field decoders and still raise only ValidationError."""
    try:
        _all_decoders(fields)
    except ValidationError:
        pass


@given(st.sampled_from([None, 3, "frame", b"\x00\x01", (0x100, b"\x00\x00")]))
def test_decoders_reject_non_frames_with_validation_error(thing):
    """decode, unpack_* and the checker reject non-Frame inputs with ValidationError."""
    for run in (decode, unpack_feedback, unpack_heartbeat, lambda x: unpack_command(x),
                lambda x: E2EChecker().check(x, 0.0)):
        with pytest.raises(ValidationError):
            run(thing)


# --- the documentation ---------------------------------------------------------------------------

def test_worked_examples_in_the_doc_are_what_the_packers_produce():
    """Every example frame in docs/can-protocol.md ("<id>  <hex bytes>") equals the packer's output."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[3] / "docs" / "can-protocol.md").read_text(encoding="utf-8")
    targets = [0.001, -0.002, 0.0005, 0.0123, -0.0001]
    frames = (pack_command(2, targets, 7)[0] + pack_command(2, targets, 7, fd=True)[0]
              + [pack_feedback(1, 3, 0.0123, FeedbackStatus.NOT_HOMED, 5),
                 pack_heartbeat(1, 3, NodeState.OPERATIONAL, 14),
                 pack_heartbeat(1, 3, NodeState.OPERATIONAL, 14, robot_id=5)])
    for frame in frames:
        assert f"{frame.arbitration_id:#x}  {frame.data.hex(' ')}" in doc


def test_checker_applies_e2e_to_reserved_kind_0_frames_and_decode_rejects_them():
    """Kind 0 frames get the E2E checks (length >= 2, CRC, counter); decode still refuses the reserved kind."""
    ident = frame_id(Kind.ESTOP, 0, 0)
    frames = [Frame(ident, bytes([e2e_crc(ident, bytes([c]))]) + bytes([c])) for c in (0, 1)]
    checker = E2EChecker()
    assert [checker.check(f, 0.0) for f in frames] == ["initial", "ok"]
    assert checker.check(Frame(ident, b"\x00"), 0.0) == "bad_length"
    assert checker.check(Frame(ident, b"\x00\x02"), 0.0) == "crc"
    with pytest.raises(ValidationError, match="reserved"):
        decode(frames[0])
