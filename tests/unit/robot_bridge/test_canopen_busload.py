"""Worst-case bus load of the CANopen CiA 402 cyclic traffic (robot_bridge/tools/busload.py, docs/canopen.md).

Frame lengths checked by hand against the CAN 2.0A (11-bit identifier) data frame:

    SOF 1 + identifier 11 + RTR 1 + IDE 1 + r0 1 + DLC 4            = 19 bits before the data
    data 8 s
    CRC 15 + CRC delimiter 1 + ACK slot 1 + ACK delimiter 1 + EOF 7 = 25 bits after the data
    interframe space 3

    without stuff bits: 19 + 8 s + 25 + 3 = 47 + 8 s
    stuffed region: SOF .. CRC = 19 + 8 s + 15 = 34 + 8 s bits; worst case one stuff bit after
    the first 5 bits and then one per 4 bits: floor((34 + 8 s - 1) / 4)

    s = 0 (SYNC):      47 +  0 + floor(33 / 4) = 47 +  8 = 55 bits
    s = 1 (heartbeat): 55 + floor(41 / 4)      = 55 + 10 = 65 bits
    s = 6 (RPDO1 = controlword u16 + target i32, TPDO1 = statusword u16 + position i32):
                       95 + floor(81 / 4)      = 95 + 20 = 115 bits
"""

import re
import struct
import tomllib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from common.drives import robot_drives
from common.errors import ValidationError
from common.robot import robot_from_dict
from robot_bridge.canopen402 import cia402
from robot_bridge.tools import busload
from robot_bridge.tools.busload import (CANOPEN_LENGTHS, canopen_load, canopen_load_table_markdown,
                                        canopen_max_drives, canopen_max_rate_hz, classic_frame_bits,
                                        load_table_markdown)

ROOT = Path(__file__).resolve().parents[3]
DOC = ROOT / "docs" / "canopen.md"
TABLE_START, TABLE_END = "<!-- canopen-busload-table:start -->", "<!-- canopen-busload-table:end -->"


# --- an actual CAN 2.0A frame, bit by bit (independent of busload.py) ---------------------------

def _bits(value, width):
    return [value >> (width - 1 - i) & 1 for i in range(width)]


def _crc15(bits):
    """CAN CRC-15 (polynomial 0x4599) over the bits SOF .. end of data."""
    crc = 0
    for bit in bits:
        feedback = bit ^ (crc >> 14 & 1)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= 0x4599
    return _bits(crc, 15)


def _stuff_count(bits):
    """Stuff bits a transmitter inserts: one after every 5 equal bits (the stuff bit starts a new run)."""
    count, run, last = 0, 0, None
    for bit in bits:
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            count += 1
            run, last = 1, 1 - bit
    return count


def _frame_bits(ident, data):
    """(bits without stuffing, bits on the wire) of a standard data frame, 3-bit interframe space included."""
    head = [0] + _bits(ident, 11) + [0, 0, 0] + _bits(len(data), 4)   # SOF, id, RTR, IDE, r0, DLC
    stuffed = head + [b for byte in data for b in _bits(byte, 8)]
    stuffed += _crc15(stuffed)
    plain = len(stuffed) + 1 + 1 + 1 + 7 + 3                               # CRC del, ACK, ACK del, EOF, IFS
    return plain, plain + _stuff_count(stuffed)


def _rpdo1(node, controlword, target):
    return cia402.RPDO1_BASE + node, struct.pack("<Hi", controlword, target)


def _tpdo1(node, statusword, position):
    return cia402.TPDO1_BASE + node, struct.pack("<Hi", statusword, position)


# --- frame lengths -------------------------------------------------------------------------------

def test_canopen_frame_lengths_by_hand():
    """SYNC 0 bytes: 47 + 8 = 55 bits; heartbeat 1 byte: 55 + 10 = 65; RPDO1/TPDO1 6 bytes: 95 + 20 = 115."""
    assert CANOPEN_LENGTHS == {"sync": 0, "rpdo": 6, "tpdo": 6, "heartbeat": 1}
    assert canopen_load(1, 1.0)["frame_bits"] == {"sync": 55, "rpdo": 115, "tpdo": 115, "heartbeat": 65}
    # the same numbers from the shared helper, so the CANopen figures use the project's one formula
    assert [classic_frame_bits(s) for s in (0, 1, 6)] == [55, 65, 115]


def test_unstuffed_lengths_of_real_canopen_frames():
    """Without stuff bits: 47 + 8 s (SYNC 47, heartbeat 55, PDO 95), the first term of the worst case."""
    assert _frame_bits(cia402.SYNC_COB_ID, b"")[0] == 47
    assert _frame_bits(cia402.HEARTBEAT_BASE + 1, bytes([cia402.NMT_OPERATIONAL]))[0] == 55
    assert _frame_bits(*_rpdo1(1, cia402.CW_ENABLE_OPERATION, 0))[0] == 95
    assert _frame_bits(*_tpdo1(20, 0x1237, -123456))[0] == 95


@given(node=st.integers(1, 127), word=st.sampled_from([0x0000, 0x0006, 0x000F, 0x0080, 0x1237, 0xFFFF]),
       position=st.one_of(st.integers(-(2 ** 31), 2 ** 31 - 1), st.sampled_from([0, -1, 2 ** 31 - 1, -(2 ** 31)])))
def test_worst_case_bounds_hold_for_real_canopen_frames(node, word, position):
    """Actual stuffed lengths of SYNC, heartbeats, RPDO1 and TPDO1 never exceed the worst-case bits."""
    bits = canopen_load(1, 1.0)["frame_bits"]
    assert _frame_bits(cia402.SYNC_COB_ID, b"")[1] <= bits["sync"]
    for state in (cia402.NMT_BOOTUP, cia402.NMT_OPERATIONAL, cia402.NMT_PRE_OPERATIONAL, cia402.NMT_STOPPED):
        assert _frame_bits(cia402.HEARTBEAT_BASE + node, bytes([state]))[1] <= bits["heartbeat"]
    assert _frame_bits(*_rpdo1(node, word, position))[1] <= bits["rpdo"]
    assert _frame_bits(*_tpdo1(node, word, position))[1] <= bits["tpdo"]


def test_stuffing_counter_on_known_patterns():
    """The test's own stuffing: five equal bits take one stuff bit, which starts the next run."""
    assert _stuff_count([0] * 5) == 1
    assert _stuff_count([0] * 4 + [1] * 4) == 0
    assert _stuff_count([0] * 9) == 1           # 00000 1 0000: the stuff bit (1) ends the run of zeros
    assert _stuff_count([0] * 10) == 2          # 00000 1 00000 1
    assert _stuff_count([0] * 5 + [1] * 4) == 2  # 00000 1 1111 0: the stuff bit starts the run of ones


# --- bus load ------------------------------------------------------------------------------------

def test_paper_robot_20_drives_at_100_hz():
    """4 x 5 drives, 100 Hz, 1 Mbit/s: per cycle 55 + 20 x (115 + 115) = 4655 bits = 4655 us;
    (4655 x 100 + 20 x 65 x 10) bit/s = 465500 + 13000 = 478500 bit/s = 47.85 %."""
    load = canopen_load(20, 100.0)
    assert load["bits_per_cycle"] == 55 + 20 * (115 + 115) == 4655
    assert load["cycle_time_us"] == pytest.approx(4655.0)
    assert load["frames_per_s"] == {"sync": 100.0, "rpdo": 2000.0, "tpdo": 2000.0, "heartbeat": 200.0}
    assert load["total_frames_per_s"] == 4300.0
    assert load["bits_per_s"] == pytest.approx({"sync": 5500.0, "rpdo": 230000.0, "tpdo": 230000.0,
                                                "heartbeat": 13000.0})
    assert load["total_bits_per_s"] == pytest.approx(478500.0)
    assert load["load"] == pytest.approx(0.4785)


def test_20_drives_at_1_khz_do_not_fit_one_classic_1_mbit_bus():
    """1 kHz: 4655 us of PDOs and SYNC in every 1000 us cycle; 4668 kbit/s = 466.8 %."""
    load = canopen_load(20, 1000.0)
    assert load["cycle_time_us"] > 1e6 / load["rate_hz"]
    assert load["total_bits_per_s"] == pytest.approx(4655 * 1000 + 20 * 65 * 10)
    assert load["load"] == pytest.approx(4.668)


def test_four_drives_fit_at_1_khz_five_do_not():
    """At 1 kHz: U(N) = 0.055 + N (0.230 + 0.00065); N = 4: 0.9776, N = 5: 1.20825."""
    assert canopen_load(4, 1000.0)["load"] == pytest.approx(0.055 + 4 * 0.23065)
    assert canopen_load(4, 1000.0)["load"] < 1.0 < canopen_load(5, 1000.0)["load"]
    assert canopen_max_drives(1000.0) == 4
    assert canopen_max_drives(100.0) == 42            # floor((1 - 0.0055) / (0.023 + 0.00065)) = 42
    assert canopen_max_drives(100.0, utilisation=0.5) == 20


def test_max_rate_of_20_drives_is_212_hz():
    """f_max = (1e6 - 20 x 650) / 4655 = 987000 / 4655 = 212.03 Hz; 5 drives: (1e6 - 3250) / 1205 = 827.2 Hz."""
    assert canopen_max_rate_hz(20) == pytest.approx(987000 / 4655)
    assert canopen_max_rate_hz(5) == pytest.approx((1e6 - 3250) / 1205)


@pytest.mark.parametrize("drives", [1, 5, 20, 127])
@pytest.mark.parametrize("kwargs", [dict(), dict(bitrate=500_000), dict(heartbeat_period_s=0.0),
                                    dict(heartbeat_period_s=1.0, bitrate=250_000)])
def test_load_at_max_rate_is_the_target_and_max_drives_is_the_boundary(drives, kwargs):
    """canopen_load(canopen_max_rate_hz(u)) has load u; max drives fit, one more does not."""
    for target in (0.5, 1.0):
        rate = canopen_max_rate_hz(drives, utilisation=target, **kwargs)
        assert canopen_load(drives, rate, **kwargs)["load"] == pytest.approx(target)
    for rate in (50.0, 100.0, 1000.0):
        n = canopen_max_drives(rate, **kwargs)
        if n:
            assert canopen_load(n, rate, **kwargs)["load"] <= 1.0
        if n < 127:
            assert canopen_load(n + 1, rate, **kwargs)["load"] > 1.0


def test_load_scales_with_the_bit_rate_and_heartbeats_can_be_off():
    """Half the bit rate doubles the load; heartbeat period 0 (0x1017 = 0) sends no heartbeats."""
    assert canopen_load(20, 100.0, bitrate=500_000)["load"] == pytest.approx(2 * 0.4785)
    assert canopen_load(20, 100.0, bitrate=500_000)["cycle_time_us"] == pytest.approx(2 * 4655.0)
    off = canopen_load(20, 100.0, heartbeat_period_s=0.0)
    assert off["frames_per_s"]["heartbeat"] == 0.0 and off["load"] == pytest.approx(0.4655)
    assert canopen_load(20, 100.0, heartbeat_period_s=1.0)["bits_per_s"]["heartbeat"] == pytest.approx(1300.0)


def test_heartbeats_alone_beyond_the_target_give_rate_zero():
    """127 drives at 1 ms heartbeats: 127 x 65 kbit/s = 8.3 Mbit/s of heartbeats; no cycle rate fits."""
    assert canopen_max_rate_hz(127, heartbeat_period_s=0.001) == 0.0
    assert canopen_max_drives(1000.0, heartbeat_period_s=0.00001) == 0


@pytest.mark.parametrize("kwargs", [dict(drives=0, rate_hz=100.0), dict(drives=128, rate_hz=100.0),
                                    dict(drives=True, rate_hz=100.0), dict(drives=2.0, rate_hz=100.0),
                                    dict(drives=20, rate_hz=0.0), dict(drives=20, rate_hz=-1.0),
                                    dict(drives=20, rate_hz=float("nan")), dict(drives=20, rate_hz=float("inf")),
                                    dict(drives=20, rate_hz=100.0, bitrate=0),
                                    dict(drives=20, rate_hz=100.0, heartbeat_period_s=-0.1),
                                    dict(drives=20, rate_hz=100.0, heartbeat_period_s=float("nan"))])
def test_canopen_load_rejects_bad_inputs(kwargs):
    """Drives outside 1..127 or not an integer, non-positive or non-finite rates: ValidationError."""
    with pytest.raises(ValidationError):
        canopen_load(**kwargs)


def test_max_helpers_reject_bad_utilisation():
    with pytest.raises(ValidationError):
        canopen_max_rate_hz(20, utilisation=0.0)
    with pytest.raises(ValidationError):
        canopen_max_drives(100.0, utilisation=float("nan"))


# --- the doc and the command line ----------------------------------------------------------------

def test_doc_table_equals_the_generated_table():
    """The bus-load table in docs/canopen.md is canopen_load_table_markdown() verbatim."""
    text = DOC.read_text(encoding="utf-8")
    table = text[text.index(TABLE_START) + len(TABLE_START):text.index(TABLE_END)]
    assert table.strip() == canopen_load_table_markdown().strip()


def test_command_line_prints_the_tables(capsys):
    """No option: the table of docs/can-protocol.md (unchanged); --canopen: the one of docs/canopen.md."""
    assert busload.main([]) == 0
    assert capsys.readouterr().out == load_table_markdown()
    assert busload.main(["--canopen"]) == 0
    assert capsys.readouterr().out == canopen_load_table_markdown()
    assert busload.main(["--canopen", "--drives", "5", "--rate-hz", "500", "--bitrate", "500000"]) == 0
    out = capsys.readouterr().out
    assert "| 5 drives | 5 | 500 Hz |" in out
    assert f"| {100 * canopen_load(5, 500.0, bitrate=500_000)['load']:.1f} % |" in out   # 2 x 60.575 %


@pytest.mark.parametrize("argv", [["--canopen", "--drives", "0"], ["--drives", "5"], ["--canopen", "--rate-hz", "100"],
                                  ["--canopen", "--drives", "5", "--rate-hz", "-1"]])
def test_command_line_refuses_bad_arguments(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        busload.main(argv)
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err


def test_doc_robot_file_example_loads_with_the_node_ids_it_states():
    """The [segments.drives] example of docs/canopen.md is a valid robot file: nodes 1..20, the stated scales."""
    example = re.search(r"```toml\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S).group(1)
    head = (ROOT / "common" / "data" / "paper_demo.toml").read_text(encoding="utf-8").split("[[segments]]")[0]
    drives = robot_drives(robot_from_dict(tomllib.loads(head + example)))
    assert [d.node_id for d in drives] == list(range(1, 21))
    assert drives[0].following_error_window_counts == 4954                 # 0.002 m x 2477214.86 counts/m
    assert drives[3].polarity == -1 and drives[9].offset_counts == 1200
    assert drives[10].counts_per_m == 1e6 and drives[10].following_error_window_counts == 20000   # defaults
    assert drives[19].counts(0.0209) == round(0.0209 * 2048000)
