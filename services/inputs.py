"""A service's inputs and outputs: validated input keys, their queues, and publishers.

Inputs are looked up by exact key in the Zenoh callback and queued per key (bounded)
(:class:`SegmentInputs`); they are validated when taken from the queue, just before the service
acts on them (:class:`Inbound`: schema, then the time and sequence rules of
:mod:`common.admission`), and every sample is counted once: accepted, rejected by reason, or
dropped by reason (:class:`services.stats.Stats`). Per input kind, ``Stats.inputs`` counts the
same samples by outcome, with the ones that never arrived, inferred from sequence gaps net of
every sample that did arrive (:class:`common.admission.Admission`); for one publisher per key:
sent = received + rejected + superseded + queue_full + lost, exactly. A bad message never
reaches the service's logic and never raises out of a callback. :class:`Outbound` publishes with the quality of
service of its kind (:data:`PUBLISH_QOS`).

The ``service`` these classes take is a :class:`services.runtime.Service` or anything with its
``session``, ``stats``, ``stop``, ``max_age_ns``, ``max_future_ns``, ``reject``,
``make_realtime`` and ``log_exception_limited`` (:class:`ServiceParts`: this module does not
import the runtime, which builds on it).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Callable, Protocol

import zenoh

from common import admission, schema
from common.admission import MAX_LOST_GAP
from common.errors import SchemaError

__all__ = ["MAX_LOST_GAP", "PUBLISH_QOS", "Inbound", "Outbound", "SegmentInputs", "ServiceParts"]


class ServiceParts(Protocol):
    """What the inputs and outputs use of their service (:class:`services.runtime.Service` has it all)."""

    name: str
    session: zenoh.Session
    stats: object            # a services.stats.Stats
    stop: threading.Event
    max_age_ns: int          # oldest stamp an input accepts [ns]
    max_future_ns: int       # furthest-ahead stamp an input accepts [ns]

    def reject(self, key: str, exc: SchemaError) -> None: ...

    def make_realtime(self) -> None: ...

    def log_exception_limited(self, what: str) -> None: ...


class Inbound:
    """One validated input key: admission rules and the latest accepted message.

    ``max_age_ns`` overrides the service's ``max_age_s`` for this input (the controller keeps
    ``measured`` to a few samples); ``check(msg)`` adds the service's own meaning checks, raising
    SchemaError (the trajectory's workspace and start window). ``rejected`` counts admission
    failures only: what a service later declines to act on is an event. The rules are applied when the message is taken from its
    queue, i.e. just before the service acts on it, not when Zenoh delivered it.
    """

    def __init__(self, service: ServiceParts, key: str, kind: str, segment: int | None, joints: int | None,
                 max_age_ns: int | None = None, check: Callable[[dict], None] | None = None):
        self.service, self.key, self.kind, self.segment, self.joints = service, key, kind, segment, joints
        self.check = check
        self.max_age_ns = service.max_age_ns if max_age_ns is None else max_age_ns
        self.polled = False
        self.latest: dict | None = None
        self.latest_rx_ns = 0
        self.last_reason: str | None = None  # why the last sample was rejected (None: accepted)
        self.rejected_seq: int | None = None  # the seq of the last rejected sample (None: unreadable)
        self.admission = admission.Admission()  # the last accepted seq and stamp

    def accept(self, payload: bytes, now_ns: int | None = None, skipped: int = 0, defer: bool = False) -> dict | None:
        """Validate ``payload``; on success store it as :attr:`latest` and return it (else None, counted).

        ``skipped``: samples of this key older than this one that the caller dropped unseen
        since the last call (superseded); a sequence gap that they explain is not counted as
        ``lost``, nor one explained by the samples rejected or dropped before (:meth:`noted`).
        A rejected sample is noted at once, or with ``defer`` left to the caller
        (:attr:`rejected_seq`, then :meth:`noted`): a drain that looks at a batch newest first
        notes the rejected samples newer than the one it accepts after that one.
        """
        now = time.time_ns() if now_ns is None else now_ns
        svc = self.service
        seq = None
        try:
            msg = schema.decode(self.kind, payload, joints=self.joints)
            stamp, seq = msg["stamp"], msg["seq"]
            verdict = admission.timing(stamp, now, svc.max_future_ns, self.max_age_ns)
            if not verdict.admitted:
                raise SchemaError(verdict.reason, verdict.detail)
            if self.check is not None:
                self.check(msg)  # the service's meaning checks (SchemaError with a reason)
            verdict = self.admission.ordering(seq, stamp, skipped)
            if not verdict.admitted:
                raise SchemaError(verdict.reason, verdict.detail)
            if verdict.event is not None:
                svc.stats.count("events", f"{self.kind}_{verdict.event}")
            if verdict.lost:
                svc.stats.count_input(self.kind, "lost", "dropped", f"lost:{self.kind}", verdict.lost)
            self.admission.commit(seq, stamp, verdict.lost)
            self.latest, self.latest_rx_ns = msg, now
        except SchemaError as exc:
            self.last_reason = exc.reason
            svc.reject(self.key, exc)
            svc.stats.count_input(self.kind, "rejected")
            self.rejected_seq = seq if isinstance(seq, int) else None
            if not defer:
                self.noted(self.rejected_seq)
            return None
        self.last_reason = None
        svc.stats.count_input(self.kind, "received", "received", self.kind)
        # Polled inputs wait for their reader's tick: what is measured then is their age at use.
        svc.stats.latency(f"{self.kind}_age" if self.polled else self.kind, (now - stamp) * 1e-9)
        return msg

    def noted(self, seq: int | None = None, n: int = 1) -> None:
        """``n`` samples of this key arrived and were not accepted (``seq`` None: unknown): the
        next gap does not count them as lost; one that a gap counted already is taken back."""
        if self.admission.note(seq, n):
            self.service.stats.count_input(self.kind, "lost", "dropped", f"lost:{self.kind}", -1)

    def age_s(self, now_ns: int | None = None) -> float:
        """Seconds since the last accepted message was received (inf if none)."""
        if self.latest is None:
            return float("inf")
        return ((time.time_ns() if now_ns is None else now_ns) - self.latest_rx_ns) * 1e-9

    def stamp_age_s(self, now_ns: int | None = None) -> float:
        """Seconds since the ``stamp`` of the last accepted message (inf if none): its age at use."""
        if self.latest is None:
            return float("inf")
        return ((time.time_ns() if now_ns is None else now_ns) - self.latest["stamp"]) * 1e-9


class SegmentInputs:
    """One kind of input on several keys, each with its own bounded queue.

    Zenoh's callback looks the sample's key up *exactly* (a wildcard put such as ``clarke/R/**``,
    or any key that is not one of ours, is rejected as ``unexpected_key``) and appends the
    payload to that key's queue; a full queue drops its oldest sample (``dropped:
    queue_full:<kind>``). Validation (:meth:`Inbound.accept`) happens when a queue is drained,
    just before the service acts:

    - ``poll=True``: :meth:`poll` drains on the caller's thread (periodic services, once per tick);
    - otherwise the callback drains every queue of this input right away, under a lock
      (callbacks of several subscribers take turns; no further thread hand-off, whose wake-up
      costs milliseconds on a busy machine), and calls ``on_message(segment, msg, now_ns)`` for
      every accepted message. With ``on_zenoh_thread`` the callback runs on the Zenoh thread
      that received the sample, else on Zenoh's Python thread of that subscriber; either way
      ``on_message`` must never wait for another Zenoh message (no ``get`` from it).

    With ``latest_only`` a drain takes each queue from its newest sample back to the first it
    accepts and calls ``on_message`` once for it; older samples are ``dropped:
    superseded:<kind>`` without being looked at. ``min_interval_s`` (with ``latest_only``)
    leaves a queue untouched for that long after a delivery. A flood on one segment then costs
    a queue append per sample and one validation per interval, and the other segments'
    samples wait for one drain at most. A sample held back that way is delivered when its
    interval ends (by a timer thread of this input, started only for event inputs with an
    interval), not when the next sample happens to arrive: the last sample of a burst is
    neither late nor left uncounted.
    """

    POLL_CAPACITY = 64
    EVENT_CAPACITY = 16

    def __init__(self, service: ServiceParts, kind: str, inbounds: dict[int, Inbound], poll: bool,
                 on_message: Callable[[int, dict, int], None] | None = None, latest_only: bool = False,
                 capacity: int | None = None, min_interval_s: float = 0.0, on_zenoh_thread: bool = False):
        self.service, self.kind, self.inbounds = service, kind, inbounds
        self.on_message, self.latest_only, self.polled = on_message, latest_only, poll
        self._min_interval_ns = int(min_interval_s * 1e9)
        self._not_before = {ib.key: 0 for ib in inbounds.values()}
        self.capacity = capacity or (self.POLL_CAPACITY if poll else self.EVENT_CAPACITY)
        self._queues = {ib.key: deque() for ib in inbounds.values()}
        self._dropped_unseen = {ib.key: 0 for ib in inbounds.values()}   # dropped from a full queue (under _lock)
        self._order = [(ib.segment, ib, self._queues[ib.key]) for ib in inbounds.values()]
        self._lock = threading.Lock()        # the queues
        self._drain_lock = threading.Lock()  # one drain at a time: validation state and on_message
        self._wake = threading.Condition(self._lock)
        self._wake_at = 0  # monotonic ns of the earliest held-back queue's end of interval, 0: none
        if self._min_interval_ns and not poll:
            threading.Thread(target=self._held_back_loop, name=f"{service.name}-{kind}-held",
                             daemon=True).start()
        self.subscribers = []
        # on_zenoh_thread (event inputs of a real-time service, see Service.subscribe_segments):
        # the callback runs on the Zenoh thread that received the sample (indirect=False), with
        # no hand-off to a Python thread of its own per subscriber. Otherwise Zenoh's default.
        handler = (zenoh.handlers.Callback(self._on_sample, indirect=False) if on_zenoh_thread and not poll
                   else self._on_sample)
        for inbound in inbounds.values():
            inbound.polled = poll
            self.subscribers.append(service.session.declare_subscriber(inbound.key, handler))

    def __getitem__(self, segment: int) -> Inbound:
        return self.inbounds[segment]

    def _on_sample(self, sample) -> None:
        try:
            key = str(sample.key_expr)
            queue = self._queues.get(key)
            if queue is None:
                self.service.reject(key, SchemaError("unexpected_key", f"{self.kind} on {key!r}: not one of "
                                                                       f"this service's keys"))
                self.service.stats.count_input(self.kind, "rejected")
                return
            payload = sample.payload.to_bytes()
            self.service.make_realtime()  # once per thread; polled inputs' too: they take the GIL
            with self._lock:
                if len(queue) >= self.capacity:
                    queue.popleft()
                    self._dropped_unseen[key] += 1   # noted when the queue is drained
                    self.service.stats.count_input(self.kind, "queue_full", "dropped", f"queue_full:{self.kind}")
                queue.append(payload)
            if not self.polled and not self.service.stop.is_set():
                self._drain()
        except Exception:  # a callback must never raise into Zenoh
            self.service.log_exception_limited(f"handling {self.kind}")
            self.service.stats.count("rejected", "internal")

    def _drain(self) -> int:
        with self._drain_lock:
            count = 0
            mono = time.monotonic_ns() if self._min_interval_ns else 0
            for segment, inbound, queue in self._order:
                if not queue:   # looked at without the lock: a sample appended after this look is drained by
                    continue    # the drain its callback starts (event inputs), or by the next poll
                if mono and mono < self._not_before[inbound.key]:
                    if not self.polled:  # delivered less than min_interval ago: wait (bounded)
                        self._hold_until(self._not_before[inbound.key])
                    continue
                with self._lock:
                    if not queue:
                        continue
                    items = list(queue)
                    queue.clear()
                    dropped, self._dropped_unseen[inbound.key] = self._dropped_unseen[inbound.key], 0
                if dropped:   # older than every item of the batch
                    inbound.noted(None, dropped)
                count += len(items)
                now = time.time_ns()
                if self.latest_only:
                    newer = []   # seqs of the rejected samples newer than the one accepted
                    for i in range(len(items) - 1, -1, -1):
                        msg = self._accept(inbound, items[i], now, skipped=i, defer=True)
                        if msg is None and inbound.last_reason == "stale":
                            newer.append(inbound.rejected_seq)
                            msg = None  # everything older is staler: not looked at
                        elif msg is None:
                            newer.append(inbound.rejected_seq)
                            continue
                        if i:
                            self.service.stats.count_input(self.kind, "superseded", "dropped",
                                                           f"superseded:{self.kind}", i)
                            if msg is None:
                                inbound.noted(None, i)
                        if msg is not None:
                            if mono:
                                self._not_before[inbound.key] = mono + self._min_interval_ns
                            self._deliver(segment, msg, now)
                        break
                    for seq in reversed(newer):   # oldest first, after the accepted one
                        inbound.noted(seq)
                    continue
                for payload in items:
                    msg = self._accept(inbound, payload, now)
                    if msg is not None:
                        self._deliver(segment, msg, now)
            return count

    def _hold_until(self, mono_ns: int) -> None:
        with self._wake:
            if not self._wake_at or mono_ns < self._wake_at:
                self._wake_at = mono_ns
                self._wake.notify()

    def _held_back_loop(self) -> None:
        """Drain once the earliest held-back queue's interval has ended."""
        stop = self.service.stop
        self.service.make_realtime()
        while not stop.is_set():
            with self._wake:
                while not self._wake_at and not stop.is_set():
                    self._wake.wait(0.5)
                delay = (self._wake_at - time.monotonic_ns()) * 1e-9
                if delay > 0:
                    self._wake.wait(delay)
                    continue  # woken early by an earlier deadline, or the time is up: look again
                self._wake_at = 0
            if stop.is_set():
                return
            try:
                self._drain()
            except Exception:  # never let the timer die
                self.service.log_exception_limited(f"draining held-back {self.kind}")

    def _accept(self, inbound: Inbound, payload: bytes, now: int, skipped: int = 0,
                defer: bool = False) -> dict | None:
        try:
            return inbound.accept(payload, now, skipped, defer)
        except Exception:  # validation raises nothing but SchemaError (handled); belt and braces
            self.service.log_exception_limited(f"validating {self.kind}")
            self.service.stats.count_input(self.kind, "rejected", "rejected", "internal")
            inbound.last_reason, inbound.rejected_seq = "internal", None
            if not defer:
                inbound.noted(None)
            return None

    def _deliver(self, segment: int, msg: dict, now: int) -> None:
        if self.on_message is None:
            return
        try:
            self.on_message(segment, msg, now)
        except Exception:  # one bad step must not end the input
            self.service.log_exception_limited(f"acting on {self.kind}")
            self.service.stats.count("rejected", "internal")

    def poll(self) -> int:
        """Validate every waiting sample; calls ``on_message`` for accepted ones. Returns how many."""
        return self._drain()

    def quiesce(self, timeout: float) -> None:
        """Wait until no drain is running (the service is stopping, so no new one starts)."""
        if self._drain_lock.acquire(timeout=timeout):
            self._drain_lock.release()


class Outbound:
    """A declared publisher with its own increasing ``seq``.

    Congestion control and priority per kind (:data:`PUBLISH_QOS`, documented in
    docs/services.md): ``command``/``measured`` are the control loop's data, sent at real-time
    priority, and dropped rather than block the loop when a link is congested (a late sample is
    worth less than the next one; the receiver counts the gap as ``lost``). Express (unbatched)
    sending is off: Zenoh's batching adds no delay on an idle link, while express messages each
    take a slot of the small per-priority queue and were dropped under CPU load here.
    """

    def __init__(self, service: ServiceParts, key: str, kind: str):
        self.service, self.key, self.kind = service, key, kind
        self.seq = 0
        self.last: bytes | None = None     # the last message published (its encoded payload)
        priority, congestion, express = PUBLISH_QOS.get(kind, PUBLISH_QOS["default"])
        self.publisher = service.session.declare_publisher(key, priority=priority, congestion_control=congestion,
                                                           express=express)

    def put(self, stamp_ns: int | None = None, **fields) -> int:
        """Encode and publish one message; returns its stamp [ns]."""
        stamp = time.time_ns() if stamp_ns is None else stamp_ns
        self.last = schema.encode(self.kind, self.seq, stamp, **fields)
        self.publisher.put(self.last)
        self.seq += 1
        self.service.stats.count("published", self.kind)
        return stamp


#: (priority, congestion control, express) of each published kind.
PUBLISH_QOS = {
    "command": (zenoh.Priority.REAL_TIME, zenoh.CongestionControl.DROP, False),
    "measured": (zenoh.Priority.REAL_TIME, zenoh.CongestionControl.DROP, False),
    "desired": (zenoh.Priority.INTERACTIVE_HIGH, zenoh.CongestionControl.DROP, False),
    "goal": (zenoh.Priority.INTERACTIVE_HIGH, zenoh.CongestionControl.BLOCK, False),
    "default": (zenoh.Priority.DATA, zenoh.CongestionControl.DROP, False),
}
