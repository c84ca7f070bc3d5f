r"""Time and sequence rules that admit a message on one key: pure, no session, no service.

With ``now`` the receiver's ``time.time_ns()`` (CLOCK_REALTIME, comparable across hosts that
run NTP/PTP) and ``last_seq``/``last_stamp`` those of the last message accepted on the key
(``-1`` before the first):

- :func:`timing`: ``stamp > now + max_future_ns`` is ``future``, ``stamp < now - max_age_ns``
  is ``stale``;
- :func:`ordering`: a ``stamp`` not newer than ``last_stamp`` is ``replayed`` (same seq and
  stamp) or ``out_of_order``; a newer stamp with a ``seq`` not above ``last_seq`` is a
  restarted publisher (admitted, event ``publisher_restart``); a ``seq`` that skips values
  is, net of the ``skipped`` samples that arrived but were not accepted, a gap of ``lost``
  messages (event ``seq_gap``) up to :data:`MAX_LOST_GAP`, and beyond that a jump of the
  publisher's counter (event ``seq_jump``, nothing counted as lost).

Each rule returns a :class:`Verdict`; :class:`Admission` keeps ``last_seq``/``last_stamp`` of
one key. The caller (``services.inputs.Inbound``) applies :func:`timing`, then its own meaning
checks, then :func:`ordering`, and :meth:`Admission.commit` only what it accepts.

``lost`` is inferred, and must never count a sample that arrived (issue 26: the fuzz test
counted 2,676 samples both as rejected or superseded and as lost). So :class:`Admission` is
told of every sample of its key that arrived and was not accepted (:meth:`Admission.note`:
rejected, dropped from a full queue, superseded), and a gap between two accepted samples
``a < b`` counts as lost only the seqs in ``(a, b)`` that nothing arrived for:

.. math::

    \mathrm{lost}(a, b) = \max\bigl(0,\ (b - a - 1) - |\{s \in A : a < s < b\}| - u\bigr)

with :math:`A` the seqs of the samples seen but not accepted since ``a`` (``ahead``) and
:math:`u` the number of them whose seq is unknown (undecodable, or never decoded: dropped or
superseded), which are taken to be of the gap. A sample that arrives after its gap was counted
(reordered on the way: its seq lies in a remembered gap, :data:`MAX_GAPS` of them) takes one
back from ``lost`` (:meth:`Admission.note` returns 1). A duplicate of an accepted sample is
counted rejected and changes nothing here. With one publisher per key whose every message
takes the next seq, this makes, per input and exactly:

    sent = received + rejected + superseded + queue_full + lost

Several publishers on one key (two counters interleaved) have no such identity: their
changes of counter are the events ``publisher_restart`` and ``seq_jump``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

#: A sequence gap up to this many messages counts them as ``lost``; a larger one is a jump.
MAX_LOST_GAP = 1000
#: How many recent gaps counted as lost are remembered, so that a late arrival is taken back.
MAX_GAPS = 16
#: At most this many seqs above the last accepted one are remembered as seen (more: unknown).
MAX_AHEAD = 4096


@dataclass(frozen=True)
class Verdict:
    """What a rule says of one message.

    ``reason`` is None when the message is admitted, else the rejection reason (``future``,
    ``stale``, ``replayed``, ``out_of_order``) with ``detail`` saying why. An admitted message may
    carry an ``event`` (``publisher_restart``, ``seq_gap``, ``seq_jump``) and ``lost``, the number
    of messages missing before it.
    """

    reason: str | None = None
    detail: str = ""
    event: str | None = None
    lost: int = 0

    @property
    def admitted(self) -> bool:
        """Whether the message passed every rule."""
        return self.reason is None


ADMITTED = Verdict()


def timing(stamp: int, now_ns: int, max_future_ns: int, max_age_ns: int) -> Verdict:
    """``future`` or ``stale`` when ``stamp`` lies outside ``[now - max_age, now + max_future]``."""
    if stamp > now_ns + max_future_ns:
        return Verdict("future", f"stamp {stamp} is {(stamp - now_ns) / 1e6:.1f} ms in the future")
    if stamp < now_ns - max_age_ns:
        return Verdict("stale", f"stamp {stamp} is {(now_ns - stamp) / 1e6:.1f} ms old")
    return ADMITTED


def ordering(seq: int, stamp: int, last_seq: int, last_stamp: int, skipped: int = 0,
             max_lost_gap: int = MAX_LOST_GAP) -> Verdict:
    """The sequence rules against the last accepted ``(last_seq, last_stamp)`` (``-1``: none yet)."""
    if stamp <= last_stamp:
        reason = "replayed" if (seq == last_seq and stamp == last_stamp) else "out_of_order"
        return Verdict(reason, f"seq {seq} stamp {stamp} is not newer than the last accepted "
                               f"(seq {last_seq}, stamp {last_stamp})")
    if seq <= last_seq:
        return Verdict(event="publisher_restart")
    if last_seq >= 0 and seq > last_seq + 1 + skipped:
        gap = seq - last_seq - 1 - skipped
        if gap <= max_lost_gap:  # lost on the way (congestion, a dropped sample)
            return Verdict(event="seq_gap", lost=gap)
        return Verdict(event="seq_jump")  # no plausible loss: a jump of the publisher's counter
    return ADMITTED


class Admission:
    """The last accepted ``seq`` and ``stamp`` of one key, what arrived since, and the rules.

    ``ahead``: seqs above ``last_seq`` of samples that arrived and were not accepted; ``unknown``:
    how many such samples since the last accepted one had no readable seq; ``gaps``: the recent
    gaps counted as lost, ``[first, last, still_lost, taken_back]`` (seqs, inclusive).
    """

    def __init__(self, max_lost_gap: int = MAX_LOST_GAP):
        self.max_lost_gap = max_lost_gap
        self.last_seq = -1
        self.last_stamp = -1
        self.ahead: set[int] = set()
        self.unknown = 0
        self.gaps: deque[list] = deque(maxlen=MAX_GAPS)

    def seen_in_gap(self, seq: int) -> int:
        """Samples that arrived unaccepted since the last accepted one and lie before ``seq``."""
        return self.unknown + sum(1 for s in self.ahead if s < seq)

    def ordering(self, seq: int, stamp: int, skipped: int = 0) -> Verdict:
        """:func:`ordering` against this key's last accepted message, net of what arrived since
        (:meth:`note`) and of ``skipped`` further samples older than this one (nothing is recorded)."""
        if self.last_seq >= 0 and seq > self.last_seq + 1:
            skipped += self.seen_in_gap(seq)
        return ordering(seq, stamp, self.last_seq, self.last_stamp, skipped, self.max_lost_gap)

    def note(self, seq: int | None = None, n: int = 1) -> int:
        """``n`` samples of this key arrived and were not accepted; ``seq`` None: not known.

        Returns how many samples this takes back from ``lost``: 1 when ``seq`` lies in a
        remembered gap that still counts it (it was late, not lost), else 0.
        """
        if seq is None or n != 1:
            self.unknown += n
            return 0
        if seq > self.last_seq:
            if len(self.ahead) < MAX_AHEAD:
                self.ahead.add(seq)
            else:
                self.unknown += 1
            return 0
        for gap in reversed(self.gaps):
            if gap[0] <= seq <= gap[1]:
                if gap[2] > 0 and seq not in gap[3]:
                    gap[2] -= 1
                    gap[3].add(seq)
                    return 1
                return 0
        return 0   # a duplicate or replay of what was accepted, or older than every remembered gap

    def commit(self, seq: int, stamp: int, lost: int = 0) -> None:
        """Record an accepted message (``lost``: what its verdict counted as lost before it)."""
        if lost > 0:   # the seqs of the gap that did arrive cannot be taken back
            self.gaps.append([self.last_seq + 1, seq - 1, lost, {s for s in self.ahead if s < seq}])
        elif seq <= self.last_seq:   # a restart: the remembered gaps are of the old counter
            self.gaps.clear()
        self.last_seq, self.last_stamp = seq, stamp
        self.unknown = 0
        if self.ahead:   # what arrived ahead of this one belongs to the next gap
            self.ahead = {s for s in self.ahead if seq < s <= seq + self.max_lost_gap + 1}
