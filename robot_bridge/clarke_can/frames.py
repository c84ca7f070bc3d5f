"""Payloads of the robot bridge's CAN frames: fixed point, layouts, packing and decoding.

Owns the int16 fixed point (:func:`raw_from_position_m`), the layout of each kind, packing
(``pack_*``), :func:`decode` and :func:`check_robot_fits_protocol`. Pure: ``robot_bridge.bus``
is the only module that puts frames on a wire. Ids and :class:`~robot_bridge.clarke_can.can_ids.Frame`:
:mod:`robot_bridge.clarke_can.can_ids`; CRC, alive counters, sequence check: :mod:`robot_bridge.clarke_can.e2e`.
The full contract, with tables, is ``docs/can-protocol.md``.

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

import enum
import math
import struct
from dataclasses import dataclass

import numpy as np

from common.errors import ConfigError, ValidationError
from common.robot import RobotConfig
from common.validate import finite_array

from .can_ids import (FD_LENGTHS, MAX_JOINTS, Frame, Kind, _check_address, _flag, _int, check_robot_fits,
                      frame_id, parse_id)
from .e2e import (_COMMAND, _FEEDBACK, _HEADER, COUNTER_MODULUS, AliveCounter, AliveCounters, _check_counter,
                  _counter_value, _length_ok, _seal, e2e_crc, e2e_crc_from, id_crc_state)

__all__ = [
    "FeedbackStatus", "NodeState", "CommandFrame", "FeedbackFrame", "HeartbeatFrame",
    "raw_from_position_m", "position_m_from_raw", "command_frame_count", "command_lengths", "fd_length",
    "pack_command", "CommandPacker", "accepted_feedback_position_m", "pack_feedback", "pack_heartbeat", "decode",
    "check_robot_fits_protocol",
    "LSB_M", "RAW_MIN", "RAW_MAX", "POSITION_MIN_M", "POSITION_MAX_M", "JOINTS_PER_FRAME",
]

#: Joint targets per classic command frame (2 + 2 * 3 = 8 bytes).
JOINTS_PER_FRAME = 3
#: Fixed point: metres per LSB of an int16 joint value.
LSB_M = 1e-6
RAW_MIN, RAW_MAX = -32768, 32767
POSITION_MIN_M, POSITION_MAX_M = RAW_MIN * LSB_M, RAW_MAX * LSB_M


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

def pack_command(segment: int, targets_m, counter, fd: bool = False,
                 robot_id: int | None = None) -> tuple[list[Frame], np.ndarray]:
    """The command frames of one segment.

    Classic CAN: frame k (id index k) carries the targets of joints 3k, 3k+1, 3k+2 (the last
    frame fewer), :math:`\\lceil n/3 \\rceil` frames of DLC :math:`2 + 2 m_k`. CAN FD: one frame
    (index 0) with all n targets, zero-padded to the next FD length. (Over 60 lines mostly by
    this docstring: the counter argument takes four forms, each documented here.)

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


class CommandPacker:
    """The command frames of one segment, packed every sample by a sender that owns its counters.

    ``pack(targets_m, counters)`` returns the frames of ``pack_command(segment, targets_m,
    counters, fd, robot_id)`` with an :class:`AliveCounters`, byte for byte (unit-tested against
    it), and whether any target saturated. What does not change between calls is computed once:
    the ids, the payload layout of each frame (a ``struct`` format with its zero padding) and
    each id's CRC start state (:func:`~robot_bridge.clarke_can.e2e.id_crc_state`); a call is plain int
    work, about a sixth of :func:`pack_command`'s (issue 12). Targets are checked as there:
    ``n`` values, each finite (else ValidationError, and no counter is drawn).
    """

    def __init__(self, segment: int, n: int, fd: bool = False, robot_id: int | None = None):
        self.where = _check_address(segment, robot_id)
        self.n = n = _int("n", n, 1, MAX_JOINTS)
        self.fd = _flag("fd", fd)
        self.extended = robot_id is not None
        self.layout = []   # per frame: (id, CRC start state, first joint, joints, body format)
        for k, length in enumerate(command_lengths(n, fd)):
            ident = frame_id(Kind.COMMAND, segment, k, robot_id)
            first = 0 if fd else JOINTS_PER_FRAME * k
            count = n if fd else min(JOINTS_PER_FRAME, n - first)
            body = struct.Struct(f"<B{count}h{length - _HEADER - 2 * count}x")
            self.layout.append((ident, id_crc_state(ident), first, count, body))

    def pack(self, targets_m, counters: AliveCounters) -> tuple[list[Frame], bool]:
        """The frame set for ``targets_m`` (n joint targets [m]) and whether any saturated."""
        if len(targets_m) != self.n:
            raise ValidationError(f"{self.where}targets_m must have {self.n} entries, got {len(targets_m)}")
        raw, saturated = [], False
        for i, x in enumerate(targets_m):
            x = float(x)
            if not math.isfinite(x):
                raise ValidationError(f"{self.where}targets_m[{i}] must be finite, got {x}")
            q = round(min(max(x, -1.0), 1.0) * 1e6)   # as raw_from_position_m: half to even, then saturate
            if q < RAW_MIN or q > RAW_MAX:
                q, saturated = (RAW_MIN if q < RAW_MIN else RAW_MAX), True
            raw.append(q)
        frames = []
        for ident, state, first, count, body in self.layout:
            data = body.pack(counters.next(ident), *raw[first:first + count])
            frames.append(Frame(ident, bytes((e2e_crc_from(state, data),)) + data, self.extended, self.fd))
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
def _where(kind: int, segment: int, index: int) -> str:
    label = "frame" if kind == Kind.COMMAND else "joint"
    return f"{Kind(kind).name.lower()} segment {segment} {label} {index}: "


def _verified(frame) -> tuple[int, int, int, int | None, int, int]:
    """``(kind, segment, index, robot_id, counter, high nibble)`` of a frame with a valid CRC and length."""
    if not isinstance(frame, Frame):
        raise ValidationError(f"frame must be a Frame, got {type(frame).__name__}")
    kind, segment, index, robot_id = parse_id(frame.arbitration_id, frame.is_extended_id)
    if kind == _ESTOP:
        raise ValidationError(f"arbitration_id 0x{frame.arbitration_id:X}: kind 0 (emergency stop) is reserved")
    data = frame.data
    if not _length_ok(kind, frame):
        raise ValidationError(f"{_where(kind, segment, index)}payload length {len(data)} is not valid for this kind"
                              f"{' (CAN FD)' if frame.is_fd else ''}")
    expected = e2e_crc(frame.arbitration_id, data[1:])
    if data[0] != expected:
        raise ValidationError(f"{_where(kind, segment, index)}CRC mismatch: got 0x{data[0]:02X}, "
                              f"expected 0x{expected:02X}")
    counter = data[1] & 0xF
    if counter >= COUNTER_MODULUS:
        raise ValidationError(f"{_where(kind, segment, index)}alive counter must be in 0..14, got {counter}")
    return kind, segment, index, robot_id, counter, data[1] >> 4


def accepted_feedback_position_m(frame: Frame) -> float:
    """The position [m] of a feedback frame that :class:`~robot_bridge.clarke_can.e2e.E2EChecker` accepted.

    The checker has verified what :func:`decode` verifies of a feedback frame (its length, CRC
    and counter); the value is read directly, without decoding the whole frame again.
    """
    return int.from_bytes(frame.data[_HEADER:_HEADER + 2], "little", signed=True) * LSB_M


_ESTOP = int(Kind.ESTOP)
_NODE_STATES = len(NodeState)


def decode(frame: Frame) -> CommandFrame | FeedbackFrame | HeartbeatFrame:
    """Decode any frame of the protocol, after checking its id, length and CRC.

    Sequence checks (counters, timeouts) are :class:`~robot_bridge.clarke_can.e2e.E2EChecker`'s job, not
    this function's.

    Raises
    ------
    ValidationError
        Unknown or reserved id, wrong length, CRC mismatch, counter 15, a non-zero reserved
        field, an unknown node state, a joint index beyond 15. Never any other exception.
    """
    kind, segment, index, robot_id, counter, nibble = _verified(frame)
    data = frame.data
    if kind == _FEEDBACK:   # the most frequent frame: plain ints, no array
        raw = int.from_bytes(data[_HEADER:_HEADER + 2], "little", signed=True)
        return FeedbackFrame(segment, index, raw * LSB_M, FeedbackStatus(nibble), counter, robot_id)
    if kind == _COMMAND:
        values = np.frombuffer(data, dtype="<i2", offset=_HEADER) if len(data) > _HEADER else ()
        if nibble != 0:
            raise ValidationError(f"{_where(kind, segment, index)}bits 4..7 of byte 1 must be 0, got {nibble}")
        if frame.is_fd and index != 0:
            raise ValidationError(f"{_where(kind, segment, index)}a CAN FD command must have frame index 0, "
                                  f"got {index}")
        first = JOINTS_PER_FRAME * index
        if first + len(values) > MAX_JOINTS and not frame.is_fd:
            raise ValidationError(f"{_where(kind, segment, index)}joints {first}..{first + len(values) - 1} "
                                  f"exceed joint index 15")
        targets = tuple(float(x) for x in position_m_from_raw(values))
        return CommandFrame(segment, index, first, targets, counter, robot_id, frame.is_fd)
    if nibble >= _NODE_STATES:
        raise ValidationError(f"{_where(kind, segment, index)}node state must be in 0..{_NODE_STATES - 1}, got {nibble}")
    return HeartbeatFrame(segment, index, NodeState(nibble), counter, robot_id)

def check_robot_fits_protocol(robot: RobotConfig) -> None:
    """Raise :class:`~common.errors.ConfigError` unless the frames can carry ``robot`` over its whole workspace.

    Two limits of the protocol, checked before a bridge, simulated bus or DBC is made:

    - the ids address at most :data:`MAX_SEGMENTS` segments of at most :data:`MAX_JOINTS`
      joints (:func:`~robot_bridge.clarke_can.can_ids.check_robot_fits`);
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
