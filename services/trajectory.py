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

The goal state machine is pure and unit-tested (:class:`common.goal_schedule.GoalSchedule`);
this module keeps the Zenoh wiring, the arrival checks and the schedule.
"""

from __future__ import annotations

import time

import msgpack

from common import keys
from common.config import Settings
from common.errors import SchemaError
from common.goal_schedule import RETRY_S, GoalSchedule, SegmentMotion, Tick
from common.robot import RobotConfig
from common.trajectory_components import build_trajectories

from .runtime import Service
from .schedule import PeriodicSchedule

__all__ = ["RETRY_S", "SegmentMotion", "main"]   # SegmentMotion and RETRY_S live in common.goal_schedule


def _goal_checker(motions: dict[int, SegmentMotion], settings: Settings):
    """The arrival check of a goal: the workspace (eq. (9)) and the start window of its stamp."""
    lead_ns, lag_ns = int(settings.goal_max_lead_s * 1e9), int(settings.max_age_s * 1e9)

    def check_goal(s: int, msg: dict) -> None:
        """Refuse a goal outside the workspace (eq. (9)) or the start window; ``msg["goal"]`` the goal as an array."""
        msg["goal"] = motions[s].check_goal(msg["position"])
        start, now = msg.get("start_stamp"), time.time_ns()
        if start is not None and not now - lag_ns <= start <= now + lead_ns:
            raise SchemaError("start_window", f"start_stamp {start} is {(start - now) * 1e-9:+.3f} s from now, "
                                              f"outside [-max_age_s, +goal_max_lead_s] = "
                                              f"[{-settings.max_age_s}, {settings.goal_max_lead_s}] s")
    return check_goal


def _publish_tick(svc: Service, tick: Tick, out: dict, stamp: int, motions: dict[int, SegmentMotion]) -> None:
    """Count the tick's events, write its log lines, record the generators' plan times and publish
    the desired states, each with the ``goal_seq`` of the goal it follows (none before the first goal)."""
    for event in tick.events:
        svc.stats.count("events", event)
    for level, text in tick.log:
        getattr(svc.log, level)("%s", text)
    for name, seconds in tick.plan_times:
        svc.stats.latency(f"component_plan:{name}", seconds)
    for s, (position, velocity, acceleration) in tick.desired.items():
        out[s].put(stamp, position=position, velocity=velocity, acceleration=acceleration,
                   goal_seq=motions[s].goal_seq)


def _state_server(svc: Service, robot: RobotConfig, out: dict):
    """The ``trajectory/state`` queryable: every served segment's latest desired message.

    Reply (msgpack map): ``{"v": 1, "segments": {"<segment>": <desired payload>}}``, each value
    the bytes last published on that segment's ``desired`` key (the segments with none yet
    left out). The request's payload is not read. The planner asks when it plans, instead of
    receiving every ``desired`` and ``measured`` message (600 a second for four segments at
    100 Hz).
    """
    key = keys.trajectory_state_key(robot.name)

    def on_query(query) -> None:
        try:
            states = {str(s): o.last for s, o in out.items() if o.last is not None}
            svc.stats.count("events", "state_query")
            query.reply(key, msgpack.packb({"v": 1, "segments": states}, use_bin_type=True))
        except Exception:  # never let a query kill the callback thread
            svc.log_exception_limited("answering a state query")
            svc.stats.count("rejected", "internal")
    return key, on_query


def _update_detail(svc: Service, schedule: PeriodicSchedule, goals: GoalSchedule) -> None:
    """The schedule's figures and the moving segments in the service's stats; the status names the
    segments whose generator failed last (``component_error:<segments>:<component>``)."""
    svc.stats.detail.update(cycles=schedule.cycles, late_cycles=schedule.late, skipped_cycles=schedule.skipped,
                            max_lateness_ms=schedule.max_lateness_s * 1e3, moving=goals.moving())
    by_name: dict[str, list[int]] = {}
    for s, name in goals.failed.items():
        by_name.setdefault(name, []).append(s)
    svc.stats.status = " ".join(f"component_error:{keys.compact_segments(sorted(segs))}:{name}"
                                for name, segs in sorted(by_name.items())) or "ok"


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the trajectory generator (eq. (18), replanning) on its absolute schedule until stopped."""
    segments = settings.segment_indices(len(robot.segments))
    ts = settings.sample_time_for(robot)
    # Built and checked before the session opens: a bad component is one line and exit 2.
    generators = build_trajectories(robot, segments, ts, settings.trajectory_component or None)
    with Service("trajectory", robot, settings, segments) as svc:
        epoch_ns = time.time_ns()
        motions = {s: SegmentMotion(robot.segments[s], robot, epoch_ns, generators[s]) for s in segments}
        svc.stats.detail["trajectories"] = {str(s): g.name for s, g in generators.items()}
        schedule = PeriodicSchedule(ts, svc.stop)        # its clock starts at the first tick
        goals = GoalSchedule(motions, schedule.period_ns, RETRY_S)
        arrived: list = []
        # Polled once per tick on this thread: no thread wake-up per message.
        goals_in = svc.subscribe_segments("goal", segments, on_message=lambda s, msg, now: arrived.append((s, msg)),
                                          poll=True, check=_goal_checker(motions, settings))
        # Only needed until every segment has a state to start from; drained every tick so that
        # nothing is dropped (the drops would be counted, and mean nothing). Until a goal arrives
        # the first measured position is held.
        measured_in = svc.subscribe_segments("measured", segments, poll=True, latest_only=True,
                                             on_message=lambda s, msg, now: goals.seed(s, msg["position"]),
                                             joints=lambda s: robot.segments[s].n)
        out = {s: svc.publisher(keys.segment_key(robot.name, s, "desired"), "desired") for s in segments}
        svc.queryable(*_state_server(svc, robot, out))
        svc.declare_alive()
        svc.make_realtime()
        for _, stamp in schedule:
            goals_in.poll()
            measured_in.poll()
            while arrived:
                goals.submit(*arrived.pop(0))              # the newest goal wins
            _publish_tick(svc, goals.tick(stamp), out, stamp, motions)
            _update_detail(svc, schedule, goals)
        svc.log.info("trajectory: stopped after %d cycles (%d late)", schedule.cycles, schedule.late)
    return 0
