"""The CAN protocol between the robot bridge and the joint actuator nodes, as plain data.

Pure: no python-can, no bus. Frames are :class:`Frame` values; ``robot_bridge.bus`` is the only
module that puts them on a wire. The full contract, with tables, is ``docs/can-protocol.md``.

Frame identifiers (lower id = higher priority, so commands win arbitration over feedback)::

    standard 11 bit:  id = (kind << 8) | (segment << 4) | index
    extended 29 bit:  id = (robot_id << 16) | (kind << 8) | (segment << 4) | index

    kind 0 emergency stop (reserved), 1 command, 2 feedback, 3 heartbeat
    segment 0..15, index 0..15 (joint for feedback/heartbeat, frame number for commands),
    robot_id 0..255

Payload (little endian), protected in the manner of AUTOSAR E2E profile 1::

    byte 0        CRC-8 SAE J1850 over (data id low, data id high, bytes 1..end),
                  data id = arbitration_id & 0xFFFF
    byte 1        bits 0-3 alive counter 0..14 (15 never sent), bits 4-7 per-kind field
    bytes 2..     int16 joint displacements, 1 um per LSB

==============  ==========  ===================================  =========================
frame           DLC         byte 1 high nibble                   bytes 2..
==============  ==========  ===================================  =========================
command k       2 + 2 m     0                                    targets of joints 3k..3k+m-1
command (FD)    FD length   0                                    targets of all n joints
feedback        4           status: bit0 fault, bit1 saturated,  measured position
                            bit2 not homed
heartbeat       2           state: 0 init, 1 operational,        (none)
                            2 fault
==============  ==========  ===================================  =========================

Every decoder raises :class:`common.errors.ValidationError` and nothing else on malformed input.
"""

from __future__ import annotations

import collections
import enum
import math
import numbers
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from common.errors import ValidationError
from common.robot import RobotConfig
from common.validate import finite_array

__all__ = [
    "Kind", "Frame", "FeedbackStatus", "NodeState", "E2EStatus", "ACCEPTED",
    "AliveCounter", "AliveCounters", "E2EChecker",
    "CommandFrame", "FeedbackFrame", "HeartbeatFrame",
    "frame_id", "parse_id", "data_id", "crc8_sae_j1850", "e2e_crc",
    "raw_from_position_m", "position_m_from_raw", "command_frame_count", "command_lengths",
    "fd_length", "check_robot_fits", "pack_command", "unpack_command", "pack_feedback", "unpack_feedback",
    "pack_heartbeat", "unpack_heartbeat", "decode",
    "LSB_M", "RAW_MIN", "RAW_MAX", "POSITION_MIN_M", "POSITION_MAX_M", "COUNTER_MODULUS",
    "MAX_SEGMENTS", "MAX_JOINTS", "MAX_ROBOT_ID", "JOINTS_PER_FRAME", "FD_LENGTHS",
]


class Kind(enum.IntEnum):
    """The message kind, bits 8..10 of a standard id; lower is higher priority."""

    ESTOP = 0       # reserved for a future emergency stop: highest priority
    COMMAND = 1
    FEEDBACK = 2
    HEARTBEAT = 3


#: Segments addressable in an id (4 bits).
MAX_SEGMENTS = 16
#: Joints addressable per segment: the 4-bit index of feedback and heartbeat frames.
MAX_JOINTS = 16
#: Largest robot id of the extended (29-bit) format.
MAX_ROBOT_ID = 255
#: Joint targets per classic command frame (2 + 2 * 3 = 8 bytes).
JOINTS_PER_FRAME = 3
#: Fixed point: metres per LSB of an int16 joint value.
LSB_M = 1e-6
RAW_MIN, RAW_MAX = -32768, 32767
POSITION_MIN_M, POSITION_MAX_M = RAW_MIN * LSB_M, RAW_MAX * LSB_M
#: The alive counter runs 0..14 and wraps to 0; 15 is never sent.
COUNTER_MODULUS = 15
#: Payload lengths a CAN FD frame can have (DLC 0..15).
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
CLASSIC_MAX_LENGTH = 8
_STANDARD_ID_MAX = 0x7FF
_EXTENDED_ID_MAX = 0x1FFFFFFF
_HEADER = 2     # CRC byte and counter byte
_FEEDBACK_LENGTH = 4
_HEARTBEAT_LENGTH = 2


def _int(name: str, value, low: int, high: int, where: str = "") -> int:
    """``value`` as int after checking it is an integer (not a bool) in low..high."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValidationError(f"{where}{name} must be an integer in {low}..{high}, got {value!r:.80}")
    if not low <= value <= high:
        raise ValidationError(f"{where}{name} must be in {low}..{high}, got {value!r}")
    return int(value)


def _flag(name: str, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValidationError(f"{name} must be a bool, got {value!r:.80}")
    return bool(value)


@dataclass(frozen=True)
class Frame:
    """One CAN data frame as plain data.

    Parameters
    ----------
    arbitration_id : int
        0..0x7FF for a standard id, 0..0x1FFFFFFF for an extended id.
    data : bytes
        The payload; any bytes-like value is stored as ``bytes``. At most 8 bytes for a
        classic frame; for CAN FD one of :data:`FD_LENGTHS`.
    is_extended_id : bool
        29-bit identifier.
    is_fd : bool
        CAN FD frame (the bus sends it with bit-rate switching).

    Raises
    ------
    ValidationError
        Any field out of range or of the wrong type.
    """

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_fd: bool = False

    def __post_init__(self):
        extended = _flag("is_extended_id", self.is_extended_id)
        fd = _flag("is_fd", self.is_fd)
        limit = _EXTENDED_ID_MAX if extended else _STANDARD_ID_MAX
        ident = _int("arbitration_id", self.arbitration_id, 0, limit)
        if not isinstance(self.data, (bytes, bytearray, memoryview)):
            raise ValidationError(f"data must be bytes, got {type(self.data).__name__}")
        data = bytes(self.data)
        if fd and len(data) not in FD_LENGTHS:
            raise ValidationError(f"a CAN FD payload must have one of the lengths {FD_LENGTHS}, got {len(data)}")
        if not fd and len(data) > CLASSIC_MAX_LENGTH:
            raise ValidationError(f"a classic CAN payload has at most 8 bytes, got {len(data)}")
        for name, value in (("arbitration_id", ident), ("data", data), ("is_extended_id", extended),
                            ("is_fd", fd)):
            object.__setattr__(self, name, value)


# --- identifiers -------------------------------------------------------------------------------

def frame_id(kind: int, segment: int, index: int, robot_id: int | None = None) -> int:
    """The arbitration id of a frame.

    .. math::

        \\mathrm{id} = 2^{16} r + 2^{8} k + 2^{4} s + i

    with kind :math:`k \\in 0..3` (:class:`Kind`), segment :math:`s \\in 0..15`, index
    :math:`i \\in 0..15` (joint of feedback and heartbeat frames, frame number of commands) and
    robot id :math:`r \\in 0..255`; without a robot id the term is absent and the id is a
    standard 11-bit id, with one it is an extended 29-bit id.

    Returns
    -------
    int
        The id; lower ids win arbitration.

    Raises
    ------
    ValidationError
        An argument out of range, named with its value.
    """
    kind = _int("kind", kind, 0, len(Kind) - 1)
    segment = _int("segment", segment, 0, MAX_SEGMENTS - 1)
    index = _int("index", index, 0, 15)
    ident = (kind << 8) | (segment << 4) | index
    if robot_id is None:
        return ident
    return (_int("robot_id", robot_id, 0, MAX_ROBOT_ID) << 16) | ident


def parse_id(arbitration_id: int, is_extended: bool) -> tuple[int, int, int, int | None]:
    """Invert :func:`frame_id`: ``(kind, segment, index, robot_id)``; ``robot_id`` None for standard ids.

    Raises
    ------
    ValidationError
        ``arbitration_id`` is not an id :func:`frame_id` can produce (out of range, unknown
        kind, bits above the robot id set).
    """
    extended = _flag("is_extended", is_extended)
    ident = _int("arbitration_id", arbitration_id, 0, _EXTENDED_ID_MAX if extended else _STANDARD_ID_MAX)
    kind = (ident >> 8) & (0xFF if extended else 0x7)
    if kind >= len(Kind):
        raise ValidationError(f"arbitration_id 0x{ident:X}: kind must be in 0..{len(Kind) - 1}, got {kind}")
    robot_id = None
    if extended:
        robot_id = ident >> 16
        if robot_id > MAX_ROBOT_ID:
            raise ValidationError(f"arbitration_id 0x{ident:X}: robot_id must be in 0..{MAX_ROBOT_ID}, got {robot_id}")
    return kind, (ident >> 4) & 0xF, ident & 0xF, robot_id


def data_id(arbitration_id: int) -> int:
    """The 16-bit E2E data id of a frame: ``arbitration_id & 0xFFFF`` (the robot id is not part of it)."""
    return int(arbitration_id) & 0xFFFF


# --- CRC ---------------------------------------------------------------------------------------

_POLY = 0x1D


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ _POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _crc_table()


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final xor 0xFF, no reflection.

    The AUTOSAR ``Crc_CalculateCRC8`` routine; check value ``crc8_sae_j1850(b"123456789") == 0x4B``.
    """
    crc = 0xFF
    for byte in data:
        crc = _TABLE[crc ^ byte]
    return crc ^ 0xFF


def e2e_crc(arbitration_id: int, payload: bytes) -> int:
    """The CRC byte of a frame: CRC-8 SAE J1850 over the data id (low, high byte) and ``payload``.

    ``payload`` is the frame's data without the CRC byte (bytes 1..end).
    """
    did = data_id(arbitration_id)
    return crc8_sae_j1850(bytes((did & 0xFF, did >> 8)) + bytes(payload))


def _seal(arbitration_id: int, body: bytes, extended: bool, fd: bool) -> Frame:
    """The frame whose data is the CRC of ``body`` followed by ``body``."""
    return Frame(arbitration_id, bytes((e2e_crc(arbitration_id, body),)) + body, extended, fd)


# --- fixed point -------------------------------------------------------------------------------

def raw_from_position_m(position_m, name: str = "position_m", where: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Joint displacements [m] as int16 fixed point, saturating.

    .. math::

        q = \\min(\\max(\\operatorname{round}(x / 10^{-6}\\,\\mathrm{m}), -32768), 32767)

    Rounding is to the nearest LSB (ties to even), so the quantisation error of a value in
    range is at most 0.5 um. Out-of-range values saturate at the nearest end; they never wrap.

    Parameters
    ----------
    position_m : array_like, shape (...)
        Displacements [m]; must be finite.

    Returns
    -------
    raw : ndarray of int16, shape (...)
    saturated : ndarray of bool, shape (...)
        True where the value was outside :data:`POSITION_MIN_M` .. :data:`POSITION_MAX_M`
        (after rounding) and was clipped.

    Raises
    ------
    ValidationError
        NaN or Inf (never packed), or a non-numeric value.
    """
    x = finite_array(name, position_m, where=where)
    # clip far outside first so the scaling cannot overflow; +-1 m is far beyond +-32.768 mm
    lsb = np.rint(np.clip(x, -1.0, 1.0) * 1e6)
    saturated = (lsb < RAW_MIN) | (lsb > RAW_MAX)
    return np.clip(lsb, RAW_MIN, RAW_MAX).astype(np.int16), saturated


def position_m_from_raw(raw) -> np.ndarray:
    """Joint displacements [m] of int16 fixed-point values: ``raw * 1e-6``."""
    return np.asarray(raw, dtype=np.float64) * LSB_M


# --- alive counters ----------------------------------------------------------------------------

class AliveCounter:
    """The sender's alive counter of one frame id: 0, 1, ..., 14, 0, ... (15 is never sent).

    Parameters
    ----------
    start : int
        The first value :meth:`next` returns, 0..14.
    """

    def __init__(self, start: int = 0):
        self.value = _int("counter start", start, 0, COUNTER_MODULUS - 1)

    def next(self) -> int:
        """The value for the frame about to be sent; advances the counter."""
        value = self.value
        self.value = (value + 1) % COUNTER_MODULUS
        return value

    def __repr__(self) -> str:
        return f"AliveCounter(value={self.value})"


class AliveCounters:
    """One :class:`AliveCounter` per arbitration id, created on first use.

    Pass it as the ``counter`` of :func:`pack_command`, :func:`pack_feedback` or
    :func:`pack_heartbeat`: each frame then draws the next value of its own id.
    """

    def __init__(self):
        self._by_id: dict[int, AliveCounter] = {}

    def __getitem__(self, arbitration_id: int) -> AliveCounter:
        counter = self._by_id.get(arbitration_id)
        if counter is None:
            counter = self._by_id[arbitration_id] = AliveCounter()
        return counter

    def next(self, arbitration_id: int) -> int:
        """The next counter value of ``arbitration_id``."""
        return self[arbitration_id].next()


def _counter_value(counter, arbitration_id: int, where: str) -> int:
    if isinstance(counter, AliveCounters):
        return counter.next(arbitration_id)
    if isinstance(counter, AliveCounter):
        return counter.next()
    return _int("counter", counter, 0, COUNTER_MODULUS - 1, where)


def _check_counter(counter, where: str) -> None:
    """Reject a bad counter before anything is drawn from a counter object."""
    if not isinstance(counter, (AliveCounter, AliveCounters)):
        _int("counter", counter, 0, COUNTER_MODULUS - 1, where)


# --- frame layouts -----------------------------------------------------------------------------

class FeedbackStatus(enum.IntFlag):
    """Status flags of a feedback frame (byte 1, bits 4..7; bit 3 of the nibble is reserved)."""

    FAULT = 1
    SATURATED = 2   # the reported value is clipped (fixed-point range or actuator limit)
    NOT_HOMED = 4


class NodeState(enum.IntEnum):
    """State of a joint node in its heartbeat (byte 1, bits 4..7)."""

    INIT = 0
    OPERATIONAL = 1
    FAULT = 2


def command_frame_count(n: int, fd: bool = False) -> int:
    """Command frames per segment of ``n`` joints: :math:`\\lceil n/3 \\rceil` classic, 1 with CAN FD."""
    n = _int("n", n, 1, MAX_JOINTS)
    return 1 if fd else -(-n // JOINTS_PER_FRAME)


def fd_length(length: int) -> int:
    """The smallest CAN FD payload length (:data:`FD_LENGTHS`) that holds ``length`` bytes."""
    length = _int("length", length, 0, FD_LENGTHS[-1])
    return next(size for size in FD_LENGTHS if size >= length)


def command_lengths(n: int, fd: bool = False) -> list[int]:
    """Payload length of each command frame of a segment of ``n`` joints.

    Classic: :math:`2 + 2 m_k` with :math:`m_k = \\min(3, n - 3k)` joints in frame k; CAN FD:
    one frame of :func:`fd_length` :math:`(2 + 2n)` bytes.
    """
    n = _int("n", n, 1, MAX_JOINTS)
    if fd:
        return [fd_length(_HEADER + 2 * n)]
    return [_HEADER + 2 * min(JOINTS_PER_FRAME, n - JOINTS_PER_FRAME * k)
            for k in range(command_frame_count(n))]


def check_robot_fits(robot: RobotConfig) -> None:
    """Raise unless every segment and joint of ``robot`` has an id: <= 16 segments, <= 16 joints each."""
    if not isinstance(robot, RobotConfig):
        raise ValidationError(f"robot must be a RobotConfig, got {type(robot).__name__}")
    if len(robot.segments) > MAX_SEGMENTS:
        raise ValidationError(f"robot {robot.name}: the CAN ids address at most {MAX_SEGMENTS} segments, "
                              f"got {len(robot.segments)}")
    for s, seg in enumerate(robot.segments):
        if seg.n > MAX_JOINTS:
            raise ValidationError(f"segment {s}: the CAN ids address at most {MAX_JOINTS} joints, got n = {seg.n}")


def _check_address(segment, robot_id, where_joint: int | None = None) -> str:
    segment = _int("segment", segment, 0, MAX_SEGMENTS - 1)
    if robot_id is not None:
        _int("robot_id", robot_id, 0, MAX_ROBOT_ID, f"segment {segment}: ")
    return f"segment {segment}: " if where_joint is None else f"segment {segment} joint {where_joint}: "


def pack_command(segment: int, targets_m, counter, fd: bool = False,
                 robot_id: int | None = None) -> tuple[list[Frame], np.ndarray]:
    """The command frames of one segment.

    Classic CAN: frame k (id index k) carries the targets of joints 3k, 3k+1, 3k+2 (the last
    frame fewer), :math:`\\lceil n/3 \\rceil` frames of DLC :math:`2 + 2 m_k`. CAN FD: one frame
    (index 0) with all n targets, zero-padded to the next FD length.

    Parameters
    ----------
    segment : int
        0..15.
    targets_m : array_like, shape (n,), 1 <= n <= 16
        Joint displacement targets [m]; finite. Values outside +-32.767 mm saturate.
    counter : int, AliveCounter, AliveCounters or sequence of these, one per frame
        The alive counter of each frame. An ``int`` (0..14) is used for every frame; an
        :class:`AliveCounters` draws each frame's value from the counter of its own id, which
        is how a sender keeps one counter per id; a sequence gives one int or
        :class:`AliveCounter` per frame. A single :class:`AliveCounter` is accepted only when
        the segment has one frame (it belongs to one id).
    fd : bool
        One CAN FD frame instead of classic frames.
    robot_id : int, optional
        0..255: extended 29-bit ids; None: standard ids.

    Returns
    -------
    frames : list of Frame
        In id order.
    saturated : ndarray of bool, shape (n,)
        True for each joint whose target was clipped to the int16 range.

    Raises
    ------
    ValidationError
        Bad segment, robot id, counter, n out of 1..16, NaN or Inf targets. Nothing is drawn
        from a counter object when the call fails.
    """
    where = _check_address(segment, robot_id)
    fd = _flag("fd", fd)
    raw, saturated = raw_from_position_m(targets_m, "targets_m", where)
    if raw.ndim != 1 or not 1 <= raw.shape[0] <= MAX_JOINTS:
        raise ValidationError(f"{where}targets_m must have shape (n,) with 1 <= n <= {MAX_JOINTS}, got {raw.shape}")
    n = raw.shape[0]
    lengths = command_lengths(n, fd)
    ids = [frame_id(Kind.COMMAND, segment, k, robot_id) for k in range(len(lengths))]
    if isinstance(counter, (list, tuple)):
        if len(counter) != len(ids):
            raise ValidationError(f"{where}counter must give one value per frame ({len(ids)}), got {len(counter)}")
        for value in counter:
            _check_counter(value, where)
        per_frame = list(counter)
    elif isinstance(counter, AliveCounter) and len(ids) > 1:
        raise ValidationError(f"{where}one AliveCounter cannot serve {len(ids)} frame ids; "
                              "pass an AliveCounters or one counter per frame")
    else:
        _check_counter(counter, where)
        per_frame = [counter] * len(ids)
    frames = []
    for k, (ident, length) in enumerate(zip(ids, lengths)):
        joints = raw if fd else raw[JOINTS_PER_FRAME * k: JOINTS_PER_FRAME * (k + 1)]
        count = _counter_value(per_frame[k], ident, where)
        body = bytes((count,)) + joints.astype("<i2").tobytes()
        body += bytes(length - 1 - len(body))
        frames.append(_seal(ident, body, robot_id is not None, fd))
    return frames, saturated


def pack_feedback(segment: int, joint: int, position_m: float, status, counter,
                  robot_id: int | None = None) -> Frame:
    """The feedback frame of one joint node: CRC, counter | status << 4, int16 position (DLC 4).

    Parameters
    ----------
    segment, joint : int
        0..15 each.
    position_m : float
        Measured joint displacement [m]; finite. A value outside +-32.767 mm saturates and
        sets :attr:`FeedbackStatus.SATURATED` in the frame.
    status : FeedbackStatus or int
        0..7 (bit 3 is reserved and must be 0).
    counter : int, AliveCounter or AliveCounters
        Alive counter of this frame id.
    robot_id : int, optional
        Extended ids when given.

    Raises
    ------
    ValidationError
        Any argument out of range, NaN or Inf.
    """
    where = _check_address(segment, robot_id, joint)
    joint = _int("joint", joint, 0, MAX_JOINTS - 1, where)
    status = _int("status", status, 0, 7, where)
    if np.ndim(position_m) != 0:
        raise ValidationError(f"{where}position_m must be a scalar, got shape {np.shape(position_m)}")
    raw, saturated = raw_from_position_m(position_m, "position_m", where)
    if saturated:
        status |= FeedbackStatus.SATURATED
    _check_counter(counter, where)
    ident = frame_id(Kind.FEEDBACK, segment, joint, robot_id)
    count = _counter_value(counter, ident, where)
    body = bytes((count | int(status) << 4,)) + raw.astype("<i2").tobytes()
    return _seal(ident, body, robot_id is not None, False)


def pack_heartbeat(segment: int, joint: int, state, counter, robot_id: int | None = None) -> Frame:
    """The heartbeat frame of one joint node: CRC, counter | state << 4 (DLC 2).

    Parameters
    ----------
    segment, joint : int
        0..15 each.
    state : NodeState or int
        0 init, 1 operational, 2 fault.
    counter : int, AliveCounter or AliveCounters
        Alive counter of this frame id.
    robot_id : int, optional
        Extended ids when given.
    """
    where = _check_address(segment, robot_id, joint)
    joint = _int("joint", joint, 0, MAX_JOINTS - 1, where)
    state = _int("state", state, 0, len(NodeState) - 1, where)
    _check_counter(counter, where)
    ident = frame_id(Kind.HEARTBEAT, segment, joint, robot_id)
    body = bytes((_counter_value(counter, ident, where) | state << 4,))
    return _seal(ident, body, robot_id is not None, False)


# --- decoding ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class CommandFrame:
    """A decoded command frame: targets of joints ``first_joint .. first_joint + len(targets_m) - 1``.

    For a CAN FD frame ``targets_m`` holds every slot of the payload, the zero padding after
    the segment's n joints included (the receiver knows n from the robot description).
    """

    segment: int
    frame_index: int
    first_joint: int
    targets_m: tuple[float, ...]
    counter: int
    robot_id: int | None
    is_fd: bool


@dataclass(frozen=True)
class FeedbackFrame:
    """A decoded feedback frame of one joint node."""

    segment: int
    joint: int
    position_m: float
    status: FeedbackStatus
    counter: int
    robot_id: int | None


@dataclass(frozen=True)
class HeartbeatFrame:
    """A decoded heartbeat frame of one joint node."""

    segment: int
    joint: int
    state: NodeState
    counter: int
    robot_id: int | None


def _length_ok(kind: int, frame: Frame) -> bool:
    """The payload length rule of each kind (the E2E checker's "bad_length")."""
    size = len(frame.data)
    if kind == Kind.COMMAND:
        if frame.is_fd:
            return size >= _HEADER + 2 and (size - _HEADER) % 2 == 0
        return size in (4, 6, 8)
    if kind == Kind.FEEDBACK:
        return size == _FEEDBACK_LENGTH
    if kind == Kind.HEARTBEAT:
        return size == _HEARTBEAT_LENGTH
    return size >= _HEADER  # kind 0: layout not defined yet, only the E2E header is required


def _where(kind: int, segment: int, index: int) -> str:
    label = "frame" if kind == Kind.COMMAND else "joint"
    return f"{Kind(kind).name.lower()} segment {segment} {label} {index}: "


def _verified(frame) -> tuple[int, int, int, int | None, int, int]:
    """``(kind, segment, index, robot_id, counter, high nibble)`` of a frame with a valid CRC and length."""
    if not isinstance(frame, Frame):
        raise ValidationError(f"frame must be a Frame, got {type(frame).__name__}")
    kind, segment, index, robot_id = parse_id(frame.arbitration_id, frame.is_extended_id)
    if kind == Kind.ESTOP:
        raise ValidationError(f"arbitration_id 0x{frame.arbitration_id:X}: kind 0 (emergency stop) is reserved")
    where = _where(kind, segment, index)
    if not _length_ok(kind, frame):
        raise ValidationError(f"{where}payload length {len(frame.data)} is not valid for this kind"
                              f"{' (CAN FD)' if frame.is_fd else ''}")
    expected = e2e_crc(frame.arbitration_id, frame.data[1:])
    if frame.data[0] != expected:
        raise ValidationError(f"{where}CRC mismatch: got 0x{frame.data[0]:02X}, expected 0x{expected:02X}")
    counter = frame.data[1] & 0xF
    if counter >= COUNTER_MODULUS:
        raise ValidationError(f"{where}alive counter must be in 0..14, got {counter}")
    return kind, segment, index, robot_id, counter, frame.data[1] >> 4


def decode(frame: Frame) -> CommandFrame | FeedbackFrame | HeartbeatFrame:
    """Decode any frame of the protocol, after checking its id, length and CRC.

    Sequence checks (counters, timeouts) are :class:`E2EChecker`'s job, not this function's.

    Raises
    ------
    ValidationError
        Unknown or reserved id, wrong length, CRC mismatch, counter 15, a non-zero reserved
        field, an unknown node state, a joint index beyond 15. Never any other exception.
    """
    kind, segment, index, robot_id, counter, nibble = _verified(frame)
    where = _where(kind, segment, index)
    values = np.frombuffer(frame.data, dtype="<i2", offset=_HEADER) if len(frame.data) > _HEADER else ()
    if kind == Kind.COMMAND:
        if nibble != 0:
            raise ValidationError(f"{where}bits 4..7 of byte 1 must be 0, got {nibble}")
        if frame.is_fd and index != 0:
            raise ValidationError(f"{where}a CAN FD command must have frame index 0, got {index}")
        first = JOINTS_PER_FRAME * index
        if first + len(values) > MAX_JOINTS and not frame.is_fd:
            raise ValidationError(f"{where}joints {first}..{first + len(values) - 1} exceed joint index 15")
        targets = tuple(float(x) for x in position_m_from_raw(values))
        return CommandFrame(segment, index, first, targets, counter, robot_id, frame.is_fd)
    if kind == Kind.FEEDBACK:
        return FeedbackFrame(segment, index, float(position_m_from_raw(values[0])), FeedbackStatus(nibble),
                             counter, robot_id)
    if nibble >= len(NodeState):
        raise ValidationError(f"{where}node state must be in 0..{len(NodeState) - 1}, got {nibble}")
    return HeartbeatFrame(segment, index, NodeState(nibble), counter, robot_id)


def _decode_kind(frame: Frame, kind: Kind):
    decoded = decode(frame)
    expected = {Kind.COMMAND: CommandFrame, Kind.FEEDBACK: FeedbackFrame, Kind.HEARTBEAT: HeartbeatFrame}[kind]
    if not isinstance(decoded, expected):
        raise ValidationError(f"arbitration_id 0x{frame.arbitration_id:X} is not a {kind.name.lower()} frame")
    return decoded


def unpack_command(frames: Iterable[Frame], n: int | None = None) -> np.ndarray:
    """The joint targets [m] of one segment's command frames (a test and decoder helper).

    Parameters
    ----------
    frames : iterable of Frame
        Every command frame of one segment and robot, in any order: classic frames 0..K-1
        (all but the last carrying 3 joints) or one CAN FD frame.
    n : int, optional
        Number of joints. Required to strip the padding of a CAN FD frame (without it every
        slot is returned); for classic frames it is checked against the frames.

    Returns
    -------
    ndarray, shape (n,)

    Raises
    ------
    ValidationError
        Any frame invalid (see :func:`decode`), frames of different segments or robots,
        missing, duplicated or short frames, a non-zero FD padding slot, ``n`` inconsistent.
    """
    try:
        frames = list(frames)
    except TypeError as exc:
        raise ValidationError(f"frames must be an iterable of Frame, got {type(frames).__name__}") from exc
    if not frames:
        raise ValidationError("frames must hold at least one command frame")
    decoded = sorted((_decode_kind(f, Kind.COMMAND) for f in frames), key=lambda c: c.frame_index)
    first = decoded[0]
    where = f"segment {first.segment}: "
    for c in decoded:
        if (c.segment, c.robot_id, c.is_fd) != (first.segment, first.robot_id, first.is_fd):
            raise ValidationError(f"{where}frames mix segments, robots or formats: "
                                  f"segment {c.segment} robot {c.robot_id} fd {c.is_fd}")
    if n is not None:
        n = _int("n", n, 1, MAX_JOINTS, where)
    if first.is_fd:
        if len(decoded) != 1:
            raise ValidationError(f"{where}a CAN FD command is one frame, got {len(decoded)}")
        slots = np.array(first.targets_m)
        if n is None:
            return slots
        if n > len(slots) or np.any(slots[n:] != 0.0):
            raise ValidationError(f"{where}a CAN FD command of {len(slots)} slots does not carry n = {n} "
                                  "joints followed by zero padding")
        return slots[:n]
    indices = [c.frame_index for c in decoded]
    if indices != list(range(len(decoded))):
        raise ValidationError(f"{where}command frames must be 0..{len(decoded) - 1} once each, got {indices}")
    if any(len(c.targets_m) != JOINTS_PER_FRAME for c in decoded[:-1]):
        raise ValidationError(f"{where}every command frame but the last must carry {JOINTS_PER_FRAME} joints")
    targets = np.array([t for c in decoded for t in c.targets_m])
    if n is not None and n != len(targets):
        raise ValidationError(f"{where}frames carry {len(targets)} joints, expected n = {n}")
    return targets


def unpack_feedback(frame: Frame) -> tuple[int, int, float, FeedbackStatus, int]:
    """``(segment, joint, position_m, status, counter)`` of a feedback frame; see :func:`decode`."""
    fb = _decode_kind(frame, Kind.FEEDBACK)
    return fb.segment, fb.joint, fb.position_m, fb.status, fb.counter


def unpack_heartbeat(frame: Frame) -> tuple[int, int, NodeState, int]:
    """``(segment, joint, state, counter)`` of a heartbeat frame; see :func:`decode`."""
    hb = _decode_kind(frame, Kind.HEARTBEAT)
    return hb.segment, hb.joint, hb.state, hb.counter


# --- receiver-side E2E check -------------------------------------------------------------------

class E2EStatus(enum.StrEnum):
    """Outcome of :meth:`E2EChecker.check` (the names of AUTOSAR E2E profile 1, lower case)."""

    INITIAL = "initial"                 # first frame of an id (or after a counter 15): accepted
    OK = "ok"                           # counter advanced by 1: accepted
    OK_LOST = "ok_lost"                 # advanced by 2..max_delta_counter: frames lost, accepted
    REPEATED = "repeated"               # same counter as the last accepted frame: rejected
    WRONG_SEQUENCE = "wrong_sequence"   # jump > max_delta_counter or backwards: rejected
    CRC = "crc"                         # checksum mismatch: rejected
    BAD_LENGTH = "bad_length"           # payload length wrong for the kind: rejected


#: The statuses whose data a receiver uses.
ACCEPTED = frozenset({E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK_LOST})


class E2EChecker:
    """Receiver-side E2E check, per arbitration id, in the manner of AUTOSAR E2E profile 1.

    For each received frame, in this order: the payload length (``bad_length``), the CRC
    (``crc``), then the alive counter against the last one of the same id. With
    :math:`\\Delta = (c - c_\\mathrm{last}) \\bmod 15`:

    ==================================  =================  ========  ===============
    condition                           status             data      reference
    ==================================  =================  ========  ===============
    no reference yet                    ``initial``        accepted  c
    :math:`\\Delta = 0`                  ``repeated``       rejected  unchanged
    :math:`\\Delta = 1`                  ``ok``             accepted  c
    :math:`2 \\le \\Delta \\le D`          ``ok_lost``        accepted  c
    :math:`\\Delta > D` (or backwards)   ``wrong_sequence`` rejected  c (resync)
    counter 15 (never sent)             ``wrong_sequence`` rejected  none
    ==================================  =================  ========  ===============

    with :math:`D` = ``max_delta_counter``. After ``wrong_sequence`` the rejected frame's
    counter becomes the reference, so the next frame in sequence with it is accepted again
    (AUTOSAR's ``LastValidCounter`` update, with no extra sync frames). ``bad_length`` and
    ``crc`` leave the state unchanged. A frame moving backwards by k appears as a jump of
    15 - k, so backwards steps are ``wrong_sequence`` whenever 15 - k > D.

    The time of every accepted frame is recorded; :meth:`timed_out` says whether an id has
    been silent or stale (only rejected frames) for longer than a timeout. The key is the
    arbitration id alone: one bus uses one id format.

    Parameters
    ----------
    max_delta_counter : int
        Largest accepted counter jump :math:`D`, 1..14.

    Attributes
    ----------
    counts : collections.Counter
        Frames seen per :class:`E2EStatus`, for the rejection counters of the service.
    """

    def __init__(self, max_delta_counter: int = 2):
        self.max_delta_counter = _int("max_delta_counter", max_delta_counter, 1, COUNTER_MODULUS - 1)
        self._last_counter: dict[int, int | None] = {}
        self._last_ok_s: dict[int, float] = {}
        self.counts: collections.Counter = collections.Counter()

    def check(self, frame: Frame, now_s: float) -> E2EStatus:
        """Classify a received frame and update the state of its id.

        Parameters
        ----------
        frame : Frame
            A frame of the protocol.
        now_s : float
            Its receive time [s] (any monotonic clock, the one :meth:`timed_out` is given).

        Raises
        ------
        ValidationError
            ``frame`` is not a :class:`Frame`, its id is not one of the protocol, or
            ``now_s`` is not finite. (Kind 0 frames are checked like the others, with any
            length >= 2; :func:`decode` still rejects them.)
        """
        if not isinstance(frame, Frame):
            raise ValidationError(f"frame must be a Frame, got {type(frame).__name__}")
        now_s = _time("now_s", now_s)
        status = self._classify(frame)
        if status in ACCEPTED:
            self._last_ok_s[frame.arbitration_id] = now_s
        self.counts[status] += 1
        return status

    def _classify(self, frame: Frame) -> E2EStatus:
        kind = parse_id(frame.arbitration_id, frame.is_extended_id)[0]
        if not _length_ok(kind, frame):
            return E2EStatus.BAD_LENGTH
        if frame.data[0] != e2e_crc(frame.arbitration_id, frame.data[1:]):
            return E2EStatus.CRC
        ident, counter = frame.arbitration_id, frame.data[1] & 0xF
        if counter >= COUNTER_MODULUS:
            self._last_counter[ident] = None
            return E2EStatus.WRONG_SEQUENCE
        last = self._last_counter.get(ident)
        if last is None:
            self._last_counter[ident] = counter
            return E2EStatus.INITIAL
        delta = (counter - last) % COUNTER_MODULUS
        if delta == 0:
            return E2EStatus.REPEATED
        self._last_counter[ident] = counter
        if delta == 1:
            return E2EStatus.OK
        if delta <= self.max_delta_counter:
            return E2EStatus.OK_LOST
        return E2EStatus.WRONG_SEQUENCE

    def timed_out(self, arbitration_id: int, now_s: float, timeout_s: float) -> bool:
        """True when no frame of ``arbitration_id`` was accepted in the last ``timeout_s`` seconds.

        .. math:: t_\\mathrm{now} - t_\\mathrm{last\\,accepted} > t_\\mathrm{timeout}

        An id never accepted is timed out (silent). Rejected frames (repeated, out of
        sequence, corrupt) do not refresh the time, so a node stuck on one counter value is
        reported stale.
        """
        now_s = _time("now_s", now_s)
        timeout_s = _time("timeout_s", timeout_s)
        if not timeout_s > 0.0:
            raise ValidationError(f"timeout_s must be > 0, got {timeout_s!r}")
        last = self._last_ok_s.get(arbitration_id)
        return last is None or now_s - last > timeout_s

    def reset(self, arbitration_id: int | None = None) -> None:
        """Forget the state of one id (its next frame is ``initial``), or of every id."""
        if arbitration_id is None:
            self._last_counter.clear()
            self._last_ok_s.clear()
        else:
            self._last_counter.pop(arbitration_id, None)
            self._last_ok_s.pop(arbitration_id, None)


def _time(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValidationError(f"{name} must be a finite number of seconds, got {value!r:.80}")
    return float(value)


def acceptance_filter(kinds: tuple[int, ...], robot_id: int | None = None) -> list[tuple[int, int, bool]]:
    """``(can_id, can_mask, extended)`` filters that pass exactly the frames of ``kinds``.

    One filter per kind: the kind bits (and, for extended ids, the robot id and the zero top
    bits) must match; segment and index are free. For a SocketCAN socket the kernel drops
    everything else.
    """
    out = []
    for kind in kinds:
        kind = _int("kind", kind, 0, len(Kind) - 1)
        if robot_id is None:
            out.append((kind << 8, 0x700, False))
        else:
            rid = _int("robot_id", robot_id, 0, MAX_ROBOT_ID)
            out.append(((rid << 16) | (kind << 8), 0x1FFFFF00, True))
    return out


def check_robot_fits_protocol(robot: RobotConfig) -> None:
    """Raise :class:`~common.errors.ConfigError` unless the frames can carry ``robot`` over its whole workspace.

    Two limits of the protocol, checked before a bridge, simulated bus or DBC is made:

    - the ids address at most :data:`MAX_SEGMENTS` segments of at most :data:`MAX_JOINTS`
      joints (:func:`check_robot_fits`);
    - a joint value is an int16 at :data:`LSB_M` per LSB, :math:`|\\rho_i| \\le` 32.767 mm
      (:data:`POSITION_MAX_M`). Over the workspace :math:`\\lVert\\bar\\rho\\rVert \\le d\\,
      \\varphi_\\mathrm{max}` joint i reaches

      .. math:: \\max |\\rho_i| = d_i \\, \\varphi_\\mathrm{max},

      with :math:`d_i` its distance [m] (``distance_m``) and :math:`\\varphi_\\mathrm{max}`
      the largest bending angle [rad] (``framework.phi_max_rad``); a larger value saturates
      on the bus, so the joints no longer sum to zero.

    Raises
    ------
    ConfigError
        Naming the segment, the joint and the limit.
    """
    from common.errors import ConfigError  # appended function: the module's imports stay as they were

    try:
        check_robot_fits(robot)
    except ValidationError as exc:
        raise ConfigError(str(exc)) from None
    phi_max = robot.framework.phi_max_rad
    for seg in robot.segments:
        for joint, distance_m in enumerate(seg.distance_m):
            reach_m = distance_m * phi_max
            if reach_m > POSITION_MAX_M:
                raise ConfigError(
                    f"segment {seg.index} joint {joint}: distance_m * phi_max_rad = {distance_m:g} m * "
                    f"{phi_max:.4g} rad = {reach_m * 1e3:.3f} mm exceeds the CAN frames' int16 range "
                    f"(|joint| <= {POSITION_MAX_M * 1e3:.3f} mm at 1 um/LSB): distance_m <= "
                    f"{math.floor(POSITION_MAX_M / phi_max * 1e6 + 1e-6) / 1e3:.3f} mm or framework.phi_max_rad <= "
                    f"{math.floor(POSITION_MAX_M / distance_m * 1e4 + 1e-6) / 1e4:.4f} rad")
