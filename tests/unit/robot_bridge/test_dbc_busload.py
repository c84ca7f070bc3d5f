"""The generated DBC database (robot_bridge/tools/dbc.py) and the worst-case bus load (robot_bridge/tools/busload.py)."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

cantools = pytest.importorskip("cantools")

from can_support import unpack_command, unpack_feedback  # noqa: E402
from common.errors import ValidationError  # noqa: E402
from common.robot import RobotConfig, make_segment, paper_demo  # noqa: E402
from robot_bridge.clarke_can import (FD_LENGTHS, AliveCounters, FeedbackStatus, Kind, NodeState,  # noqa: E402
                                       frame_id, pack_command, pack_feedback, pack_heartbeat)
from robot_bridge.tools.busload import (bus_load, classic_frame_bits, fd_frame_bits, frame_time_s,  # noqa: E402
                                        load_table_markdown, max_rate_hz)
from robot_bridge.tools.dbc import dbc_for_robot, demo_dbc_path  # noqa: E402

DOC = Path(__file__).resolve().parents[3] / "docs" / "can-protocol.md"
TABLE_START, TABLE_END = "<!-- busload-table:start -->", "<!-- busload-table:end -->"
VARIANTS = [dict(), dict(fd=True), dict(robot_id=42), dict(fd=True, robot_id=255)]


def robot_with(*ns: int) -> RobotConfig:
    return RobotConfig("test", tuple(make_segment(i, n, 0.07) for i, n in enumerate(ns)))


def _load(robot, **variant):
    return cantools.database.load_string(dbc_for_robot(robot, **variant), database_format="dbc")


def _all_frames(robot, rng, fd=False, robot_id=None):
    """Every frame of one cycle of ``robot``: (frames, targets per segment, feedback positions, states)."""
    bank = AliveCounters()
    frames, targets, positions, states = [], [], [], []
    for s, seg in enumerate(robot.segments):
        t = rng.uniform(-0.04, 0.04, seg.n)  # some beyond +-32.767 mm: saturated values decode too
        cmd, _ = pack_command(s, t, bank, fd=fd, robot_id=robot_id)
        frames += cmd
        targets.append(unpack_command(cmd, n=seg.n))
        for j in range(seg.n):
            p = float(rng.uniform(-0.03, 0.03))
            state = NodeState(int(rng.integers(0, 3)))
            frames.append(pack_feedback(s, j, p, int(rng.integers(0, 8)), bank, robot_id=robot_id))
            frames.append(pack_heartbeat(s, j, state, bank, robot_id=robot_id))
            positions.append(((s, j), p))
            states.append(((s, j), state))
    return frames, targets, dict(positions), dict(states)


# --- DBC -----------------------------------------------------------------------------------------

def test_shipped_demo_dbc_equals_a_fresh_generation():
    """robot_bridge/data/demo.dbc is exactly dbc_for_robot(paper_demo()) (regenerate: python -m robot_bridge.tools.dbc)."""
    assert demo_dbc_path().read_text(encoding="ascii") == dbc_for_robot(paper_demo())


def _summary(db) -> dict:
    """Everything a DBC says about the protocol, as plain values (not its text layout)."""
    def signal(s):
        return (s.name, s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset, s.minimum, s.maximum,
                s.unit, tuple(s.receivers), s.comment, dict(s.choices) if s.choices else None)

    def brs(m):
        attribute = m.dbc.attributes.get("CANFD_BRS") if m.dbc else None
        return None if attribute is None else str(attribute.value)

    return dict(
        messages={m.frame_id: (m.name, m.length, m.is_extended_frame, m.is_fd, tuple(m.senders), m.comment,
                               m.cycle_time, brs(m), [signal(s) for s in m.signals]) for m in db.messages},
        nodes=[(n.name, n.comment) for n in db.nodes], buses=[b.comment for b in db.buses],
        bus_type=db.dbc.attributes["BusType"].value)


def _expected(robot, fd=False, robot_id=None) -> dict:
    """The protocol of docs/can-protocol.md for ``robot``, written out independently of dbc.py.

    It is what the hand-written DBC writer produced before the database was built with cantools
    (checked against that file, ``git show bf91a76:robot_bridge/data/demo.dbc``, and its variants).
    """
    ext = robot_id is not None
    header = lambda rx: [("CRC", 0, 8, "little_endian", False, 1, 0, 0, 255, None, rx, None, None),  # noqa: E731
                         ("Counter", 8, 4, "little_endian", False, 1, 0, 0, 14, None, rx, None, None)]
    joint = lambda name, start, rx: (name, start, 16, "little_endian", True, 1e-06, 0, -0.032768, 0.032767,  # noqa: E731
                                     "m", rx, None, None)
    messages, nodes = {}, [("Bridge", "the robot bridge: sends joint targets, receives feedback and heartbeats")]
    for s, seg in enumerate(robot.segments):
        chunks = [list(range(seg.n))] if fd else [list(range(k, min(k + 3, seg.n))) for k in range(0, seg.n, 3)]
        for k, joints in enumerate(chunks):
            what = "CAN FD, zero padded" if fd else f"frame {k}"
            rx = tuple(f"S{s}_J{j}" for j in joints)
            messages[frame_id(Kind.COMMAND, s, k, robot_id)] = (
                f"CMD_S{s}_F{k}", min(n for n in FD_LENGTHS if n >= 2 + 2 * seg.n) if fd else 2 + 2 * len(joints),
                ext, fd, ("Bridge",), f"segment {s} joint targets {joints[0]}..{joints[-1]} [m] ({what})", 10,
                "1" if fd else None,
                header(rx) + [joint(f"Target_J{j}", 16 + 16 * i, (f"S{s}_J{j}",)) for i, j in enumerate(joints)])
        for j in range(seg.n):
            nodes.append((f"S{s}_J{j}", f"actuator node of segment {s} joint {j}"))
            status = ("Status", 12, 4, "little_endian", False, 1, 0, 0, 15, None, ("Bridge",),
                      "bit 0 fault, bit 1 saturated, bit 2 not homed, bit 3 reserved", None)
            messages[frame_id(Kind.FEEDBACK, s, j, robot_id)] = (
                f"FB_S{s}_J{j}", 4, ext, False, (f"S{s}_J{j}",), f"segment {s} joint {j} measured position [m]", 10,
                None, header(("Bridge",)) + [status, joint("Position", 16, ("Bridge",))])
        for j in range(seg.n):
            state = ("State", 12, 4, "little_endian", False, 1, 0, 0, 2, None, ("Bridge",), None,
                     {2: "fault", 1: "operational", 0: "init"})
            messages[frame_id(Kind.HEARTBEAT, s, j, robot_id)] = (
                f"HB_S{s}_J{j}", 2, ext, False, (f"S{s}_J{j}",), f"segment {s} joint {j} heartbeat", 100,
                None, header(("Bridge",)) + [state])
    bus = "CAN FD" if fd else "CAN"
    ids = f"extended ids, robot_id {robot_id}" if ext else "standard ids"
    comment = (f"clarke-framework CAN protocol (docs/can-protocol.md), robot {robot.name}: {len(robot.segments)} "
               f"segments, {bus}, {ids}. Generated by robot_bridge.tools.dbc; do not edit.")
    return dict(messages=messages, nodes=nodes, buses=[comment], bus_type=bus)


def test_shipped_demo_dbc_says_what_the_protocol_says():
    """demo.dbc, loaded: every message and signal with the ids, lengths, start bits, scales, ranges,
    signedness, names, receivers, comments, value tables and cycle times of the protocol."""
    db = cantools.database.load_string(demo_dbc_path().read_text(), database_format="dbc")
    assert _summary(db) == _expected(paper_demo())


@pytest.mark.parametrize("variant", VARIANTS, ids=str)
def test_generated_dbc_says_what_the_protocol_says(variant):
    """Every variant (classic / FD, standard / extended ids) of the paper robot, loaded, equals the protocol."""
    assert _summary(_load(paper_demo(), **variant)) == _expected(paper_demo(), **variant)


def test_demo_dbc_parses_and_lists_every_message_node_and_sender():
    """cantools parses demo.dbc: 4 x (2 CMD + 5 FB + 5 HB) messages, Bridge plus one node per joint."""
    db = cantools.database.load_string(demo_dbc_path().read_text(), database_format="dbc")
    assert len(db.messages) == 4 * (2 + 5 + 5)
    assert {n.name for n in db.nodes} == {"Bridge"} | {f"S{s}_J{j}" for s in range(4) for j in range(5)}
    cmd = db.get_message_by_name("CMD_S2_F1")
    assert cmd.frame_id == frame_id(Kind.COMMAND, 2, 1) and cmd.length == 6 and cmd.senders == ["Bridge"]
    assert [s.name for s in cmd.signals] == ["CRC", "Counter", "Target_J3", "Target_J4"]
    fb = db.get_message_by_name("FB_S0_J3")
    assert fb.frame_id == frame_id(Kind.FEEDBACK, 0, 3) and fb.length == 4 and fb.senders == ["S0_J3"]
    hb = db.get_message_by_name("HB_S3_J4")
    assert hb.frame_id == frame_id(Kind.HEARTBEAT, 3, 4) and hb.length == 2 and hb.senders == ["S3_J4"]
    position = fb.get_signal_by_name("Position")
    assert (position.start, position.length, position.byte_order, position.is_signed) == (16, 16, "little_endian", True)
    assert (position.scale, position.unit, position.minimum, position.maximum) == (1e-6, "m", -0.032768, 0.032767)
    layout = {s.name: (s.start, s.length) for s in fb.signals}
    assert layout == {"CRC": (0, 8), "Counter": (8, 4), "Status": (12, 4), "Position": (16, 16)}
    assert {s.name: (s.start, s.length) for s in hb.signals}["State"] == (12, 4)
    assert cmd.cycle_time == 10 and hb.cycle_time == 100


@pytest.mark.parametrize("variant", VARIANTS, ids=str)
def test_dbc_describes_exactly_the_frames_the_packer_produces(variant):
    """The set of (id, extended, fd, length) in the DBC equals that of every frame pack_* makes for the robot."""
    robot = robot_with(3, 5, 7, 12)
    frames, *_ = _all_frames(robot, np.random.default_rng(1), **variant)
    packed = {(f.arbitration_id, f.is_extended_id, f.is_fd, len(f.data)) for f in frames}
    described = {(m.frame_id, m.is_extended_frame, m.is_fd, m.length) for m in _load(robot, **variant).messages}
    assert described == packed


@pytest.mark.parametrize("variant", VARIANTS, ids=str)
def test_cantools_decodes_packed_frames_to_the_same_values(variant):
    """Commands, feedback and heartbeats packed by can_protocol decode with cantools to the same values (1e-6 m)."""
    robot = robot_with(3, 4, 5, 12)
    rng = np.random.default_rng(2024)
    db = _load(robot, **variant)
    frames, targets, positions, states = _all_frames(robot, rng, **variant)
    for frame in frames:
        message = db.get_message_by_frame_id(frame.arbitration_id)
        values = message.decode(frame.data, decode_choices=False)
        assert values["CRC"] == frame.data[0] and values["Counter"] == frame.data[1] & 0xF
        kind, segment, index = frame.arbitration_id >> 8 & 0xFF, frame.arbitration_id >> 4 & 0xF, frame.arbitration_id & 0xF
        if kind == Kind.COMMAND:
            for name, value in values.items():
                if name.startswith("Target_J"):
                    assert abs(value - targets[segment][int(name[8:])]) <= 1e-6
        elif kind == Kind.FEEDBACK:
            _, _, position, status, _ = unpack_feedback(frame)
            assert abs(values["Position"] - positions[(segment, index)]) <= 1e-6
            assert abs(values["Position"] - position) <= 1e-12 and values["Status"] == status
        else:
            assert values["State"] == states[(segment, index)]


def test_cantools_reads_heartbeat_states_by_name():
    """The State signal carries the value table 0 init, 1 operational, 2 fault."""
    db = cantools.database.load_string(demo_dbc_path().read_text(), database_format="dbc")
    for state in NodeState:
        frame = pack_heartbeat(1, 2, state, 3)
        assert str(db.decode_message(frame.arbitration_id, frame.data)["State"]) == state.name.lower()


def test_feedback_status_bits_decode_as_one_4_bit_signal():
    """Status = fault | saturated << 1 | not_homed << 2, as packed."""
    db = cantools.database.load_string(demo_dbc_path().read_text(), database_format="dbc")
    frame = pack_feedback(0, 0, 1.0, FeedbackStatus.FAULT, 0)  # 1 m saturates: adds SATURATED
    assert db.decode_message(frame.arbitration_id, frame.data)["Status"] == 0b011


@given(st.lists(st.integers(3, 12), min_size=1, max_size=6))
def test_dbc_parses_for_any_segment_layout(ns):
    """Robots of 1..6 segments with 3..12 joints each give a DBC that cantools parses, classic and FD."""
    robot = robot_with(*ns)
    for fd in (False, True):
        db = _load(robot, fd=fd)
        assert len(db.messages) == sum((1 if fd else -(-n // 3)) + 2 * n for n in ns)


def test_dbc_rejects_robots_the_ids_cannot_address():
    """More than 16 joints in a segment or 16 segments raise ValidationError naming the count."""
    with pytest.raises(ValidationError, match="n = 17"):
        dbc_for_robot(robot_with(5, 17))
    with pytest.raises(ValidationError, match="17"):
        dbc_for_robot(robot_with(*([3] * 17)))
    with pytest.raises(ValidationError, match="robot_id"):
        dbc_for_robot(paper_demo(), robot_id=256)


# --- frame lengths -------------------------------------------------------------------------------

def _crc15(bits):
    crc = 0
    for bit in bits:
        nxt = bit ^ (crc >> 14 & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return [crc >> (14 - i) & 1 for i in range(15)]


def _bits(value, width):
    return [value >> (width - 1 - i) & 1 for i in range(width)]


def _stuffed(bits, stuff_at_end=True):
    """Bit stream after dynamic stuffing, and the position in it of each input bit."""
    out, position, run, last = [], [], 0, None
    for k, bit in enumerate(bits):
        position.append(len(out))
        out.append(bit)
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5 and (stuff_at_end or k < len(bits) - 1):
            out.append(1 - bit)
            run, last = 1, 1 - bit
    return out, position


def _classic_frame_actual_bits(ident, data, extended):
    """Exact length of one classic data frame on the wire, stuff bits and 3-bit IFS included."""
    if extended:
        head = [0] + _bits(ident >> 18, 11) + [1, 1] + _bits(ident & 0x3FFFF, 18) + [0, 0, 0]
    else:
        head = [0] + _bits(ident, 11) + [0, 0, 0]
    bits = head + _bits(len(data), 4) + [b for byte in data for b in _bits(byte, 8)]
    stuffed, _ = _stuffed(bits + _crc15(bits))
    return len(stuffed) + 10 + 3


@given(ident=st.integers(0, 0x1FFFFFFF), data=st.binary(max_size=8), extended=st.booleans(),
       fill=st.sampled_from([None, 0x00, 0xFF, 0x0F, 0xF0, 0x78, 0x87]))
def test_classic_worst_case_bound_holds_for_real_bit_streams(ident, data, extended, fill):
    """The stuffed length of actual frames (random and stuff-heavy payloads) never exceeds classic_frame_bits."""
    if fill is not None:
        data = bytes([fill] * len(data))
    ident = ident if extended else ident & 0x7FF
    assert _classic_frame_actual_bits(ident, data, extended) <= classic_frame_bits(len(data), extended)


def test_classic_frame_bits_follow_the_davis_formula_and_the_kernel_figures():
    """47 + 8s + floor((34 + 8s - 1)/4) standard, 67 + 8s + floor((54 + 8s - 1)/4) extended; 135 and 160 bits at s = 8."""
    for s in range(9):
        assert classic_frame_bits(s) == 47 + 8 * s + (34 + 8 * s - 1) // 4
        assert classic_frame_bits(s, extended=True) == 67 + 8 * s + (54 + 8 * s - 1) // 4
    assert (classic_frame_bits(8), classic_frame_bits(8, True)) == (135, 160)  # linux/can/length.h
    assert [classic_frame_bits(s) for s in (2, 4, 6, 8)] == [75, 95, 115, 135]
    with pytest.raises(ValidationError):
        classic_frame_bits(9)


def test_fd_frame_bits_at_a_single_bit_rate_equal_the_kernel_worst_case():
    """Without bit-rate switch an FD frame of 64 bytes is at most 712 (standard) / 736 (extended) bits."""
    assert sum(fd_frame_bits(64)) == 712 and sum(fd_frame_bits(64, extended=True)) == 736
    assert frame_time_s(64, 1e6, fd=True) == pytest.approx(712e-6)
    # CRC-17 with 6 fixed stuff bits up to 16 bytes, CRC-21 with 7 above
    assert fd_frame_bits(20)[1] - fd_frame_bits(16)[1] == 32 + 8 + 4 + 1
    with pytest.raises(ValidationError):
        fd_frame_bits(9)


def _fd_frame_actual_time(ident, data, extended, bitrate, data_bitrate):
    """Exact time of one CAN FD frame with bit-rate switch (ISO 11898-1:2015 layout)."""
    if extended:
        arbitration = [0] + _bits(ident >> 18, 11) + [1, 1] + _bits(ident & 0x3FFFF, 18) + [0, 1, 0, 1]
    else:
        arbitration = [0] + _bits(ident, 11) + [0, 0, 1, 0, 1]  # RRS IDE FDF res BRS
    dlc = FD_LENGTHS.index(len(data))
    bits = arbitration + [0] + _bits(dlc, 4) + [b for byte in data for b in _bits(byte, 8)]
    # ISO 11898-1:2015: no dynamic stuff bit after the data field, the first fixed stuff bit replaces it
    stuffed, position = _stuffed(bits, stuff_at_end=False)
    nominal = position[len(arbitration) - 1] + 1  # up to the BRS bit; a stuff bit after it is data phase
    crc, fixed = (17, 6) if len(data) <= 16 else (21, 7)
    data_phase = len(stuffed) - nominal + 4 + crc + fixed
    return nominal / bitrate + data_phase / data_bitrate + 13 / bitrate


@given(ident=st.integers(0, 0x1FFFFFFF), length=st.sampled_from(FD_LENGTHS), extended=st.booleans(),
       fill=st.sampled_from([None, 0x00, 0xFF, 0x0F, 0x87]), seed=st.integers(0, 2**32 - 1))
def test_fd_worst_case_bound_holds_for_real_bit_streams(ident, length, extended, fill, seed):
    """The time of actual FD frames at 1/5 Mbit/s never exceeds frame_time_s (stuff bits split by phase)."""
    rng = np.random.default_rng(seed)
    data = bytes([fill] * length) if fill is not None else rng.integers(0, 256, length, dtype=np.uint8).tobytes()
    ident = ident if extended else ident & 0x7FF
    actual = _fd_frame_actual_time(ident, data, extended, 1e6, 5e6)
    assert actual <= frame_time_s(length, 1e6, extended, fd=True, data_bitrate=5e6) + 1e-15


# --- bus load ------------------------------------------------------------------------------------

def test_paper_robot_at_100_hz_uses_30_5_percent_of_1_mbit():
    """4 x 5 joints, 100 Hz, classic 1 Mbit/s: (4 x (135 + 115) + 20 x 95) x 100 + 20 x 75 x 10 = 305 kbit/s."""
    load = bus_load(paper_demo(), 100.0)
    assert load.bits_per_s["command"] == pytest.approx(4 * (135 + 115) * 100)
    assert load.bits_per_s["feedback"] == pytest.approx(20 * 95 * 100)
    assert load.bits_per_s["heartbeat"] == pytest.approx(20 * 75 * 10)
    assert load.frames_per_s == {"command": 800.0, "feedback": 2000.0, "heartbeat": 200.0}
    assert load.utilisation == pytest.approx(0.305)


def test_default_rate_fits_with_margin_and_1_khz_does_not_fit_one_classic_bus():
    """The statements of docs/can-protocol.md: 100 Hz < 50 % of the bus; 1 kHz > 100 % classic and FD, fits per segment."""
    robot = paper_demo()
    assert bus_load(robot, 100.0).utilisation < 0.5
    assert bus_load(robot, 1000.0).utilisation > 1.0
    assert bus_load(robot, 1000.0, fd=True, data_bitrate=5e6).utilisation > 1.0
    one_segment = robot.with_segment_count(1)
    assert bus_load(one_segment, 1000.0).utilisation < 0.75
    assert bus_load(one_segment, 1000.0, fd=True, data_bitrate=5e6).utilisation < 0.6


def test_fd_frames_cost_nominal_bits_plus_data_bits_at_the_data_rate():
    """frame_time_s(fd) = nominal / bitrate + data / data_bitrate; 12 bytes at 1/5 Mbit/s: 34 + 153/5 bit times."""
    assert fd_frame_bits(12) == (34, 153)
    assert frame_time_s(12, 1e6, fd=True, data_bitrate=5e6) == pytest.approx(64.6e-6)
    load = bus_load(paper_demo(), 100.0, fd=True, data_bitrate=5e6)
    assert load.frames_per_s["command"] == 400.0
    assert load.bits_per_s["command"] == pytest.approx(4 * 64.6 * 100)


@pytest.mark.parametrize("kwargs", [dict(), dict(fd=True, data_bitrate=5e6), dict(extended_id=True)])
def test_max_rate_is_where_the_worst_case_load_reaches_the_target(kwargs):
    """bus_load(max_rate_hz(u)) has utilisation u."""
    robot = paper_demo()
    for target in (0.5, 1.0):
        rate = max_rate_hz(robot, target, **kwargs)
        assert bus_load(robot, rate, **kwargs).utilisation == pytest.approx(target)


@pytest.mark.parametrize("kwargs", [dict(rate_hz=0.0), dict(rate_hz=-1.0), dict(rate_hz=float("nan")),
                                    dict(rate_hz=100.0, bitrate=0), dict(rate_hz=100.0, data_bitrate=5e6),
                                    dict(rate_hz=100.0, heartbeat_hz=-1.0)])
def test_bus_load_rejects_bad_rates(kwargs):
    """Non-positive or non-finite rates, and a data bit rate without fd, raise ValidationError."""
    with pytest.raises(ValidationError):
        bus_load(paper_demo(), **kwargs)


def test_doc_table_equals_the_generated_table():
    """The bus-load table in docs/can-protocol.md is load_table_markdown() verbatim."""
    text = DOC.read_text(encoding="utf-8")
    table = text[text.index(TABLE_START) + len(TABLE_START):text.index(TABLE_END)]
    assert table.strip() == load_table_markdown().strip()


def test_doc_frame_length_table_matches_classic_frame_bits():
    """The row values of the worst-case bits table in docs/can-protocol.md are classic_frame_bits(2, 4, 6, 8)."""
    text = DOC.read_text(encoding="utf-8")
    for extended, label in ((False, "| standard |"), (True, "| extended |")):
        row = next(line for line in text.splitlines() if line.startswith(label))
        cells = [c.strip() for c in row.strip("|").split("|")][2:]
        assert [int(c) for c in cells] == [classic_frame_bits(s, extended) for s in (2, 4, 6, 8)]
