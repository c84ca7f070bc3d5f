"""The bridge's core, whatever the bus protocol: ``command`` (Clarke coordinates) in, joint targets out; joint feedback in, ``measured`` out.

Pipeline per segment, in three pure stages and one hardware stage:

1. the command message, validated by the schema (a malformed one is rejected and counted,
   and never reaches the hardware);
2. limits in Clarke space (:mod:`robot_bridge.limits`: workspace, then joint rate), decoded
   into joint targets with the segment's layout (eq. (6), any layout);
3. the send gate (:meth:`Bridge._due_s`) and freshness at the time of sending;
4. the hardware side, one per bus protocol (:mod:`robot_bridge.protocols`): it implements
   :meth:`Bridge.write_targets` and :meth:`Bridge.on_frame`, and reports each joint's position
   to :meth:`Bridge.on_joint_feedback`.

When every joint of a segment has reported anew, their values are encoded (eq. (5)) and
published as ``measured``. Safety rules:

- **Watchdog**: no command for ``command_timeout_s`` -> the segment *holds*: the last safe
  target is written again every sample, and the stats say ``holding:<segments>``.
  Commands resume rate-limited from that target.
- **First command** of a segment is rate-limited from its measured position; without any
  feedback yet, commands are refused (``no_feedback``).
- **Heartbeats**: a node without heartbeat for 1.5 ``heartbeat_period_s`` is reported silent
  (``silent:S<segment>J<joint>``); its segment publishes no ``measured`` (the controller then
  stops, the bridge holds) until it is back.
- **Bus errors** (interface down): reported as ``bus_down``; after recovery nothing queued is
  replayed, and the next command is rate-limited from the measured position.

The parts, kept apart as in ros2_control: the :class:`Bridge` is the controller-side
orchestration (pending commands, the send gate, hold); per segment a
:class:`~robot_bridge.transmission.Transmission` (Clarke <-> joints) and a
:class:`~robot_bridge.limits.SegmentLimiter`; one :class:`~robot_bridge.node_monitor.NodeMonitor`
(heartbeats, silent nodes, bus health); the protocol's hardware side; and the bus,
:mod:`robot_bridge.bus`. This module names no protocol and no simulator.
"""

from __future__ import annotations

import collections
import math
import threading
import time

import numpy as np

from common import keys
from common.config import Settings
from common.errors import SchemaError
from common.layout import float_encoder
from common.robot import RobotConfig
from services.runtime import Service

from .bus_base import BusError, CanBus
from .can_frame import Frame
from .limits import SegmentLimiter
from .node_monitor import STARTUP_GRACE_S, NodeMonitor  # noqa: F401  (STARTUP_GRACE_S: re-exported)
from .transmission import Transmission

#: The send gate (Bridge._due_s): emission interval and tolerance, in sample times.
SEND_INTERVAL, SEND_TOLERANCE = 0.7, 0.5


class _FeedbackSet:
    """The joint feedback of one segment, assembled until every joint has reported anew.

    Plain lists, not arrays: it is called once per feedback frame, and numpy's per-call cost on
    a 5-vector is most of the work (issue 12)."""

    def __init__(self, n: int):
        self.joints = [math.nan] * n
        self.fresh = [False] * n
        self.count = 0          # joints reported anew
        self.first_rx_s = 0.0   # bus time of the set's first frame

    def add(self, index: int, position_m: float, rx_s: float) -> bool:
        """Record one joint; True when the set is complete."""
        if not self.count:
            self.first_rx_s = rx_s if rx_s > 0 else time.time()  # the set's first frame
        self.joints[index] = position_m
        if not self.fresh[index]:
            self.fresh[index] = True
            self.count += 1
        return self.count == len(self.fresh)

    def take(self) -> list[float]:
        """The complete set's joint values (a copy); the next set starts."""
        self.fresh = [False] * len(self.fresh)
        self.count = 0
        return list(self.joints)


class _Segment:
    """A segment's command-side state in the bridge (under ``Bridge.lock``)."""

    def __init__(self, n: int):
        self.last_command_s: float | None = None
        self.holding = False
        self.pending: dict | None = None
        self.hold_pending = False
        self.pending_rx_ns = 0                        # when the pending command was taken in
        self.recover_from_measured = False
        self.measured_clarke: tuple[float, float] | None = None
        self.feedback = _FeedbackSet(n)
        # (published [ns, CLOCK_REALTIME], bus time of its first feedback frame [s]) of the last
        # measured messages: a command is matched to the newest published before its stamp.
        self.measured_sent: collections.deque = collections.deque(maxlen=8)


class Bridge:
    """Commands to joint targets (limits, gate, freshness), joint feedback to measurements; wires the
    parts. A protocol's subclass is the hardware side (:meth:`write_targets`, :meth:`on_frame`)."""

    #: The node monitor does not count the bridge's own pauses as silence (node_monitor.py).
    COMPENSATE_STALLS = True

    def __init__(self, svc: Service, robot: RobotConfig, settings: Settings, segments: list[int], bus: CanBus):
        self.svc, self.robot, self.settings, self.segments, self.bus = svc, robot, settings, segments, bus
        self.robot_id = settings.robot_id
        self.lock = threading.Lock()
        self.send_lock = threading.Lock()
        self.sample_time_s = settings.sample_time_for(robot)
        self.transmission = {s: Transmission.for_segment(robot.segments[s]) for s in segments}
        self.limiter = {s: SegmentLimiter(robot.segments[s], robot, settings.rate_limit_factor, self.transmission[s])
                        for s in segments}
        self.seg = {s: _Segment(robot.segments[s].n) for s in segments}
        self.encode_clarke = {s: float_encoder(robot.segments[s].layout) for s in segments}   # eq. (5)
        self.monitor = NodeMonitor([(s, j) for s in segments for j in range(robot.segments[s].n)],
                                   settings.heartbeat_period_s, svc.stats, svc.log,
                                   tick_period_s=self.sample_time_s if self.COMPENSATE_STALLS else None)
        self.out = {s: svc.publisher(keys.segment_key(robot.name, s, "measured"), "measured") for s in segments}
        self.tat_s = {s: -float("inf") for s in segments}   # see _due_s
        self.command_max_age_ns = int(settings.command_timeout_s * 1e9)
        self.wake = threading.Event()

    @property
    def heartbeat_s(self) -> dict[tuple[int, int], float | None]:
        """Last heartbeat per node (monotonic [s]), None before the first (the monitor's)."""
        return self.monitor.heartbeat_s

    @property
    def silent(self) -> set[tuple[int, int]]:
        """The silent nodes (the monitor's)."""
        return self.monitor.silent

    @property
    def bus_down(self) -> bool:
        """Whether the last send failed (the monitor's)."""
        return self.monitor.bus_down

    # ------------------------------------------------------------ commands -> frames
    def write_targets(self, s: int, joint_targets: np.ndarray) -> bool:
        """The hardware side: segment ``s``'s limited joint targets [m] to the drives or nodes; True
        when they were taken (sent now, or stored for the next cycle). Each protocol has its own."""
        raise NotImplementedError

    def on_command(self, s: int, msg: dict, now_ns: int) -> None:
        """A validated command: it becomes the segment's pending target, sent now if a frame set is due."""
        t = time.monotonic()
        seg = self.seg[s]
        with self.lock:
            if seg.pending is not None:
                self.svc.stats.count("events", "coalesced")
            seg.pending = msg
            seg.pending_rx_ns = now_ns
            seg.last_command_s = t
            if seg.holding:
                seg.holding = False
                seg.hold_pending = False
                self.svc.log.info("segment %d: commands resumed", s)
            if not self._send_if_due(s, t):
                self.svc.stats.count("events", "deferred")
                self.wake.set()  # the send loop sends it when due

    def _due_s(self, s: int) -> float:
        """When segment ``s`` may get its next frame set (monotonic [s]).

        A generic cell rate algorithm (virtual scheduling) per segment, with emission interval
        ``T = SEND_INTERVAL * Ts`` and tolerance ``tau = SEND_TOLERANCE * Ts``: each set moves
        the segment's theoretical time to ``max(theoretical, t_sent) + T``, ``t_sent`` taken when
        its send returned, and the next may go ``tau`` before it. Because every frame has left by
        ``t_sent``, the frames on the bus conform too: any window of length W holds at most
        ``1 + (W + tau) / T`` sets (at 10 ms: 3 within one sample time, 144 per second), never
        two closer than ``T - tau``.

        The interval is well below the sample time on purpose: the controller's commands come
        at the sample rate with jitter (5% of intervals under 6.5 ms in the demo), and a limit
        near that very rate makes the theoretical time drift ahead, deferring commands. Measured
        in ``clarke demo`` (RMS tracking error of four segments, two to five runs each): a strict
        ``Ts`` spacing, sample slots, or ``T`` = 0.9 ``Ts`` deferred 7-58% of the commands and
        the loop oscillated in most runs (up to 7 mm); ``T`` = 0.7 ``Ts``, ``tau`` = ``Ts``/2 deferred about 1%
        (0.06-0.24 mm). The bus load stays far within docs/can-protocol.md's table (classic CAN
        carries 340 frame sets per second for four segments).
        """
        return self.tat_s[s] - SEND_TOLERANCE * self.sample_time_s

    def _send_if_due(self, s: int, t: float) -> bool:
        """Send the segment's pending command or hold if one frame set is due (under ``lock``).

        Returns False while something is pending but not yet due.
        """
        seg = self.seg[s]
        msg, hold = seg.pending, seg.hold_pending
        if msg is None and not hold:
            return True
        if t < self._due_s(s):
            return False
        seg.pending, seg.hold_pending = None, False
        limiter = self.limiter[s]
        key = keys.segment_key(self.robot.name, s, "command")
        if msg is not None:
            # Acted on now, so it must be fresh now, not only when it arrived.
            age_ns = time.time_ns() - msg["stamp"]
            if age_ns > self.command_max_age_ns:
                self.svc.decline(key, SchemaError("stale_at_send", f"segment {s}: command is {age_ns / 1e6:.1f} ms "
                                                                  f"old when due, beyond command_timeout_s"))
                return True
            if -age_ns > self.svc.max_future_ns:
                self.svc.decline(key, SchemaError("future_at_send", f"segment {s}: command stamped {-age_ns / 1e6:.1f} ms "
                                                           f"ahead when due, beyond max_future_s"))
                return True
            target = msg["position"]
        else:
            target = limiter.last_clarke
            if target is None:
                return True
        if limiter.last_clarke is None or seg.recover_from_measured:
            measured = seg.measured_clarke
            if measured is None:
                self.svc.decline(key, SchemaError("no_feedback", f"segment {s}: no feedback yet to limit from"))
                return True
            # From the measured position, allowing one sample's worth of motion.
            limiter.reset(measured, t - self.sample_time_s)
            seg.recover_from_measured = False
        _, joint_targets, hits = limiter.apply(target, t)
        for hit in hits:
            self.svc.stats.count("events", f"clamped_{hit}")
        # Sent under the lock: frames leave in the order their counters were drawn, and a
        # hold frame computed before this command can never follow it onto the bus.
        sent = self.write_targets(s, joint_targets)
        # Timed when the send returned, later than the frames really left: conservative for
        # both the frame rate (see _due_s) and the rate allowance, which runs from here to the
        # decision time of the next set (earlier than those frames leave).
        t_sent = time.monotonic()
        self.tat_s[s] = max(self.tat_s[s], t_sent) + SEND_INTERVAL * self.sample_time_s
        if sent:
            limiter.last_time_s = t_sent
            if msg is not None:
                done = time.time_ns()
                self.svc.stats.latency("command_to_frame", (done - msg["stamp"]) * 1e-9)
                self.svc.stats.latency("command_in_bridge", (done - seg.pending_rx_ns) * 1e-9)
                sensed = next((rx for sent, rx in reversed(seg.measured_sent) if sent <= msg["stamp"]), None)
                if sensed is not None:
                    self.svc.stats.latency("sense_to_frame", done * 1e-9 - sensed)
        return True

    def send_due(self) -> float:
        """Send every pending frame set that is due; returns when the next one is due (monotonic [s])."""
        t = time.monotonic()
        nxt = float("inf")
        with self.lock:
            for s in self.segments:
                if not self._send_if_due(s, t):
                    nxt = min(nxt, self._due_s(s))
        return nxt

    def run(self, stop: threading.Event) -> None:
        """The send loop: pending frame sets when due, the watchdog every sample (absolute schedule)."""
        period = self.sample_time_s
        next_watchdog = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            if now >= next_watchdog:
                self.watchdog()
                next_watchdog += period
                if next_watchdog <= now:  # late by more than a period: no burst of catch-up ticks
                    self.svc.stats.count("events", "watchdog_late")
                    next_watchdog = now + period
            wake_at = min(next_watchdog, self.send_due())
            timeout = wake_at - time.monotonic()
            if timeout > 0:
                self.wake.wait(timeout)
                self.wake.clear()

    def monitor_now(self, t: float) -> float:
        """The time at which the node monitor judges heartbeats (here: now)."""
        return t

    def watchdog(self) -> None:
        """Hold segments without commands, let the monitor detect silent nodes; runs every sample."""
        t = time.monotonic()
        with self.lock:
            self.monitor.start(t)  # the start-up grace counts from the first tick, when the bus is up
            for s, seg in self.seg.items():
                last = seg.last_command_s
                if last is None or t - last <= self.settings.command_timeout_s:
                    continue
                if not seg.holding:
                    seg.holding = True
                    seg.pending = None
                    self.svc.stats.count("events", "hold")
                    self.svc.log.warning("segment %d: no command for %.0f ms: holding the last safe target",
                                         s, self.settings.command_timeout_s * 1e3)
                if self.limiter[s].last_clarke is not None:
                    seg.hold_pending = True
            self.monitor.tick(self.monitor_now(t), ticked_s=t)
            status = []
            holding = [s for s in self.segments if self.seg[s].holding]
            if holding:
                status.append(f"holding:{keys.compact_segments(holding)}")
            status += self.monitor.status()
            silent_nodes = self.monitor.silent_names()
        self.svc.stats.status = " ".join(status) or "ok"
        self.svc.stats.detail.update(**self.hardware_detail(), holding=holding, silent_nodes=silent_nodes)

    # ------------------------------------------------------------ frames -> measured
    def on_frame(self, frame: Frame, rx_s: float) -> None:
        """The hardware side: one received frame (its bus time ``rx_s`` [s]); each protocol has its own,
        which calls :meth:`on_joint_feedback` with a joint's position."""
        raise NotImplementedError

    def hardware_detail(self) -> dict:
        """The protocol's entries of the stats' ``detail``, renewed every sample (none here)."""
        return {}

    def on_joint_feedback(self, s: int, index: int, position_m: float, rx_s: float) -> None:
        """One joint's position [m] received at bus time ``rx_s``; ``measured`` when the set is complete."""
        publish = None
        with self.lock:
            seg = self.seg[s]
            feedback = seg.feedback
            if feedback.add(index, position_m, rx_s) and not self.monitor.segment_silent(s):
                joints = feedback.take()
                clarke = self.encode_clarke[s](joints)
                seg.measured_clarke = clarke
                publish = (clarke, joints, feedback.first_rx_s)
                seg.measured_sent.append((time.time_ns(), feedback.first_rx_s))
        if publish is not None:
            # Stamped with the bus time of the set's first feedback frame: the time the value
            # refers to, however long it then waited here (that wait shows as its age downstream).
            stamp_ns = int(publish[2] * 1e9)
            self.out[s].put(stamp_ns, position=publish[0], joints=publish[1])
            self.svc.stats.latency("feedback_to_measured", time.time() - publish[2])

    def rx_loop(self) -> None:
        """Receive frames until stopped; a bus error is logged and retried."""
        errors = 0
        while not self.svc.stop.is_set():
            try:
                batch = self.bus.recv_batch(0.05)   # every frame waiting: one wake-up, not one per frame
            except BusError as exc:
                errors += 1
                if errors in (1, 10, 100, 1000):
                    self.svc.log.error("bridge: receive failed: %s", exc)
                self.svc.stop.wait(0.05)
                continue
            for frame, rx_s in batch:
                try:
                    self.on_frame(frame, rx_s)
                except Exception:  # never let one frame end the receive thread
                    self.svc.log.exception("bridge: frame handling failed")
                    self.svc.stats.count("rejected", "internal")
