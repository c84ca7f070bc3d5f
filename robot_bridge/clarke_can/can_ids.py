"""CAN identifiers of the robot bridge's protocol: what a frame is addressed to.

Owns the arbitration ids (:func:`frame_id`, :func:`parse_id`, :class:`Kind`), the robot-id
handling of the extended format, the E2E data id, the kernel acceptance filters
(:func:`acceptance_filter`) and the addressing limit of a robot (:func:`check_robot_fits`).
:class:`Frame`, one CAN data frame as plain data, is :mod:`robot_bridge.can_frame`'s, re-exported
here. Pure: no python-can, no bus. CRC, alive counters and the receiver's check are
:mod:`robot_bridge.clarke_can.e2e`; fixed point, payload layouts, packing and decoding are
:mod:`robot_bridge.clarke_can.frames`. The full contract is ``docs/can-protocol.md``.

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

from common.errors import ValidationError
from common.robot import RobotConfig

from ..can_frame import (CLASSIC_MAX_LENGTH, FD_LENGTHS, _EXTENDED_ID_MAX, _STANDARD_ID_MAX, Frame,  # noqa: F401
                         _flag, _int)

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
