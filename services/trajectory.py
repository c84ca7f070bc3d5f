"""Trajectory service: goals in, a ``desired`` stream out at the sample time, per segment.

For each served segment it keeps the current motion and, on an absolute monotonic schedule
(``services/schedule.py``), publishes the desired position, velocity and acceleration of
eq. (18). Before the first goal it holds the first measured position; after a motion it holds
the goal.

A goal's ``start_stamp`` must lie within ``[now - max_age_s, now + goal_max_lead_s]`` when it
arrives (else it is rejected, ``start_window``). A goal waits for the first tick at or after its
``start_stamp`` and starts there, from that tick's state, and lasts at least
its ``duration`` (the planner's synchronized duration) and at least what the segment's joint
limits need. A goal that arrives during a motion replans from the desired state at the start
instant: position, velocity, acceleration and jerk of the old motion are the initial values
of the new one (:func:`common.replan.replan`, a degree-7 polynomial that reduces to
eq. (18) from rest), so the stream has no jump in position or velocity (nor acceleration).
Some moving states admit no such polynomial within the limits (about one in five mid-motion
instants of a Table I motion, ``INFEASIBLE``); the goal then waits, and the replan is tried
again every ``RETRY_S`` until it succeeds, at the latest when the running motion has come to
rest, from where it always does (event ``replan_deferred`` once per waiting goal, event
``replan_infeasible`` per failed attempt). A goal the replan finds ``INVALID`` (a bad value:
retrying cannot help) is dropped, never retried (event ``goal_refused_invalid``). The newest
goal replaces a waiting one. Goals beyond the workspace (bending angle above ``phi_max``) are
rejected on arrival (``workspace``).
"""

from __future__ import annotations

import time

import numpy as np

from common import keys
from common.errors import SchemaError
from common.replan import ReplanInput, ReplanResult, replan
from common.config import Settings
from common.robot import RobotConfig, SegmentDesign

from .runtime import Service
from .schedule import PeriodicSchedule


RETRY_S = 0.05


class SegmentMotion:
    """The desired motion of one segment on the service's time axis (seconds since ``epoch_ns``)."""

    def __init__(self, segment: SegmentDesign, robot: RobotConfig, epoch_ns: int):
        self.segment, self.fw, self.epoch_ns = segment, robot.framework, epoch_ns
        self.motion = None
        self.hold: np.ndarray | None = None

    def t(self, stamp_ns: int) -> float:
        """Seconds of ``stamp_ns`` since this segment's epoch."""
        return (stamp_ns - self.epoch_ns) * 1e-9

    def state(self, t: float):
        """(position, velocity, acceleration, jerk) at t, or None before anything is known."""
        if self.motion is not None:
            if t >= self.motion.end_time_s:
                self.hold, self.motion = self.motion.goal.copy(), None
            else:
                return self.motion.state_at(t)
        if self.hold is None:
            return None
        zero = np.zeros(2)
        return self.hold, zero, zero, zero

    def check_goal(self, goal) -> np.ndarray:
        """Refuse a goal outside the workspace (eq. (9)); the goal as an array."""
        g = np.asarray(goal, dtype=float)
        phi = float(np.hypot(*g)) / self.segment.reference_distance_m
        if phi > self.fw.phi_max_rad * (1 + 1e-9):
            raise SchemaError("workspace", f"segment {self.segment.index}: goal bends {phi:.3f} rad, "
                                           f"beyond phi_max = {self.fw.phi_max_rad:.3f} rad")
        return g

    def start(self, goal: np.ndarray, start_t: float, min_duration_s: float,
              mode: str) -> tuple[ReplanResult, float | None, str]:
        """Replan from the state at ``start_t`` to ``goal``: ``(result, duration [s] or None, detail)``.

        On ``OK`` the new motion runs; on ``INFEASIBLE`` (retry later) and ``INVALID`` (reject)
        the running one continues. Raises SchemaError (``no_state``) before any state is known.
        """
        st = self.state(start_t)
        if st is None:
            raise SchemaError("no_state", f"segment {self.segment.index}: no measured position yet to start from")
        p, v, a, j = (np.array(x, dtype=float) for x in st)
        result, motion, detail = replan(ReplanInput(p, v, a, j, goal, self.segment.layout, self.fw.v_max_m_s,
                                                    self.fw.a_max_m_s2, start_t, min_duration_s, mode,
                                                    where=f"segment {self.segment.index}: "))
        if result is not ReplanResult.OK:
            return result, None, detail
        self.motion, self.hold = motion, None
        return result, motion.duration_s, detail


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the trajectory generator (eq. (18), replanning) on its absolute schedule until stopped."""
    segments = settings.segment_indices(len(robot.segments))
    ts = settings.sample_time_for(robot)
    mode = robot.framework.trajectory_mode
    with Service("trajectory", robot, settings, segments) as svc:
        epoch_ns = time.time_ns()
        motions = {s: SegmentMotion(robot.segments[s], robot, epoch_ns) for s in segments}
        goals: list = []

        def first_measured(s, msg, now):
            """Hold the first measured position until a goal arrives."""
            motion = motions[s]
            if motion.hold is None and motion.motion is None:
                motion.hold = np.array(msg["position"])

        lead_ns, lag_ns = int(settings.goal_max_lead_s * 1e9), int(settings.max_age_s * 1e9)

        def check_goal(s: int, msg: dict) -> None:
            """Refuse a goal outside the workspace (eq. (9)); the goal as an array."""
            msg["goal"] = motions[s].check_goal(msg["position"])
            start, now = msg.get("start_stamp"), time.time_ns()
            if start is not None and not now - lag_ns <= start <= now + lead_ns:
                raise SchemaError("start_window", f"start_stamp {start} is {(start - now) * 1e-9:+.3f} s from now, "
                                                  f"outside [-max_age_s, +goal_max_lead_s] = "
                                                  f"[{-settings.max_age_s}, {settings.goal_max_lead_s}] s")

        # Polled once per tick on this thread: no thread wake-up per message.
        goals_in = svc.subscribe_segments("goal", segments, on_message=lambda s, msg, now: goals.append((s, msg)),
                                          poll=True, check=check_goal)
        # Only needed until every segment has a state to start from; drained every tick so that
        # nothing is dropped (the drops would be counted, and mean nothing).
        measured_in = svc.subscribe_segments("measured", segments, on_message=first_measured, poll=True,
                                             latest_only=True, joints=lambda s: robot.segments[s].n)
        out = {s: svc.publisher(keys.segment_key(robot.name, s, "desired"), "desired") for s in segments}
        svc.declare_alive()
        svc.make_realtime()
        schedule = PeriodicSchedule(ts, svc.stop)
        waiting: dict[int, dict] = {}
        retry_at: dict[int, int] = {}
        deferred: set[int] = set()
        for _, stamp in schedule:
            goals_in.poll()
            measured_in.poll()
            while goals:
                s, msg = goals.pop(0)
                waiting[s] = msg                           # the newest goal wins
            for s, msg in list(waiting.items()):
                if stamp < retry_at.get(s, 0):
                    continue
                # A goal starts at the first tick at or after its start_stamp, from the state of
                # that tick, never from one further ahead: the stream stays continuous whatever
                # the stamp says (within one period of the stamp; later counts as started late).
                if msg.get("start_stamp", stamp) > stamp:
                    continue
                motion = motions[s]
                start_ns = max(msg.get("start_stamp", stamp), stamp)
                try:
                    result, duration, detail = motion.start(msg["goal"], motion.t(start_ns),
                                                            msg.get("duration", 0.0), mode)
                except SchemaError as exc:                 # no state to start from (yet)
                    del waiting[s]
                    deferred.discard(s)
                    svc.stats.count("events", f"goal_refused_{exc.reason}")
                    svc.log.warning("segment %d: goal refused: %s", s, exc)
                    continue
                if result is ReplanResult.INVALID:         # a bad value: rejected, never retried
                    del waiting[s]
                    deferred.discard(s)
                    svc.stats.count("events", "goal_refused_invalid")
                    svc.log.warning("segment %d: goal refused: %s", s, detail)
                    continue
                if result is ReplanResult.INFEASIBLE:      # no feasible replan from this state yet
                    svc.stats.count("events", "replan_infeasible")
                    if s not in deferred:
                        deferred.add(s)
                        svc.stats.count("events", "replan_deferred")
                        svc.log.info("segment %d: replan deferred: %s", s, detail)
                    retry_at[s] = stamp + int(RETRY_S * 1e9)
                    continue
                del waiting[s]
                deferred.discard(s)
                if msg.get("start_stamp", stamp) < stamp - schedule.period_ns:
                    svc.stats.count("events", "goal_started_late")
                if "duration" in msg and duration > msg["duration"] * (1 + 1e-6):
                    svc.stats.count("events", "longer_than_planned")
                svc.stats.count("events", "goals_started")
                svc.log.info("segment %d: motion to %s over %.3f s", s, np.round(msg["goal"], 6).tolist(), duration)
            for s in segments:
                st = motions[s].state(motions[s].t(stamp))
                if st is not None:
                    out[s].put(stamp, position=st[0], velocity=st[1], acceleration=st[2])
            svc.stats.detail.update(cycles=schedule.cycles, late_cycles=schedule.late,
                                    skipped_cycles=schedule.skipped,
                                    max_lateness_ms=schedule.max_lateness_s * 1e3,
                                    moving=[s for s in segments if motions[s].motion is not None])
        svc.log.info("trajectory: stopped after %d cycles (%d late)", schedule.cycles, schedule.late)
    return 0
