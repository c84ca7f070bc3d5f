"""The trajectory service's goal state machine, pure: explicit times in, what to publish out.

Per segment a :class:`SegmentMotion` keeps the current motion (or the position held before the
first goal / after a motion). :class:`GoalSchedule` keeps the pending goals and, once per tick
(:meth:`GoalSchedule.tick`), starts those that are due:

- a goal waits for the first tick at or after its ``start_stamp`` and starts there, from that
  tick's desired state; one starting more than one period after its stamp counts
  ``goal_started_late``; one lasting longer than its ``duration`` counts ``longer_than_planned``;
- each segment's motion comes from its trajectory generator (:mod:`common.trajectory_components`;
  the built-ins ``paper`` and ``exact`` are :func:`common.replan.replan`, continuous in position,
  velocity, acceleration and jerk); ``INFEASIBLE`` keeps the goal waiting and retries every ``retry_s``
  (``replan_infeasible`` per attempt, ``replan_deferred`` once per waiting goal); ``INVALID``
  refuses the goal once (``goal_refused_invalid``); no state yet refuses it
  (``goal_refused_no_state``);
- the newest goal of a segment replaces a waiting one;
- a generator that fails (its ``plan`` or its motion's ``state_at`` raises or returns something
  that is not a finite state) is contained: a failed ``plan`` refuses the goal, a failed
  ``state_at`` ends the motion and holds the last good position at rest; both count
  ``component_error`` and ``component_error:<kind>`` and log one line (rate-limited by the
  service). Each ``plan`` call's time is in :attr:`Tick.plan_times`.

No Zenoh, no clock: the service (``services/trajectory.py``) passes the tick stamps, counts the
returned events and publishes the returned desired states.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .clarke import workspace_excess
from .errors import ComponentError, SchemaError
from .replan import ReplanResult
from .robot import RobotConfig, SegmentDesign
from .trajectory_components import (HostedTrajectory, TrajectoryRequest, build_trajectories, plan_motion,
                                    state_of)

__all__ = ["RETRY_S", "SegmentMotion", "GoalSchedule", "Tick"]

RETRY_S = 0.05


class SegmentMotion:
    """The desired motion of one segment on the service's time axis (seconds since ``epoch_ns``)."""

    def __init__(self, segment: SegmentDesign, robot: RobotConfig, epoch_ns: int,
                 generator: HostedTrajectory | None = None):
        self.segment, self.fw, self.epoch_ns = segment, robot.framework, epoch_ns
        #: The segment's trajectory generator (default: the robot file's, :func:`build_trajectories`).
        self.generator = generator or build_trajectories(robot, [segment.index])[segment.index]
        self.motion = None
        self.hold: np.ndarray | None = None
        self.last = None                        # the last good position of the motion, (re, im) [m]
        #: The ``seq`` of the goal message the motion (or the hold at its end) follows; None
        #: while the first measured position is held (the ``goal_seq`` of ``desired``, issue 21).
        self.goal_seq: int | None = None

    def t(self, stamp_ns: int) -> float:
        """Seconds of ``stamp_ns`` since this segment's epoch."""
        return (stamp_ns - self.epoch_ns) * 1e-9

    def state(self, t: float):
        """(position, velocity, acceleration, jerk) at t, or None before anything is known.

        Raises ComponentError when the generator's motion fails at ``t``: the motion is then
        dropped and the last good position held at rest (the next call returns that hold).
        """
        if self.motion is not None:
            try:
                st = state_of(self.generator, self.motion, t)
            except ComponentError:
                self.motion, self.hold = None, np.array(self.last)
                raise
            if t < self.motion.end_time_s:
                self.last = st[0]
                return st
            self.hold, self.motion = np.array(st[0]), None    # the goal at rest
        if self.hold is None:
            return None
        zero = np.zeros(2)
        return self.hold, zero, zero, zero

    def check_goal(self, goal) -> np.ndarray:
        """Refuse a goal outside the workspace (eq. (9)); the goal as an array."""
        g = np.asarray(goal, dtype=float)
        phi = workspace_excess(g, self.segment.reference_distance_m, self.fw.phi_max_rad)
        if phi is not None:
            raise SchemaError("workspace", f"segment {self.segment.index}: goal bends {phi:.3f} rad, "
                                           f"beyond phi_max = {self.fw.phi_max_rad:.3f} rad")
        return g

    def start(self, goal: np.ndarray, start_t: float, min_duration_s: float) -> tuple[ReplanResult, float | None, str]:
        """Plan from the state at ``start_t`` to ``goal`` with the segment's generator:
        ``(result, duration [s] or None, detail)``.

        On ``OK`` the new motion runs; on ``INFEASIBLE`` (retry later) and ``INVALID`` (reject)
        the running one continues. Raises SchemaError (``no_state``) before any state is known,
        ComponentError when the generator fails (the running motion continues).
        """
        st = self.state(start_t)
        if st is None:
            raise SchemaError("no_state", f"segment {self.segment.index}: no measured position yet to start from")
        p, v, a, j = (tuple(float(x) for x in part) for part in st)
        g = (float(goal[0]), float(goal[1]))
        result, motion, detail = plan_motion(self.generator, TrajectoryRequest(p, v, a, j, g, start_t, min_duration_s))
        if result is not ReplanResult.OK:
            return result, None, detail
        self.motion, self.hold, self.last = motion, None, p
        return result, float(motion.end_time_s) - start_t, detail


@dataclass
class Tick:
    """What one tick produced: the desired state to publish and the events to count, in order."""

    desired: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)
    events: list[str] = field(default_factory=list)
    log: list[tuple[str, str]] = field(default_factory=list)   # (level, message): "info" / "warning"
    plan_times: list[tuple[str, float]] = field(default_factory=list)   # (generator name, seconds) per plan call



class GoalSchedule:
    """Pending goals and the motions of the served segments; one :meth:`tick` per sample time.

    Parameters
    ----------
    motions : dict[int, SegmentMotion]
        The served segments' motions (the schedule starts goals on them).
    period_ns : int
        The sample time: a goal starting more than one period after its stamp started late.
    retry_s : float
        Wait after an ``INFEASIBLE`` replan before the next attempt.
    """

    def __init__(self, motions: dict[int, SegmentMotion], period_ns: int, retry_s: float = RETRY_S):
        self.motions, self.period_ns, self.retry_ns = motions, int(period_ns), int(retry_s * 1e9)
        self.waiting: dict[int, dict] = {}
        self.retry_at: dict[int, int] = {}
        self.deferred: set[int] = set()
        #: Segments whose generator failed last (``plan`` or ``state_at``), until a plan succeeds: name.
        self.failed: dict[int, str] = {}

    def seed(self, segment: int, position) -> None:
        """Hold a measured position until the first goal (ignored once a state is known)."""
        motion = self.motions[segment]
        if motion.hold is None and motion.motion is None:
            motion.hold = np.array(position)

    def submit(self, segment: int, msg: dict) -> None:
        """Queue a checked goal (``goal`` array, optional ``start_stamp`` [ns], ``duration`` [s]); the newest wins."""
        self.waiting[segment] = msg

    def moving(self) -> list[int]:
        """The segments with a running motion."""
        return [s for s, m in self.motions.items() if m.motion is not None]

    def tick(self, stamp: int) -> Tick:
        """Start the due goals at tick ``stamp`` [ns]; the desired state of every segment that has one."""
        out = Tick()
        for s, msg in list(self.waiting.items()):
            self._try_start(s, msg, stamp, out)
        for s, motion in self.motions.items():
            t = motion.t(stamp)
            try:
                st = motion.state(t)
            except ComponentError as exc:               # the motion is dropped, its last good position held
                self._component_failed(s, exc, out, "the motion stopped, holding")
                st = motion.state(t)
            if st is not None:
                out.desired[s] = (st[0], st[1], st[2])
        return out

    def _component_failed(self, s: int, exc: ComponentError, out: Tick, what: str) -> None:
        out.events += ["component_error", f"component_error:{exc.kind}"]
        out.log.append(("warning", f"{exc.detail}: {what} ({exc.kind})"))
        self.failed[s] = self.motions[s].generator.name

    def _drop(self, s: int) -> None:
        del self.waiting[s]
        self.deferred.discard(s)

    def _try_start(self, s: int, msg: dict, stamp: int, out: Tick) -> None:
        """One waiting goal at one tick: start, keep waiting, or refuse it."""
        if stamp < self.retry_at.get(s, 0):
            return
        # A goal starts at the first tick at or after its start_stamp, from the state of that
        # tick, never from one further ahead: the stream stays continuous whatever the stamp
        # says (within one period of the stamp; later counts as started late).
        if msg.get("start_stamp", stamp) > stamp:
            return
        motion = self.motions[s]
        start_ns = max(msg.get("start_stamp", stamp), stamp)
        t0 = time.perf_counter()
        try:
            result, duration, detail = motion.start(msg["goal"], motion.t(start_ns), msg.get("duration", 0.0))
        except ComponentError as exc:                  # the generator failed: the goal is refused
            out.plan_times.append((motion.generator.name, time.perf_counter() - t0))
            self._drop(s)
            self._component_failed(s, exc, out, "goal refused")
            return
        except SchemaError as exc:                     # no state to start from (yet)
            self._drop(s)
            out.events.append(f"goal_refused_{exc.reason}")
            out.log.append(("warning", f"segment {s}: goal refused: {exc}"))
            return
        out.plan_times.append((motion.generator.name, time.perf_counter() - t0))
        if result is ReplanResult.INVALID:             # a bad value: rejected, never retried
            self._drop(s)
            out.events.append("goal_refused_invalid")
            out.log.append(("warning", f"segment {s}: goal refused: {detail}"))
            return
        if result is ReplanResult.INFEASIBLE:          # no feasible replan from this state yet
            out.events.append("replan_infeasible")
            if s not in self.deferred:
                self.deferred.add(s)
                out.events.append("replan_deferred")
                out.log.append(("info", f"segment {s}: replan deferred: {detail}"))
            self.retry_at[s] = stamp + self.retry_ns
            return
        self._drop(s)
        self.failed.pop(s, None)
        motion.goal_seq = msg.get("seq")
        if msg.get("start_stamp", stamp) < stamp - self.period_ns:
            out.events.append("goal_started_late")
        if "duration" in msg and duration > msg["duration"] * (1 + 1e-6):
            out.events.append("longer_than_planned")
        out.events.append("goals_started")
        out.log.append(("info", f"segment {s}: motion to {np.round(msg['goal'], 6).tolist()} over {duration:.3f} s"))
