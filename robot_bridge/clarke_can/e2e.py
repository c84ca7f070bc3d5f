"""End-to-end protection of the robot bridge's CAN frames, in the manner of AUTOSAR E2E profile 1.

Owns the CRC (:func:`crc8_sae_j1850`, :func:`e2e_crc`), the sender's alive counters
(:class:`AliveCounter`, :class:`AliveCounters`), the payload length rule of each kind and the
receiver-side check (:class:`E2EChecker`, :class:`E2EStatus`, :data:`ACCEPTED`). Pure: no
python-can, no bus. Ids and :class:`~robot_bridge.clarke_can.can_ids.Frame` are :mod:`robot_bridge.clarke_can.can_ids`;
payload layouts, packing and decoding are :mod:`robot_bridge.clarke_can.frames`. The full contract is
``docs/can-protocol.md``.

The E2E header of every payload (little endian)::

    byte 0        CRC-8 SAE J1850 over (data id low, data id high, bytes 1..end),
                  data id = arbitration_id & 0xFFFF
    byte 1        bits 0-3 alive counter 0..14 (15 never sent), bits 4-7 per-kind field
"""

from __future__ import annotations

import collections
import enum
import math
import numbers

from common.errors import ValidationError

from .can_ids import Frame, Kind, _int, data_id, parse_id

__all__ = [
    "E2EStatus", "ACCEPTED", "AliveCounter", "AliveCounters", "E2EChecker",
    "crc8_sae_j1850", "e2e_crc", "e2e_crc_from", "id_crc_state", "COUNTER_MODULUS",
]

#: The alive counter runs 0..14 and wraps to 0; 15 is never sent.
COUNTER_MODULUS = 15
_HEADER = 2     # CRC byte and counter byte
_FEEDBACK_LENGTH = 4
_HEARTBEAT_LENGTH = 2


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


def id_crc_state(arbitration_id: int) -> int:
    """The CRC-8 register after the two data id bytes of :func:`e2e_crc`: one constant per id.

    A sender that seals many frames on one id starts each from it (:func:`e2e_crc_from`).
    """
    did = data_id(arbitration_id)
    return _TABLE[_TABLE[0xFF ^ (did & 0xFF)] ^ (did >> 8)]


def e2e_crc_from(state: int, payload: bytes) -> int:
    """:func:`e2e_crc` of ``payload`` from its id's :func:`id_crc_state`."""
    crc, table = state, _TABLE
    for byte in payload:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def _seal(arbitration_id: int, body: bytes, extended: bool, fd: bool) -> Frame:
    """The frame whose data is the CRC of ``body`` followed by ``body``."""
    return Frame(arbitration_id, bytes((e2e_crc(arbitration_id, body),)) + body, extended, fd)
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

    Pass it as the ``counter`` of :func:`~robot_bridge.clarke_can.frames.pack_command`,
    :func:`~robot_bridge.clarke_can.frames.pack_feedback` or :func:`~robot_bridge.clarke_can.frames.pack_heartbeat`:
    each frame then draws the next value of its own id.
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
_COMMAND, _FEEDBACK, _HEARTBEAT = int(Kind.COMMAND), int(Kind.FEEDBACK), int(Kind.HEARTBEAT)


def _length_ok(kind: int, frame: Frame) -> bool:
    """The payload length rule of each kind (the E2E checker's "bad_length")."""
    size = len(frame.data)
    if kind == _FEEDBACK:
        return size == _FEEDBACK_LENGTH
    if kind == _COMMAND:
        if frame.is_fd:
            return size >= _HEADER + 2 and (size - _HEADER) % 2 == 0
        return size in (4, 6, 8)
    if kind == _HEARTBEAT:
        return size == _HEARTBEAT_LENGTH
    return size >= _HEADER  # kind 0: layout not defined yet, only the E2E header is required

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


#: Ids whose kind and CRC start state an :class:`E2EChecker` keeps (all of one robot's fit many times).
_ID_CACHE = 4096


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

    The time of every accepted frame is recorded per id (rejected frames do not refresh it);
    the unit tests' ``timed_out`` (``tests/unit/can_support.py``) reads it to tell an id silent
    or stale. The key is the arbitration id alone: one bus uses one id format.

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
        self._ids: dict[tuple[int, bool], tuple[int, int]] = {}   # (id, extended) -> (kind, CRC start state)
        self.counts: collections.Counter = collections.Counter()

    def check(self, frame: Frame, now_s: float) -> E2EStatus:
        """Classify a received frame and update the state of its id.

        Parameters
        ----------
        frame : Frame
            A frame of the protocol.
        now_s : float
            Its receive time [s] (any monotonic clock).

        Raises
        ------
        ValidationError
            ``frame`` is not a :class:`Frame`, its id is not one of the protocol, or
            ``now_s`` is not finite. (Kind 0 frames are checked like the others, with any
            length >= 2; :func:`robot_bridge.clarke_can.frames.decode` still rejects them.)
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
        ident = frame.arbitration_id
        known = self._ids.get((ident, frame.is_extended_id))
        if known is None:   # an id's kind and CRC start state are worked out once (issue 12)
            if len(self._ids) >= _ID_CACHE:
                self._ids.clear()
            kind = parse_id(ident, frame.is_extended_id)[0]
            known = self._ids[(ident, frame.is_extended_id)] = (kind, id_crc_state(ident))
        kind, state = known
        if not _length_ok(kind, frame):
            return E2EStatus.BAD_LENGTH
        data = frame.data
        if data[0] != e2e_crc_from(state, data[1:]):
            return E2EStatus.CRC
        counter = data[1] & 0xF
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


def _time(name: str, value) -> float:
    if type(value) is float and math.isfinite(value):   # the common case, without the ABC check
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValidationError(f"{name} must be a finite number of seconds, got {value!r:.80}")
    return float(value)
