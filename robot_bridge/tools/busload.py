"""Worst-case CAN bus load of a robot's traffic (commands, feedback, heartbeats).

Pure arithmetic on frame lengths; the figures of ``docs/can-protocol.md`` come from
:func:`load_table_markdown`, those of ``docs/canopen.md`` (CANopen CiA 402: SYNC, PDOs,
heartbeats) from :func:`canopen_load_table_markdown`. ``python -m robot_bridge.tools.busload
[--canopen]`` prints either table (:func:`main`).

Classic CAN, worst-case bit stuffing (Davis, Burns, Bril, Lukkien, "Controller Area Network
(CAN) schedulability analysis: refuted, revisited and revised", Real-Time Systems 35(3):239-272,
2007, their frame transmission time C_m, which corrects the stuff-bit bound of Tindell, Burns,
Wellings, "Calculating Controller Area Network (CAN) message response times", Control
Engineering Practice 3(8), 1995)::

    standard id:  C = 47 + 8 s + floor((34 + 8 s - 1) / 4)  bits
    extended id:  C = 67 + 8 s + floor((54 + 8 s - 1) / 4)  bits

for s data bytes. 34 (54) are the bits before the data that are subject to stuffing (SOF,
identifier, RTR/SRR/IDE, reserved bits, DLC) plus the 15-bit CRC; 47 = 34 + 13 where 13 =
CRC delimiter, ACK slot, ACK delimiter, 7 bits end of frame, and the 3-bit interframe space.
So 47 (67) *includes* the interframe space: 44 + 8 s bits of frame plus 3 bits of IFS. At most
one stuff bit per 4 bits follows the first 5 bits of the stuffed region, hence
floor((g + 8 s - 1)/4). The Linux kernel's ``include/linux/can/length.h`` gives the same totals
(135 bits standard, 160 bits extended for 8 bytes).

CAN FD (ISO 11898-1:2015, ISO CRC with stuff count), a conservative worst case; see
:func:`fd_frame_bits` for the assumptions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.errors import ValidationError
from common.robot import RobotConfig, paper_demo

from ..clarke_can.can_ids import FD_LENGTHS, check_robot_fits
from ..clarke_can.frames import command_lengths

__all__ = ["classic_frame_bits", "fd_frame_bits", "frame_time_s", "BusLoad", "bus_load", "max_rate_hz",
           "load_table_markdown", "KINDS", "FEEDBACK_LENGTH", "HEARTBEAT_LENGTH",
           "CANOPEN_KINDS", "CANOPEN_LENGTHS", "canopen_load", "canopen_max_rate_hz", "canopen_max_drives",
           "canopen_load_table_markdown", "main"]

KINDS = ("command", "feedback", "heartbeat")
FEEDBACK_LENGTH = 4
HEARTBEAT_LENGTH = 2
_STUFFED_HEADER_CRC = {False: 34, True: 54}     # g of Davis et al.
_OVERHEAD = {False: 47, True: 67}               # includes the 3-bit interframe space
# CAN FD: bits sent at the nominal rate before the bit-rate switch (SOF .. BRS)
_FD_ARBITRATION = {False: 17, True: 36}
# CAN FD: ESI + DLC, sent at the data rate before the data field
_FD_CONTROL_DATA_PHASE = 5
# CRC delimiter + ACK slot + ACK delimiter + EOF (7) + interframe space (3), nominal rate
_FD_TRAILER = 13
_FD_STUFF_COUNT = 4                              # 3-bit Gray-coded count + parity


def _bytes(data_bytes, fd: bool) -> int:
    if isinstance(data_bytes, bool) or not isinstance(data_bytes, int):
        raise ValidationError(f"data_bytes must be an integer, got {data_bytes!r}")
    if fd and data_bytes not in FD_LENGTHS:
        raise ValidationError(f"a CAN FD frame has one of the lengths {FD_LENGTHS}, got {data_bytes}")
    if not fd and not 0 <= data_bytes <= 8:
        raise ValidationError(f"a classic CAN frame has 0..8 data bytes, got {data_bytes}")
    return data_bytes


def classic_frame_bits(data_bytes: int, extended: bool = False) -> int:
    """Worst-case bits of a classic CAN data frame, stuff bits and 3-bit interframe space included.

    .. math::

        C(s) = 47 + 8s + \\left\\lfloor \\frac{34 + 8s - 1}{4} \\right\\rfloor \\quad\\text{(standard)},
        \\qquad
        C(s) = 67 + 8s + \\left\\lfloor \\frac{54 + 8s - 1}{4} \\right\\rfloor \\quad\\text{(extended)}

    Davis et al. 2007 (module docstring); :math:`s` = ``data_bytes`` 0..8.
    """
    s = _bytes(data_bytes, fd=False)
    g = _STUFFED_HEADER_CRC[bool(extended)]
    return _OVERHEAD[bool(extended)] + 8 * s + (g + 8 * s - 1) // 4


def fd_frame_bits(data_bytes: int, extended: bool = False) -> tuple[int, int]:
    """Worst-case bits of a CAN FD data frame with bit-rate switching: ``(nominal, data_phase)``.

    Frame layout of ISO 11898-1:2015 (CRC field with stuff count). Assumptions, all making
    the bound larger, never smaller:

    * Nominal rate: SOF, identifier, RRS/SRR/IDE, FDF, res and the whole BRS bit
      (:math:`a` = 17 bits standard, 36 extended) with at most
      :math:`\\lfloor (a-1)/4 \\rfloor` stuff bits; then the whole CRC delimiter, ACK slot, ACK
      delimiter, 7 bits EOF and the 3-bit interframe space (13 bits).
    * Data rate: ESI, DLC, the :math:`s` data bytes, and the rest of the dynamic stuff bits:
      the region SOF .. end of data (:math:`L = a + 5 + 8s` bits) has at most
      :math:`\\lfloor (L-1)/4 \\rfloor` stuff bits, of which the arbitration phase is given its
      maximum (a stuff bit costs most there). Then the 4-bit stuff count, the CRC (17 bits for
      :math:`s \\le 16`, 21 bits above) and the fixed stuff bits of the CRC field, one before the
      stuff count and one after every 4 bits: 6 with CRC-17, 7 with CRC-21.

    With the data rate equal to the nominal rate the total is the kernel's worst case
    (``include/linux/can/length.h``: 712 bits standard, 736 extended for 64 bytes).
    """
    s = _bytes(data_bytes, fd=True)
    a = _FD_ARBITRATION[bool(extended)]
    stuff_arbitration = (a - 1) // 4
    stuffed = a + _FD_CONTROL_DATA_PHASE + 8 * s
    stuff_total = (stuffed - 1) // 4
    crc_bits, fixed_stuff = (17, 6) if s <= 16 else (21, 7)
    nominal = a + stuff_arbitration + _FD_TRAILER
    data = (_FD_CONTROL_DATA_PHASE + 8 * s + (stuff_total - stuff_arbitration)
            + _FD_STUFF_COUNT + crc_bits + fixed_stuff)
    return nominal, data


def _rate(name: str, value, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValidationError(f"{name} must be a finite number, got {value!r}")
    if not (value >= 0 if allow_zero else value > 0):
        raise ValidationError(f"{name} must be {'>=' if allow_zero else '>'} 0, got {value!r}")
    return float(value)


def frame_time_s(data_bytes: int, bitrate: float, extended: bool = False, fd: bool = False,
                 data_bitrate: float | None = None) -> float:
    """Worst-case bus time [s] of one frame, interframe space included.

    Classic: :func:`classic_frame_bits` / ``bitrate``. CAN FD: nominal bits / ``bitrate`` +
    data-phase bits / ``data_bitrate`` (:func:`fd_frame_bits`); ``data_bitrate`` None means no
    bit-rate switch (the data phase at ``bitrate``).
    """
    bitrate = _rate("bitrate", bitrate)
    if not fd:
        return classic_frame_bits(data_bytes, extended) / bitrate
    data_rate = bitrate if data_bitrate is None else _rate("data_bitrate", data_bitrate)
    nominal, data = fd_frame_bits(data_bytes, extended)
    return nominal / bitrate + data / data_rate


@dataclass(frozen=True)
class BusLoad:
    """Worst-case load of one bus.

    Attributes
    ----------
    frames_per_s : dict of str to float
        Frames per second per kind (``command``, ``feedback``, ``heartbeat``).
    bits_per_s : dict of str to float
        Bus time per second per kind, in bits at the nominal rate (for CAN FD: busy time
        times ``bitrate``, so data-phase bits count as a fraction of a nominal bit).
    utilisation : float
        Fraction of the bus time used, worst case; > 1 means the traffic does not fit.
    """

    rate_hz: float
    bitrate: float
    data_bitrate: float | None
    fd: bool
    extended_id: bool
    heartbeat_hz: float
    frames_per_s: dict
    bits_per_s: dict
    utilisation: float

    @property
    def total_bits_per_s(self) -> float:
        """The bus load of every message together [bit/s]."""
        return sum(self.bits_per_s.values())


def _cycle_times(robot: RobotConfig, bitrate: float, fd: bool, data_bitrate: float | None,
                 extended: bool) -> dict[str, tuple[int, float]]:
    """Per kind: (frames, bus time [s]) of one cycle of every segment."""
    command_frames, command_s = 0, 0.0
    for seg in robot.segments:
        for length in command_lengths(seg.n, fd):
            command_frames += 1
            command_s += frame_time_s(length, bitrate, extended, fd, data_bitrate)
    joints = sum(seg.n for seg in robot.segments)
    # feedback and heartbeats are classic frames (pack_feedback / pack_heartbeat), on an FD bus too
    return {"command": (command_frames, command_s),
            "feedback": (joints, joints * frame_time_s(FEEDBACK_LENGTH, bitrate, extended)),
            "heartbeat": (joints, joints * frame_time_s(HEARTBEAT_LENGTH, bitrate, extended))}


def bus_load(robot: RobotConfig, rate_hz: float, bitrate: float = 1_000_000, heartbeat_hz: float = 10.0,
             fd: bool = False, data_bitrate: float | None = None, extended_id: bool = False) -> BusLoad:
    """Worst-case bus load of a robot: every segment's commands and feedback at ``rate_hz``.

    .. math::

        U = f\\,\\Big(\\sum_{\\text{command frames}} C_j + \\sum_{\\text{joints}} C_{fb}\\Big)
            + f_{hb} \\sum_{\\text{joints}} C_{hb}

    with :math:`C` the worst-case frame times of :func:`frame_time_s`, :math:`f` = ``rate_hz``
    and :math:`f_{hb}` = ``heartbeat_hz``. Per cycle: :math:`\\lceil n/3 \\rceil` command frames
    per segment (one with CAN FD) and one feedback frame (DLC 4) per joint; one heartbeat
    (DLC 2) per joint at ``heartbeat_hz``. Feedback and heartbeats stay classic frames on a
    CAN FD bus. Error frames and retransmissions are not counted.

    Parameters
    ----------
    robot : RobotConfig
    rate_hz : float
        Command and feedback rate [Hz], > 0.
    bitrate : float
        Nominal (arbitration) bit rate [bit/s].
    heartbeat_hz : float
        Heartbeat rate [Hz], >= 0.
    fd : bool
        CAN FD commands (one frame per segment, bit-rate switching).
    data_bitrate : float, optional
        CAN FD data-phase bit rate [bit/s]; None: no bit-rate switch. Only with ``fd``.
    extended_id : bool
        29-bit ids (a ``robot_id`` is set).
    """
    check_robot_fits(robot)
    rate_hz = _rate("rate_hz", rate_hz)
    heartbeat_hz = _rate("heartbeat_hz", heartbeat_hz, allow_zero=True)
    bitrate = _rate("bitrate", bitrate)
    if data_bitrate is not None:
        if not fd:
            raise ValidationError(f"data_bitrate applies to CAN FD only (fd=True), got {data_bitrate!r}")
        data_bitrate = _rate("data_bitrate", data_bitrate)
    per_cycle = _cycle_times(robot, bitrate, bool(fd), data_bitrate, bool(extended_id))
    rates = {"command": rate_hz, "feedback": rate_hz, "heartbeat": heartbeat_hz}
    frames = {kind: per_cycle[kind][0] * rates[kind] for kind in KINDS}
    busy = {kind: per_cycle[kind][1] * rates[kind] for kind in KINDS}
    return BusLoad(rate_hz, bitrate, data_bitrate, bool(fd), bool(extended_id), heartbeat_hz, frames,
                   {kind: busy[kind] * bitrate for kind in KINDS}, sum(busy.values()))


def max_rate_hz(robot: RobotConfig, utilisation: float = 1.0, bitrate: float = 1_000_000,
                heartbeat_hz: float = 10.0, fd: bool = False, data_bitrate: float | None = None,
                extended_id: bool = False) -> float:
    """The highest command/feedback rate [Hz] whose worst-case load is at most ``utilisation``.

    The load is affine in the rate, :math:`U(f) = U_{hb} + f\\,T_\\mathrm{cycle}`, so
    :math:`f_\\max = (U - U_{hb}) / T_\\mathrm{cycle}` (0 when heartbeats alone exceed it).
    """
    utilisation = _rate("utilisation", utilisation)
    one = bus_load(robot, 1.0, bitrate, heartbeat_hz, fd, data_bitrate, extended_id)
    heartbeat = one.bits_per_s["heartbeat"] / one.bitrate
    cycle = one.utilisation - heartbeat
    return max(0.0, (utilisation - heartbeat) / cycle)


#: (label, segments per bus, rate [Hz], fd, data bit rate) of the table in docs/can-protocol.md.
SCENARIOS = (
    ("classic 1 Mbit/s", 4, 100.0, False, None),
    ("classic 1 Mbit/s", 4, 1000.0, False, None),
    ("CAN FD 1/5 Mbit/s", 4, 100.0, True, 5_000_000),
    ("CAN FD 1/5 Mbit/s", 4, 1000.0, True, 5_000_000),
    ("classic 1 Mbit/s, one bus per segment", 1, 1000.0, False, None),
    ("CAN FD 1/5 Mbit/s, one bus per segment", 1, 1000.0, True, 5_000_000),
)


def load_table_markdown(robot: RobotConfig | None = None) -> str:
    """The worst-case load table of ``docs/can-protocol.md`` (default: the paper's robot, 4 x 5 joints).

    Standard ids, 1 Mbit/s nominal, heartbeats at 10 Hz. Columns: frames per second, kbit/s
    per kind (nominal-bit equivalents), worst-case utilisation, and the highest rate that
    fits at 100 % worst-case load.
    """
    base = paper_demo() if robot is None else robot
    rows = ["| bus | segments x joints | rate | frames/s | command kbit/s | feedback kbit/s | "
            "heartbeat kbit/s | total kbit/s | worst-case load | max rate at 100 % |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for label, segments, rate, fd, data_rate in SCENARIOS:
        sub = base.with_segment_count(min(segments, len(base.segments)))
        load = bus_load(sub, rate, fd=fd, data_bitrate=data_rate)
        counts = sorted({s.n for s in sub.segments})
        joints = str(counts[0]) if len(counts) == 1 else "(" + "+".join(str(s.n) for s in sub.segments) + ")"
        limit = max_rate_hz(sub, fd=fd, data_bitrate=data_rate)
        rows.append(
            f"| {label} | {len(sub.segments)} x {joints} | {rate:g} Hz | {sum(load.frames_per_s.values()):.0f} | "
            f"{load.bits_per_s['command'] / 1e3:.2f} | {load.bits_per_s['feedback'] / 1e3:.2f} | "
            f"{load.bits_per_s['heartbeat'] / 1e3:.2f} | {load.total_bits_per_s / 1e3:.2f} | "
            f"{100 * load.utilisation:.1f} % | {limit:.0f} Hz |")
    return "\n".join(rows) + "\n"


# --- CANopen (CiA 301 / 402, cyclic synchronous position; docs/canopen.md) ----------------------

#: Kinds of the cyclic CANopen traffic, in the order they are listed.
CANOPEN_KINDS = ("sync", "rpdo", "tpdo", "heartbeat")
#: Data bytes per frame: SYNC without counter (0x1019 = 0); RPDO1 = controlword u16 + target
#: position i32; TPDO1 = statusword u16 + position actual i32; heartbeat = the NMT state byte.
CANOPEN_LENGTHS = {"sync": 0, "rpdo": 6, "tpdo": 6, "heartbeat": 1}
_MAX_NODES = 127                                 # CiA 301 node ids 1..127


def _drives(drives) -> int:
    if isinstance(drives, bool) or not isinstance(drives, int) or not 1 <= drives <= _MAX_NODES:
        raise ValidationError(f"drives must be an integer in 1..{_MAX_NODES} (CANopen node ids), got {drives!r}")
    return drives


def canopen_load(drives: int, rate_hz: float, bitrate: float = 1_000_000,
                 heartbeat_period_s: float = 0.1) -> dict:
    """Worst-case load of a CANopen bus of ``drives`` CiA 402 drives in cyclic synchronous position.

    Per cycle (at ``rate_hz``): one SYNC (COB-ID 0x080, 0 bytes), one RPDO1 and one TPDO1 per
    drive (6 bytes each); besides, one heartbeat (1 byte) per drive every ``heartbeat_period_s``
    (0: heartbeats off, as 0x1017 = 0). Classic CAN, standard ids, worst-case stuffing
    (:func:`classic_frame_bits`: 55, 115, 115 and 65 bits)::

        U = f (C_sync + N (C_rpdo + C_tpdo)) / B + N C_hb / (T_hb B)

    SDO, NMT and EMCY frames (start-up, faults) and error frames are not counted.

    Returns
    -------
    dict
        ``frame_bits`` (kind -> worst-case bits of one frame), ``bits_per_cycle`` (SYNC + all
        PDOs of one cycle, heartbeats not included), ``cycle_time_us`` (their bus time per
        cycle [µs]), ``frames_per_s`` and ``bits_per_s`` (kind -> rate, heartbeats included),
        ``total_frames_per_s``, ``total_bits_per_s``, ``load`` (fraction of the bus time, worst
        case; > 1 does not fit) and the inputs ``drives``, ``rate_hz``, ``bitrate``,
        ``heartbeat_period_s``.
    """
    drives = _drives(drives)
    rate_hz = _rate("rate_hz", rate_hz)
    bitrate = _rate("bitrate", bitrate)
    heartbeat_period_s = _rate("heartbeat_period_s", heartbeat_period_s, allow_zero=True)
    bits = {kind: classic_frame_bits(length) for kind, length in CANOPEN_LENGTHS.items()}
    heartbeat_hz = 0.0 if heartbeat_period_s == 0 else 1.0 / heartbeat_period_s
    frames = {"sync": rate_hz, "rpdo": drives * rate_hz, "tpdo": drives * rate_hz,
              "heartbeat": drives * heartbeat_hz}
    bits_per_s = {kind: frames[kind] * bits[kind] for kind in CANOPEN_KINDS}
    per_cycle = bits["sync"] + drives * (bits["rpdo"] + bits["tpdo"])
    total = sum(bits_per_s.values())
    return {"drives": drives, "rate_hz": rate_hz, "bitrate": bitrate, "heartbeat_period_s": heartbeat_period_s,
            "frame_bits": bits, "bits_per_cycle": per_cycle, "cycle_time_us": per_cycle / bitrate * 1e6,
            "frames_per_s": frames, "bits_per_s": bits_per_s, "total_frames_per_s": sum(frames.values()),
            "total_bits_per_s": total, "load": total / bitrate}


def canopen_max_rate_hz(drives: int, bitrate: float = 1_000_000, heartbeat_period_s: float = 0.1,
                        utilisation: float = 1.0) -> float:
    """The highest cycle rate [Hz] at which ``drives`` drives load the bus at most ``utilisation``.

    The load is affine in the rate, so :math:`f_\\max = (U B - N C_{hb}/T_{hb}) / C_\\mathrm{cycle}`
    (0 when the heartbeats alone exceed ``utilisation``).
    """
    utilisation = _rate("utilisation", utilisation)
    one = canopen_load(drives, 1.0, bitrate, heartbeat_period_s)
    spare = utilisation * one["bitrate"] - one["bits_per_s"]["heartbeat"]
    return max(0.0, spare / one["bits_per_cycle"])


def canopen_max_drives(rate_hz: float, bitrate: float = 1_000_000, heartbeat_period_s: float = 0.1,
                       utilisation: float = 1.0) -> int:
    """The most drives (0..127) one bus carries at ``rate_hz`` with a worst-case load <= ``utilisation``."""
    utilisation = _rate("utilisation", utilisation)
    best = 0
    for n in range(1, _MAX_NODES + 1):
        if canopen_load(n, rate_hz, bitrate, heartbeat_period_s)["load"] > utilisation:
            break
        best = n
    return best


#: (label, drives per bus, rate [Hz]) of the table in docs/canopen.md.
CANOPEN_SCENARIOS = (
    ("4 x 5 drives, one bus", 20, 100.0),
    ("4 x 5 drives, one bus", 20, 1000.0),
    ("one bus per segment", 5, 1000.0),
    ("one bus per segment", 5, 500.0),
    ("4 drives", 4, 1000.0),
)


def canopen_load_table_markdown(scenarios=CANOPEN_SCENARIOS, bitrate: float = 1_000_000,
                                heartbeat_period_s: float = 0.1) -> str:
    """The CANopen bus-load table of ``docs/canopen.md``: classic CAN, worst-case stuffing.

    ``scenarios``: (label, drives, rate [Hz]) rows. Columns: frames per second, kbit/s per
    kind, bus time of one cycle's SYNC and PDOs, worst-case load, the highest rate for those
    drives and the most drives at that rate, both at 100 % worst-case load.
    """
    rows = ["| bus | drives | rate | frames/s | SYNC kbit/s | RPDO kbit/s | TPDO kbit/s | heartbeat kbit/s | "
            "total kbit/s | bus time per cycle | cycle period | worst-case load | max rate at 100 % | "
            "max drives at 100 % |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, drives, rate in scenarios:
        load = canopen_load(drives, rate, bitrate, heartbeat_period_s)
        kbit = {kind: load["bits_per_s"][kind] / 1e3 for kind in CANOPEN_KINDS}
        rows.append(
            f"| {label} | {drives} | {rate:g} Hz | {load['total_frames_per_s']:.0f} | {kbit['sync']:.2f} | "
            f"{kbit['rpdo']:.2f} | {kbit['tpdo']:.2f} | {kbit['heartbeat']:.2f} | "
            f"{load['total_bits_per_s'] / 1e3:.2f} | {load['cycle_time_us']:.0f} us | {1e6 / rate:.0f} us | "
            f"{100 * load['load']:.1f} % | {canopen_max_rate_hz(drives, bitrate, heartbeat_period_s):.0f} Hz | "
            f"{canopen_max_drives(rate, bitrate, heartbeat_period_s)} |")
    return "\n".join(rows) + "\n"


def main(argv=None) -> int:
    """``python -m robot_bridge.tools.busload``: the table of docs/can-protocol.md; with
    ``--canopen``: the table of docs/canopen.md, or one bus of ``--drives N`` at ``--rate-hz``."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m robot_bridge.tools.busload",
                                     description="worst-case CAN bus load (classic CAN: worst-case bit stuffing)")
    parser.add_argument("--canopen", action="store_true",
                        help="CANopen CiA 402 CSP traffic (SYNC, RPDO1, TPDO1, heartbeats) instead of the "
                             "project's own protocol")
    parser.add_argument("--drives", type=int, default=None, help="with --canopen: drives on the bus (1..127)")
    parser.add_argument("--rate-hz", type=float, action="append", default=None,
                        help="with --canopen --drives: cycle rate [Hz] (repeatable; default 100 and 1000)")
    parser.add_argument("--bitrate", type=float, default=1_000_000, help="with --canopen: bit rate [bit/s]")
    parser.add_argument("--heartbeat-period-s", type=float, default=0.1,
                        help="with --canopen: producer heartbeat period of every drive [s] (0: off)")
    args = parser.parse_args(argv)
    if not args.canopen:
        if args.drives is not None or args.rate_hz is not None:
            parser.error("--drives and --rate-hz need --canopen")
        print(load_table_markdown(), end="")
        return 0
    try:
        if args.drives is None:
            if args.rate_hz is not None:
                parser.error("--rate-hz needs --drives")
            scenarios = CANOPEN_SCENARIOS
        else:
            rates = args.rate_hz or [100.0, 1000.0]
            scenarios = tuple((f"{args.drives} drives", args.drives, rate) for rate in rates)
        print(canopen_load_table_markdown(scenarios, args.bitrate, args.heartbeat_period_s), end="")
    except ValidationError as exc:
        parser.error(str(exc))
    return 0


if __name__ == "__main__":  # pragma: no cover - prints the doc tables
    raise SystemExit(main())
