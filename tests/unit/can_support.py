"""Test-only helpers of the CAN protocol, moved out of the product (not a test module).

The inverse of the senders' packing for assertions (:func:`unpack_command`,
:func:`unpack_feedback`, :func:`unpack_heartbeat`, on top of :func:`robot_bridge.clarke_can.frames.decode`)
and the timeout query and reset of an :class:`robot_bridge.clarke_can.e2e.E2EChecker` (:func:`timed_out`,
:func:`reset`), which no product code uses: the bridge and the simulated nodes only call
``E2EChecker.check``.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from common.errors import ValidationError
from robot_bridge.clarke_can.can_ids import MAX_JOINTS, Frame, Kind, _int
from robot_bridge.clarke_can.e2e import E2EChecker, _time
from robot_bridge.clarke_can.frames import (JOINTS_PER_FRAME, CommandFrame, FeedbackFrame, FeedbackStatus, HeartbeatFrame,
                                 NodeState, decode)

__all__ = ["unpack_command", "unpack_feedback", "unpack_heartbeat", "timed_out", "reset"]


def _decode_kind(frame: Frame, kind: Kind):
    decoded = decode(frame)
    expected = {Kind.COMMAND: CommandFrame, Kind.FEEDBACK: FeedbackFrame, Kind.HEARTBEAT: HeartbeatFrame}[kind]
    if not isinstance(decoded, expected):
        raise ValidationError(f"arbitration_id 0x{frame.arbitration_id:X} is not a {kind.name.lower()} frame")
    return decoded


def unpack_command(frames: Iterable[Frame], n: int | None = None) -> np.ndarray:
    """The joint targets [m] of one segment's command frames (a test helper).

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


# --- E2EChecker queries ------------------------------------------------------------------------

def timed_out(checker: E2EChecker, arbitration_id: int, now_s: float, timeout_s: float) -> bool:
    """True when ``checker`` accepted no frame of ``arbitration_id`` in the last ``timeout_s`` seconds.

    .. math:: t_\\mathrm{now} - t_\\mathrm{last\\,accepted} > t_\\mathrm{timeout}

    An id never accepted is timed out (silent). Rejected frames (repeated, out of
    sequence, corrupt) do not refresh the time, so a node stuck on one counter value is
    reported stale.
    """
    now_s = _time("now_s", now_s)
    timeout_s = _time("timeout_s", timeout_s)
    if not timeout_s > 0.0:
        raise ValidationError(f"timeout_s must be > 0, got {timeout_s!r}")
    last = checker._last_ok_s.get(arbitration_id)
    return last is None or now_s - last > timeout_s


def reset(checker: E2EChecker, arbitration_id: int | None = None) -> None:
    """Make ``checker`` forget the state of one id (its next frame is ``initial``), or of every id."""
    if arbitration_id is None:
        checker._last_counter.clear()
        checker._last_ok_s.clear()
    else:
        checker._last_counter.pop(arbitration_id, None)
        checker._last_ok_s.pop(arbitration_id, None)
