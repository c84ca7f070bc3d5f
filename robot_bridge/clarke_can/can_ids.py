"""CAN identifiers of the robot bridge's protocol: what a frame is addressed to, and the frame value.

Owns the arbitration ids (:func:`frame_id`, :func:`parse_id`, :class:`Kind`), the robot-id
handling of the extended format, the E2E data id, the kernel acceptance filters
(:func:`acceptance_filter`), the addressing limit of a robot (:func:`check_robot_fits`) and
:class:`Frame`, one CAN data frame as plain data. Pure: no python-can, no bus. CRC, alive
counters and the receiver's check are :mod:`robot_bridge.clarke_can.e2e`; fixed point, payload layouts,
packing and decoding are :mod:`robot_bridge.clarke_can.frames`. The full contract is ``docs/can-protocol.md``.

Frame identifiers (lower id = higher priority, so commands win arbitration over feedback)::

    standard 11 bit:  id = (kind << 8) | (segment << 4) | index
    extended 29 bit:  id = (robot_id << 16) | (kind << 8) | (segment << 4) | index

    kind 0 emergency stop (reserved), 1 command, 2 feedback, 3 heartbeat
    segment 0..15, index 0..15 (joint for feedback/heartbeat, frame number for commands),
    robot_id 0..255

Every function raises :class:`common.errors.ValidationError` and nothing else on malformed input.
"""

from __future__ import annotations

import enum
import numbers
from dataclasses import dataclass

import numpy as np

from common.errors import ValidationError
from common.robot import RobotConfig

__all__ = [
    "Kind", "Frame", "frame_id", "parse_id", "data_id", "acceptance_filter", "check_robot_fits",
    "MAX_SEGMENTS", "MAX_JOINTS", "MAX_ROBOT_ID", "FD_LENGTHS", "CLASSIC_MAX_LENGTH",
]


class Kind(enum.IntEnum):
    """The message kind, bits 8..10 of a standard id; lower is higher priority."""

    ESTOP = 0       # reserved for a future emergency stop: highest priority
    COMMAND = 1
    FEEDBACK = 2
    HEARTBEAT = 3


_KINDS = len(Kind)

#: Segments addressable in an id (4 bits).
MAX_SEGMENTS = 16
#: Joints addressable per segment: the 4-bit index of feedback and heartbeat frames.
MAX_JOINTS = 16
#: Largest robot id of the extended (29-bit) format.
MAX_ROBOT_ID = 255
#: Payload lengths a CAN FD frame can have (DLC 0..15).
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
CLASSIC_MAX_LENGTH = 8
_STANDARD_ID_MAX = 0x7FF
_EXTENDED_ID_MAX = 0x1FFFFFFF


def _int(name: str, value, low: int, high: int, where: str = "") -> int:
    """``value`` as int after checking it is an integer (not a bool) in low..high."""
    if type(value) is int:   # the common case, without the slower ABC check below
        if low <= value <= high:
            return value
    elif isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValidationError(f"{where}{name} must be an integer in {low}..{high}, got {value!r:.80}")
    if not low <= value <= high:
        raise ValidationError(f"{where}{name} must be in {low}..{high}, got {value!r}")
    return int(value)


def _flag(name: str, value) -> bool:
    if value is True or value is False:
        return value
    if not isinstance(value, np.bool_):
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
        data = self.data
        if type(data) is not bytes:
            if not isinstance(data, (bytes, bytearray, memoryview)):
                raise ValidationError(f"data must be bytes, got {type(data).__name__}")
            data = bytes(data)
        if fd and len(data) not in FD_LENGTHS:
            raise ValidationError(f"a CAN FD payload must have one of the lengths {FD_LENGTHS}, got {len(data)}")
        if not fd and len(data) > CLASSIC_MAX_LENGTH:
            raise ValidationError(f"a classic CAN payload has at most 8 bytes, got {len(data)}")
        for name, value in (("arbitration_id", ident), ("data", data), ("is_extended_id", extended),
                            ("is_fd", fd)):
            if getattr(self, name) is not value:   # normalised (an int subclass, a bytearray, np.bool_)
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
    if kind >= _KINDS:
        raise ValidationError(f"arbitration_id 0x{ident:X}: kind must be in 0..{_KINDS - 1}, got {kind}")
    robot_id = None
    if extended:
        robot_id = ident >> 16
        if robot_id > MAX_ROBOT_ID:
            raise ValidationError(f"arbitration_id 0x{ident:X}: robot_id must be in 0..{MAX_ROBOT_ID}, got {robot_id}")
    return kind, (ident >> 4) & 0xF, ident & 0xF, robot_id


def data_id(arbitration_id: int) -> int:
    """The 16-bit E2E data id of a frame: ``arbitration_id & 0xFFFF`` (the robot id is not part of it)."""
    return int(arbitration_id) & 0xFFFF

def _check_address(segment, robot_id, where_joint: int | None = None) -> str:
    segment = _int("segment", segment, 0, MAX_SEGMENTS - 1)
    if robot_id is not None:
        _int("robot_id", robot_id, 0, MAX_ROBOT_ID, f"segment {segment}: ")
    return f"segment {segment}: " if where_joint is None else f"segment {segment} joint {where_joint}: "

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
