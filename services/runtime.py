"""What every service shares: the Zenoh session, liveliness, stats, validated inputs, shutdown.

A service is a thin shell (see ``services/<name>.py``): it builds a :class:`Service`, declares
its inputs (:meth:`Service.subscribe`) and outputs (:meth:`Service.publisher`), and runs its loop
until :attr:`Service.stop` is set by SIGINT or SIGTERM. Closing undeclares everything in reverse
order and then closes the session, so a process never hangs at exit. This module keeps the
lifecycle, signals and real-time scheduling; the parts live in:

- :mod:`services.session`: the Zenoh config, opening the session, instance ids;
- :mod:`services.stats`: :class:`Stats`, the counters published on the stats key;
- :mod:`services.inputs`: :class:`Inbound`, :class:`SegmentInputs` (queued, validated inputs),
  :class:`Outbound` and :data:`PUBLISH_QOS`;
- :mod:`common.admission`: the time and sequence rules an input applies.

Inputs are validated when taken from their queue, just before the service acts on them
(schema, then time rules), and every sample is counted once: accepted, rejected by reason, or
dropped by reason (:class:`Stats`). A bad message never reaches the service's logic and never
raises out of a callback. Time rules, with ``now`` = ``time.time_ns()`` (CLOCK_REALTIME,
comparable across hosts that run NTP/PTP):

- ``stamp > now + max_future_s``: rejected, ``future``;
- ``stamp < now - max_age_s``: rejected, ``stale``;
- ``stamp`` not newer than the last accepted one on that key: rejected, ``replayed`` (same seq
  and stamp) or ``out_of_order``;
- a newer stamp with a smaller ``seq`` is a restarted publisher: accepted and counted.

The moved names are re-exported here: ``from services.runtime import Inbound`` keeps working.
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import sys
import threading
import time
from typing import Any, Callable

import msgpack
import zenoh

from common import keys, schema
from common.config import Settings
from common.errors import SchemaError
from common.robot import RobotConfig
from common.security import role_of

from . import log_limit
from .inputs import MAX_LOST_GAP, PUBLISH_QOS, Inbound, Outbound, SegmentInputs
from .observation_writer import attach_stats
from .session import instance_id, instance_prefix, open_session, zenoh_config
from .stats import Stats

__all__ = ["MAX_LOST_GAP", "PUBLISH_QOS", "Inbound", "Outbound", "SegmentInputs", "Service", "Stats",
           "instance_id", "instance_prefix", "open_session", "zenoh_config"]

log = logging.getLogger("clarke.service")


class FieldsAdapter(logging.LoggerAdapter):
    """The service's logger: its fields (robot, service, segments) on every record, merged with a
    call's own ``extra`` (``logging.LoggerAdapter`` drops the call's; ``log_kind`` of
    :mod:`services.log_limit` travels there)."""

    def process(self, msg, kwargs):
        """``msg`` as it is; the call's ``extra`` over the service's fields."""
        kwargs["extra"] = {**self.extra, **kwargs["extra"]} if kwargs.get("extra") else self.extra
        return msg, kwargs


class Service:
    """One service instance: session, liveliness token, description, stats, inputs, outputs.

    Use as a context manager; :attr:`stop` is set by SIGINT/SIGTERM (when ``handle_signals``).
    """

    def __init__(self, name: str, robot: RobotConfig, settings: Settings, segments: list[int],
                 handle_signals: bool = True):
        self.name, self.robot, self.settings, self.segments = name, robot, settings, segments
        self.instance = instance_prefix()  # completed with the Zenoh session id on open
        self.log = FieldsAdapter(log, {"robot": robot.name, "service": name,
                                       "segments": keys.compact_segments(segments)})
        self.stats = Stats()
        attach_stats(self.stats)   # the service log (stderr) reports its write errors here too
        self.stop = threading.Event()
        self.max_age_ns = int(settings.max_age_s * 1e9)
        self.max_future_ns = int(settings.max_future_s * 1e9)
        self._declared: list[Any] = []
        self._polled: list[SegmentInputs] = []
        self._inputs: list[SegmentInputs] = []
        self._rt_threads: set[int] = set()  # native ids of the threads already made SCHED_FIFO
        self._reject_log: dict[str, tuple[float, int]] = {}
        self._started = time.monotonic()
        self._handle_signals = handle_signals
        self.session: zenoh.Session | None = None

    # ---------------------------------------------------------------- lifecycle
    def __enter__(self) -> "Service":
        # Another thread holding the GIL (stats, a Zenoh callback) delays the control loop by up
        # to the switch interval (5 ms by default): keep it well below the sample time.
        period = self.settings.sample_time_for(self.robot)
        sys.setswitchinterval(min(sys.getswitchinterval(), max(period / 10.0, 1e-4)))
        if self._handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._on_signal)
        self.session = open_session(self.settings, role_of(self.name), self.robot.name, as_service=True)
        # <host>-<pid>-<session>: unique even for containers that share a host name and PID 1.
        self.instance = instance_id(self.session)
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
        """SIGINT/SIGTERM: set ``stop`` from a new thread, never from the handler itself.

        The handler runs on the main thread between two bytecodes, also while that thread is
        inside ``self.stop.wait()`` holding the Event's lock (a plain Lock): ``set()`` here would
        wait for that lock forever. Seen in CI (py-spy, issue 13): a trajectory service and a
        flooded controller hung after "SIGTERM received" until killed. The thread waits until
        the main thread's ``wait`` releases the lock, then wakes it.
        """
        self.log.info("service %s: %s received, stopping", self.name, signal.Signals(signum).name)
        threading.Thread(target=self.stop.set, name=f"{self.name}-stop", daemon=True).start()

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
        """Give the calling thread SCHED_FIFO at ``realtime_priority`` (no-op when 0), once per thread.

        Every thread that runs this service's Python calls it: its control threads, the callbacks
        of its inputs and queryables, the stats and watchdog loops. A thread of normal priority
        that holds the GIL can be preempted by the real-time threads of other processes for as
        long as they keep both cores busy, and the control thread of this process then waits for
        the GIL as long (priority inversion; issue 12 measured it as late ticks at 1 kHz).

        Threads are told apart by their native id, not by thread-local state: callbacks run on
        Zenoh's own threads, whose Python thread state (and any ``threading.local``) lasts only
        one call. Needs root or CAP_SYS_NICE (in a container: ``cap_add: [SYS_NICE]``); without
        them the service runs on with normal scheduling and says so.
        """
        prio = self.settings.realtime_priority
        if prio <= 0:
            return
        tid = threading.get_native_id()
        if tid in self._rt_threads:
            return
        self._rt_threads.add(tid)
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            self.log.info("thread %d runs SCHED_FIFO priority %d", tid, prio)
        except (OSError, AttributeError) as exc:
            self.log.warning("realtime_priority %d not granted (%s): normal scheduling", prio, exc)

    # ---------------------------------------------------------------- inputs and outputs
    def subscribe(self, key: str, kind: str, segment: int | None = None,
                  on_message: Callable[[dict, int], None] | None = None, joints: int | None = None) -> Inbound:
        """One input key (exact), validated on a worker thread that calls ``on_message(msg, now_ns)``."""
        inbound = Inbound(self, key, kind, segment, joints)
        handler = None if on_message is None else (lambda _s, msg, now: on_message(msg, now))
        self._inputs.append(SegmentInputs(self, kind, {segment: inbound}, False, handler,
                                          on_zenoh_thread=self._event_inputs_on_zenoh_thread))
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
        sub = SegmentInputs(self, kind, inbounds, poll, on_message, latest_only, min_interval_s=min_interval_s,
                            on_zenoh_thread=self._event_inputs_on_zenoh_thread)
        self._inputs.append(sub)
        self._declared.extend(sub.subscribers)
        if poll:
            self._polled.append(sub)
        return sub

    @property
    def _event_inputs_on_zenoh_thread(self) -> bool:
        """Whether event inputs act on Zenoh's receiving thread: only in a real-time service.

        Measured at 1 kHz x 8 segments (issue 12, docs/performance.md): with SCHED_FIFO the
        controller keeps up, and Zenoh's hand-off to a Python thread per subscriber only costs.
        With every thread FIFO the controller stepped on 42-43k of 64k measurements with the
        hand-off, 53-64k without. Without SCHED_FIFO the controller is starved there, and the
        per-subscriber threads shed the load better: each appends while another drains, so a
        drain takes the newest of several samples and skips the rest, where direct delivery
        validates every sample in arrival order, each already stale (39-47k steps with the
        threads, 15-22k without).
        """
        return self.settings.realtime_priority > 0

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
        """An :class:`Outbound` for ``key`` (its own seq), undeclared on close."""
        out = Outbound(self, key, kind)
        self._declared.append(out.publisher)
        return out

    def queryable(self, key: str, callback) -> Any:
        """Declare a queryable with ``handler``, undeclared on close."""
        def on_query(query) -> None:
            self.make_realtime()
            callback(query)
        q = self.session.declare_queryable(key, on_query)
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
        """The stats map this instance publishes (counters, latencies, status)."""
        snap = self.stats.snapshot()
        return {"v": schema.VERSION, "seq": self._stats_seq, "stamp": time.time_ns(), "service": self.name,
                "instance": self.instance, "segments": list(self.segments), "pid": os.getpid(),
                "uptime_s": time.monotonic() - self._started, "period_s": self.settings.stats_period_s, **snap}

    def _stats_loop(self) -> None:
        period = self.settings.stats_period_s
        self.make_realtime()  # it takes the GIL too (see make_realtime)
        while not self.stop.wait(period):
            # the rate limit's due summaries; the lines it held back so far (services/log_limit.py)
            self.stats.detail["log_suppressed"] = log_limit.flush_due()
            try:
                self._stats_pub.put(msgpack.packb(self.stats_message(), use_bin_type=True))
                self._stats_seq += 1
            except Exception as exc:  # a closing session: the loop ends with stop
                self.log.debug("stats publish failed: %s", exc)
