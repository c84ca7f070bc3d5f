"""What every service shares: the Zenoh session, liveliness, stats, validated inputs, shutdown.

A service is a thin shell (see ``services/<name>.py``): it builds a :class:`Service`, declares
its inputs (:meth:`Service.subscribe`) and outputs (:meth:`Service.publisher`), and runs its loop
until :attr:`Service.stop` is set by SIGINT or SIGTERM. Closing undeclares everything in reverse
order and then closes the session, so a process never hangs at exit.

Inputs are looked up by exact key in the Zenoh callback and queued per key (bounded); they are
validated when taken from the queue, just before the service acts on them (schema, then time
rules), and every sample is counted once: accepted, rejected by reason, or dropped by reason
(:class:`Stats`). A bad message never reaches the service's logic and never raises out of a
callback. Time rules, with ``now`` = ``time.time_ns()`` (CLOCK_REALTIME, comparable across hosts
that run NTP/PTP):

- ``stamp > now + max_future_s``: rejected, ``future``;
- ``stamp < now - max_age_s``: rejected, ``stale``;
- ``stamp`` not newer than the last accepted one on that key: rejected, ``replayed`` (same seq
  and stamp) or ``out_of_order``;
- a newer stamp with a smaller ``seq`` is a restarted publisher: accepted and counted.
"""

from __future__ import annotations

import gc
import json
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections import deque
from typing import Any, Callable

import msgpack
import numpy as np
import zenoh

from common import keys, schema
from common.config import Settings
from common.errors import ConfigError, SchemaError
from common.robot import RobotConfig
from common.security import role_of

log = logging.getLogger("clarke.service")


def zenoh_config(settings: Settings, role: str = "viewer", robot: str = "*") -> zenoh.Config:
    """A Zenoh config from the settings: optional JSON5 file, then mode and endpoints, multicast off.

    With ``security = "on"`` the profile of :func:`common.security.session_security` for
    ``role`` goes on top (client mode, credentials, TLS; a router's users and access control
    for ``robot``).
    """
    from common.security import session_security

    if settings.zenoh_config:
        try:
            conf = zenoh.Config.from_file(settings.zenoh_config)
        except Exception as exc:  # zenoh raises ZError with the parser's message
            raise ConfigError(f"cannot load Zenoh config {settings.zenoh_config}: {exc}") from None
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", f'"{settings.zenoh_mode}"')
    conf.insert_json5("connect/endpoints", _json_list(settings.zenoh_connect))
    # A client listens on nothing: everything it exchanges passes its router.
    conf.insert_json5("listen/endpoints", _json_list(() if settings.zenoh_mode == "client" else settings.zenoh_listen))
    conf.insert_json5("scouting/multicast/enabled", "true" if settings.zenoh_multicast_scouting else "false")
    extra = session_security(settings, role, robot)
    if extra:
        # A client waits this long for its router at start-up, then fails (a refused password
        # too); once connected it reconnects by itself.
        extra.setdefault("connect/timeout_ms", {"router": -1, "peer": -1, "client": 5000})
    for path, value in extra.items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def _json_list(items) -> str:
    return "[" + ",".join(f'"{x}"' for x in items) + "]"


def instance_prefix(pid: int | None = None) -> str:
    """``<hostname>-<pid>-``: the start of the instance ids of a process's services."""
    host = "".join(c if c.isalnum() or c in "-_." else "_" for c in socket.gethostname())
    return f"{host}-{os.getpid() if pid is None else pid}-"


def open_session(settings: Settings, role: str = "viewer", robot: str = "*") -> zenoh.Session:
    """Open the session of ``settings`` (as ``role`` under the security profile); a failure is a one-line ConfigError.

    The error names the endpoint, the setting and the holder of a busy port.
    """
    from .session_errors import describe_open_error, without_locations

    zenoh.init_log_from_env_or("error")
    try:
        conf = zenoh_config(settings, role, robot)
    except ConfigError as exc:
        raise ConfigError(without_locations(str(exc))) from None
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise ConfigError(describe_open_error(settings, str(exc))) from None


class Stats:
    """Thread-safe counters of one service instance, published periodically.

    Tables: ``received`` (accepted messages by kind), ``published``, ``rejected`` (by reason),
    ``dropped`` (valid or not, never looked at: ``queue_full:<kind>``, or inferred from sequence
    gaps ``lost:<kind>``), ``events``. Every sample a service's subscriber gets is counted exactly
    once in ``received``, ``rejected`` or ``dropped`` (``lost`` counts samples that never arrived).
    """

    def __init__(self):
        self._lock = threading.Lock()
        self.received: dict[str, int] = {}
        self.published: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self.dropped: dict[str, int] = {}
        self.events: dict[str, int] = {}
        self._latency: dict[str, deque] = {}
        self.status = "starting"
        self.detail: dict[str, Any] = {}

    def count(self, table: str, name: str, n: int = 1) -> None:
        with self._lock:
            d = getattr(self, table)
            d[name] = d.get(name, 0) + n

    def latency(self, kind: str, seconds: float) -> None:
        with self._lock:
            self._latency.setdefault(kind, deque(maxlen=2000)).append(seconds)

    def snapshot(self) -> dict:
        with self._lock:
            lat = {}
            for kind, values in self._latency.items():
                if values:
                    arr = np.fromiter(values, float) * 1e6
                    lat[kind] = {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99)),
                                 "max": float(arr.max()), "count": int(arr.size)}
            return {"received": dict(self.received), "published": dict(self.published),
                    "rejected": dict(self.rejected), "dropped": dict(self.dropped), "events": dict(self.events),
                    "latency_us": lat, "status": self.status, "detail": dict(self.detail)}


#: A sequence gap up to this many messages counts them as ``lost``; a larger one is a jump.
MAX_LOST_GAP = 1000


class Inbound:
    """One validated input key: admission rules and the latest accepted message.

    ``max_age_ns`` overrides the service's ``max_age_s`` for this input (the controller keeps
    ``measured`` to a few samples); ``check(msg)`` adds the service's own meaning checks, raising
    SchemaError (the trajectory's workspace and start window). ``rejected`` counts admission
    failures only: what a service later declines to act on is an event. The rules are applied when the message is taken from its
    queue, i.e. just before the service acts on it, not when Zenoh delivered it.
    """

    def __init__(self, service: "Service", key: str, kind: str, segment: int | None, joints: int | None,
                 max_age_ns: int | None = None, check: Callable[[dict], None] | None = None):
        self.service, self.key, self.kind, self.segment, self.joints = service, key, kind, segment, joints
        self.check = check
        self.max_age_ns = service.max_age_ns if max_age_ns is None else max_age_ns
        self.polled = False
        self.latest: dict | None = None
        self.latest_rx_ns = 0
        self.last_reason: str | None = None  # why the last sample was rejected (None: accepted)
        self._last_seq = -1
        self._last_stamp = -1

    def accept(self, payload: bytes, now_ns: int | None = None, skipped: int = 0) -> dict | None:
        """Validate ``payload``; on success store it as :attr:`latest` and return it (else None, counted).

        ``skipped``: samples of this key the caller dropped unseen since the last call; a
        sequence gap that they explain is not counted as ``lost``.
        """
        now = time.time_ns() if now_ns is None else now_ns
        svc = self.service
        try:
            msg = schema.decode(self.kind, payload, joints=self.joints)
            stamp, seq = msg["stamp"], msg["seq"]
            if stamp > now + svc.max_future_ns:
                raise SchemaError("future", f"stamp {stamp} is {(stamp - now) / 1e6:.1f} ms in the future")
            if stamp < now - self.max_age_ns:
                raise SchemaError("stale", f"stamp {stamp} is {(now - stamp) / 1e6:.1f} ms old")
            if self.check is not None:
                self.check(msg)  # the service's meaning checks (SchemaError with a reason)
            if stamp <= self._last_stamp:
                reason = "replayed" if (seq == self._last_seq and stamp == self._last_stamp) else "out_of_order"
                raise SchemaError(reason, f"seq {seq} stamp {stamp} is not newer than the last accepted "
                                          f"(seq {self._last_seq}, stamp {self._last_stamp})")
            if seq <= self._last_seq:
                svc.stats.count("events", f"{self.kind}_publisher_restart")
            elif self._last_seq >= 0 and seq > self._last_seq + 1 + skipped:
                gap = seq - self._last_seq - 1 - skipped
                if gap <= MAX_LOST_GAP:  # lost on the way (congestion, a dropped sample)
                    svc.stats.count("events", f"{self.kind}_seq_gap")
                    svc.stats.count("dropped", f"lost:{self.kind}", gap)
                else:                    # no plausible loss: a jump of the publisher's counter
                    svc.stats.count("events", f"{self.kind}_seq_jump")
            self._last_seq, self._last_stamp = seq, stamp
            self.latest, self.latest_rx_ns = msg, now
        except SchemaError as exc:
            self.last_reason = exc.reason
            svc.reject(self.key, exc)
            return None
        self.last_reason = None
        svc.stats.count("received", self.kind)
        # Polled inputs wait for their reader's tick: what is measured then is their age at use.
        svc.stats.latency(f"{self.kind}_age" if self.polled else self.kind, (now - stamp) * 1e-9)
        return msg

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
    - otherwise the callback drains every queue of this input right away, on its own thread,
      under a lock (callbacks of several links take turns; no thread hand-off, whose wake-up
      costs milliseconds on a busy machine), and calls ``on_message(segment, msg, now_ns)`` for
      every accepted message.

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

    def __init__(self, service: "Service", kind: str, inbounds: dict[int, Inbound], poll: bool,
                 on_message: Callable[[int, dict, int], None] | None = None, latest_only: bool = False,
                 capacity: int | None = None, min_interval_s: float = 0.0):
        self.service, self.kind, self.inbounds = service, kind, inbounds
        self.on_message, self.latest_only, self.polled = on_message, latest_only, poll
        self._min_interval_ns = int(min_interval_s * 1e9)
        self._not_before = {ib.key: 0 for ib in inbounds.values()}
        self.capacity = capacity or (self.POLL_CAPACITY if poll else self.EVENT_CAPACITY)
        self._queues = {ib.key: deque() for ib in inbounds.values()}
        self._order = [(ib.segment, ib, self._queues[ib.key]) for ib in inbounds.values()]
        self._lock = threading.Lock()        # the queues
        self._drain_lock = threading.Lock()  # one drain at a time: validation state and on_message
        self._wake = threading.Condition(self._lock)
        self._wake_at = 0  # monotonic ns of the earliest held-back queue's end of interval, 0: none
        if self._min_interval_ns and not poll:
            threading.Thread(target=self._held_back_loop, name=f"{service.name}-{kind}-held",
                             daemon=True).start()
        self.subscribers = []
        for inbound in inbounds.values():
            inbound.polled = poll
            self.subscribers.append(service.session.declare_subscriber(inbound.key, self._on_sample))

    def __getitem__(self, segment: int) -> Inbound:
        return self.inbounds[segment]

    def _on_sample(self, sample) -> None:
        try:
            key = str(sample.key_expr)
            queue = self._queues.get(key)
            if queue is None:
                self.service.reject(key, SchemaError("unexpected_key", f"{self.kind} on {key!r}: not one of "
                                                                       f"this service's keys"))
                return
            payload = sample.payload.to_bytes()
            with self._lock:
                if len(queue) >= self.capacity:
                    queue.popleft()
                    self.service.stats.count("dropped", f"queue_full:{self.kind}")
                queue.append(payload)
            if not self.polled and not self.service.stop.is_set():
                self.service.make_realtime()  # once per callback thread
                self._drain()
        except Exception:  # a callback must never raise into Zenoh
            self.service.log_exception_limited(f"handling {self.kind}")
            self.service.stats.count("rejected", "internal")

    def _drain(self) -> int:
        with self._drain_lock:
            count = 0
            mono = time.monotonic_ns() if self._min_interval_ns else 0
            for segment, inbound, queue in self._order:
                if mono and mono < self._not_before[inbound.key]:
                    if queue and not self.polled:  # delivered less than min_interval ago: wait (bounded)
                        self._hold_until(self._not_before[inbound.key])
                    continue
                with self._lock:
                    if not queue:
                        continue
                    items = list(queue)
                    queue.clear()
                count += len(items)
                now = time.time_ns()
                if self.latest_only:
                    for i in range(len(items) - 1, -1, -1):
                        msg = self._accept(inbound, items[i], now, skipped=i)
                        if msg is None and inbound.last_reason == "stale":
                            msg = None  # everything older is staler: not looked at
                        elif msg is None:
                            continue
                        if i:
                            self.service.stats.count("dropped", f"superseded:{self.kind}", i)
                        if msg is not None:
                            if mono:
                                self._not_before[inbound.key] = mono + self._min_interval_ns
                            self._deliver(segment, msg, now)
                        break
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

    def _accept(self, inbound: Inbound, payload: bytes, now: int, skipped: int = 0) -> dict | None:
        try:
            return inbound.accept(payload, now, skipped)
        except Exception:  # validation raises nothing but SchemaError (handled); belt and braces
            self.service.log_exception_limited(f"validating {self.kind}")
            self.service.stats.count("rejected", "internal")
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

    def __init__(self, service: "Service", key: str, kind: str):
        self.service, self.key, self.kind = service, key, kind
        self.seq = 0
        priority, congestion, express = PUBLISH_QOS.get(kind, PUBLISH_QOS["default"])
        self.publisher = service.session.declare_publisher(key, priority=priority, congestion_control=congestion,
                                                           express=express)

    def put(self, stamp_ns: int | None = None, **fields) -> int:
        """Encode and publish one message; returns its stamp [ns]."""
        stamp = time.time_ns() if stamp_ns is None else stamp_ns
        self.publisher.put(schema.encode(self.kind, self.seq, stamp, **fields))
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


class Service:
    """One service instance: session, liveliness token, description, stats, inputs, outputs.

    Use as a context manager; :attr:`stop` is set by SIGINT/SIGTERM (when ``handle_signals``).
    """

    def __init__(self, name: str, robot: RobotConfig, settings: Settings, segments: list[int],
                 handle_signals: bool = True):
        self.name, self.robot, self.settings, self.segments = name, robot, settings, segments
        self.instance = instance_prefix()  # completed with the Zenoh session id on open
        self.log = logging.LoggerAdapter(log, {"robot": robot.name, "service": name,
                                               "segments": keys.compact_segments(segments)})
        self.stats = Stats()
        self.stop = threading.Event()
        self.max_age_ns = int(settings.max_age_s * 1e9)
        self.max_future_ns = int(settings.max_future_s * 1e9)
        self._declared: list[Any] = []
        self._polled: list[SegmentInputs] = []
        self._inputs: list[SegmentInputs] = []
        self._rt = threading.local()
        self._reject_log: dict[str, tuple[float, int]] = {}
        self._started = time.monotonic()
        self._handle_signals = handle_signals
        self.session: zenoh.Session | None = None

    # ---------------------------------------------------------------- lifecycle
    def __enter__(self) -> "Service":
        # Another thread holding the GIL (stats, a Zenoh callback) delays the control loop by up
        # to the switch interval (5 ms by default): keep it well below the sample time.
        period = self.settings.sample_time_s or self.robot.framework.sample_time_s
        sys.setswitchinterval(min(sys.getswitchinterval(), max(period / 10.0, 1e-4)))
        if self._handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._on_signal)
        self.session = open_session(self.settings, role_of(self.name), self.robot.name)
        # <host>-<pid>-<session>: unique even for containers that share a host name and PID 1.
        self.instance += str(self.session.zid())[:8]
        try:
            self._declared.append(self.session.declare_queryable(
                keys.description_key(self.robot.name), self._on_description))
            self._stats_pub = self.session.declare_publisher(keys.stats_key(self.robot.name, self.name, self.instance))
            self._declared.append(self._stats_pub)
            self._stats_seq = 0
            self._stats_thread = threading.Thread(target=self._stats_loop, name=f"{self.name}-stats", daemon=True)
            self._stats_thread.start()
        except BaseException:
            self.close()
            raise
        return self

    def declare_alive(self) -> None:
        """Declare the liveliness token: call once the service is ready to work."""
        # Everything allocated so far lives as long as the process: keep it out of the cyclic
        # collector, whose full passes over a numpy + zenoh heap take milliseconds.
        gc.collect()
        gc.freeze()
        token = self.session.liveliness().declare_token(keys.liveliness_key(
            self.robot.name, self.name, keys.compact_segments(self.segments), self.instance))
        self._declared.append(token)
        self.stats.status = "ok"
        self.log.info("service %s ready for segments %s (instance %s)", self.name, self.segments, self.instance)

    def __exit__(self, *exc) -> None:
        self.close()

    def _on_signal(self, signum, frame) -> None:
        self.log.info("service %s: %s received, stopping", self.name, signal.Signals(signum).name)
        self.stop.set()

    def close(self) -> None:
        """Undeclare everything (newest first), then close the session."""
        self.stop.set()
        thread = getattr(self, "_stats_thread", None)
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=1.0)
        for inputs in self._inputs:  # no callback may still be acting while things are undeclared
            inputs.quiesce(timeout=1.0)
        while self._declared:
            obj = self._declared.pop()
            try:
                obj.undeclare()
            except Exception as exc:  # already gone with a broken session: nothing left to free
                self.log.debug("undeclare failed: %s", exc)
        if self.session is not None:
            self.session.close()
            self.session = None

    def make_realtime(self) -> None:
        """Give the calling thread SCHED_FIFO at ``realtime_priority`` (no-op when 0).

        Needs root or CAP_SYS_NICE (in a container: ``cap_add: [SYS_NICE]``); without them the
        service runs on with normal scheduling and says so once.
        """
        prio = self.settings.realtime_priority
        if prio <= 0 or getattr(self._rt, "done", False):
            return
        self._rt.done = True
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            self.log.info("thread %s runs SCHED_FIFO priority %d", threading.current_thread().name, prio)
        except (OSError, AttributeError) as exc:
            self.log.warning("realtime_priority %d not granted (%s): normal scheduling", prio, exc)

    # ---------------------------------------------------------------- inputs and outputs
    def subscribe(self, key: str, kind: str, segment: int | None = None,
                  on_message: Callable[[dict, int], None] | None = None, joints: int | None = None) -> Inbound:
        """One input key (exact), validated on a worker thread that calls ``on_message(msg, now_ns)``."""
        inbound = Inbound(self, key, kind, segment, joints)
        handler = None if on_message is None else (lambda _s, msg, now: on_message(msg, now))
        self._inputs.append(SegmentInputs(self, kind, {segment: inbound}, False, handler))
        self._declared.extend(self._inputs[-1].subscribers)
        return inbound

    def subscribe_segments(self, kind: str, segments: list[int], on_message=None, poll: bool = False,
                           joints: Callable[[int], int | None] | None = None, latest_only: bool = False,
                           max_age_s: float | None = None, check: Callable[[int, dict], None] | None = None,
                           min_interval_s: float = 0.0) -> SegmentInputs:
        """Subscribe ``clarke/<robot>/<segment>/<kind>`` for ``segments``, one bounded queue each.

        ``on_message(segment, msg, now_ns)`` runs for every accepted message (or the newest per
        round with ``latest_only``); ``joints(segment)`` gives the expected joint count of
        ``measured`` messages; ``max_age_s`` overrides ``max_age_s`` of the settings; ``check(segment,
        msg)`` raises SchemaError for a message to reject. See :class:`SegmentInputs` for ``poll``.
        """
        max_age_ns = None if max_age_s is None else int(max_age_s * 1e9)
        inbounds = {s: Inbound(self, keys.segment_key(self.robot.name, s, kind), kind, s,
                               joints(s) if joints else None, max_age_ns,
                               None if check is None else (lambda msg, s=s: check(s, msg))) for s in segments}
        sub = SegmentInputs(self, kind, inbounds, poll, on_message, latest_only, min_interval_s=min_interval_s)
        self._inputs.append(sub)
        self._declared.extend(sub.subscribers)
        if poll:
            self._polled.append(sub)
        return sub

    def poll(self) -> None:
        """Drain every polled subscription (see :class:`SegmentInputs`)."""
        for sub in self._polled:
            sub.poll()

    def subscribe_raw(self, key: str, handler) -> Any:
        """A plain Zenoh subscriber (callback or channel handler), undeclared on close."""
        sub = self.session.declare_subscriber(key, handler)
        self._declared.append(sub)
        return sub

    def publisher(self, key: str, kind: str) -> Outbound:
        out = Outbound(self, key, kind)
        self._declared.append(out.publisher)
        return out

    def queryable(self, key: str, callback) -> Any:
        q = self.session.declare_queryable(key, callback)
        self._declared.append(q)
        return q

    def reject(self, key: str, exc: SchemaError, table: str = "rejected") -> None:
        """Count a rejected message by reason and log it at most once per second per reason."""
        self.stats.count(table, exc.reason)
        now = time.monotonic()
        last, suppressed = self._reject_log.get(exc.reason, (0.0, 0))
        if now - last >= 1.0:
            more = f" ({suppressed} more suppressed)" if suppressed else ""
            self.log.warning("service %s: rejected message on %s: %s%s", self.name, key, exc, more)
            self._reject_log[exc.reason] = (now, 0)
        else:
            self._reject_log[exc.reason] = (last, suppressed + 1)

    def decline(self, key: str, exc: SchemaError) -> None:
        """An accepted message the service does not act on after all: an event, logged like a rejection."""
        self.reject(key, exc, table="events")

    def log_exception_limited(self, what: str) -> None:
        """Log the current exception with its traceback at most once per 10 s (others counted)."""
        now = time.monotonic()
        last, suppressed = self._reject_log.get("internal", (-1e9, 0))
        if now - last >= 10.0:
            more = f" ({suppressed} more suppressed)" if suppressed else ""
            self.log.exception("service %s: unexpected error %s%s", self.name, what, more)
            self._reject_log["internal"] = (now, 0)
        else:
            self._reject_log["internal"] = (last, suppressed + 1)

    # ---------------------------------------------------------------- description and stats
    def _on_description(self, query: zenoh.Query) -> None:
        try:
            query.reply(keys.description_key(self.robot.name),
                        msgpack.packb({"v": schema.VERSION, **self.robot.to_dict()}, use_bin_type=True))
        except Exception as exc:
            self.log.warning("description reply failed: %s", exc)

    def stats_message(self) -> dict:
        snap = self.stats.snapshot()
        return {"v": schema.VERSION, "seq": self._stats_seq, "stamp": time.time_ns(), "service": self.name,
                "instance": self.instance, "segments": list(self.segments), "pid": os.getpid(),
                "uptime_s": time.monotonic() - self._started, "period_s": self.settings.stats_period_s, **snap}

    def _stats_loop(self) -> None:
        period = self.settings.stats_period_s
        while not self.stop.wait(period):
            try:
                self._stats_pub.put(msgpack.packb(self.stats_message(), use_bin_type=True))
                self._stats_seq += 1
            except Exception as exc:  # a closing session: the loop ends with stop
                self.log.debug("stats publish failed: %s", exc)
