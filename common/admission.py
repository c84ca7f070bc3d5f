"""Time and sequence rules that admit a message on one key: pure, no session, no service.

With ``now`` the receiver's ``time.time_ns()`` (CLOCK_REALTIME, comparable across hosts that
run NTP/PTP) and ``last_seq``/``last_stamp`` those of the last message accepted on the key
(``-1`` before the first):

- :func:`timing`: ``stamp > now + max_future_ns`` is ``future``, ``stamp < now - max_age_ns``
  is ``stale``;
- :func:`ordering`: a ``stamp`` not newer than ``last_stamp`` is ``replayed`` (same seq and
  stamp) or ``out_of_order``; a newer stamp with a ``seq`` not above ``last_seq`` is a
  restarted publisher (admitted, event ``publisher_restart``); a ``seq`` that skips values
  is, net of the ``skipped`` samples the caller dropped unseen, a gap of ``lost`` messages
  (event ``seq_gap``) up to :data:`MAX_LOST_GAP`, and beyond that a jump of the publisher's
  counter (event ``seq_jump``, nothing counted as lost).

Each rule returns a :class:`Verdict`; :class:`Admission` keeps ``last_seq``/``last_stamp`` of
one key. The caller (``services.inputs.Inbound``) applies :func:`timing`, then its own meaning
checks, then :func:`ordering`, and :meth:`Admission.commit` only what it accepts.
"""

from __future__ import annotations

from dataclasses import dataclass

#: A sequence gap up to this many messages counts them as ``lost``; a larger one is a jump.
MAX_LOST_GAP = 1000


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
    """The last accepted ``seq`` and ``stamp`` of one key, and the rules applied against them."""

    def __init__(self, max_lost_gap: int = MAX_LOST_GAP):
        self.max_lost_gap = max_lost_gap
        self.last_seq = -1
        self.last_stamp = -1

    def ordering(self, seq: int, stamp: int, skipped: int = 0) -> Verdict:
        """:func:`ordering` against this key's last accepted message (nothing is recorded)."""
        return ordering(seq, stamp, self.last_seq, self.last_stamp, skipped, self.max_lost_gap)

    def commit(self, seq: int, stamp: int) -> None:
        """Record an accepted message."""
        self.last_seq, self.last_stamp = seq, stamp
