"""Planner service: paths of synchronized goals for the served segments (Sec. III and VI).

Requests come from ``clarke goto`` and the Python client (a query on
``clarke/<robot>/planner/goto``) or, with ``planner_source = "sampler"``, from the service
itself after each ``planner_dwell_s`` rest, without goals. The robot's planner component
(:mod:`common.planner_components`: ``goto``, ``sampler``, or a lab's ``module:Class`` named in
``[framework.planner]`` or by ``planner_component``) turns a request and the segments' current
positions into a path of waypoints, or refuses it with a reason (``unreachable``,
``in_collision``, ``invalid``). It sees the current position of every segment the trajectory
services report, served or not. A planner that raises or returns something malformed refuses
the request (``component_error``), one slower than ``planner_budget_s`` (default 2 s) too
(``too_slow``); its plan time is the latency ``component_plan:<planner>``.

Synchronization: for every segment of the first waypoint the planner computes the shortest
duration its joint limits allow from its current desired state, asked of the trajectory service
when it plans (its ``trajectory/state`` queryable), with the segment's trajectory generator
(:func:`common.trajectory_components.plan_duration`, the same generator as the trajectory
service's), takes the longest, and publishes every goal with one ``start_stamp`` (now +
``planner_lead_s``) and that ``duration``. A goal the generator finds ``INVALID`` rejects the
request; one that is ``INFEASIBLE`` from the moving state gets the duration from rest at the
current position (the trajectory service defers it until a replan exists). Each later waypoint
is a leg from rest at the previous one: its goals are published with the start stamp at which
the previous leg ends (once that leg has started, so that the trajectory service holds one
waiting goal), and the segments follow the path point to point. A new request replaces the
legs not yet published.

Request (msgpack map): ``{"v": 1, "goals": {"<segment>": [re, im], ...}}``.
Reply: ``{"ok": true, "start_stamp": ns, "duration": s, "own_duration": {"<segment>": s},
"waypoints": k, "legs": [[start_stamp, duration], ...], "clearance_m": m or None}`` (``duration``:
the whole path's) or ``{"ok": false, "error": "...", "reason": "..."}``.
"""

from __future__ import annotations

import threading
import time

import msgpack
import numpy as np

from common import keys, schema
from common.config import Settings
from common.errors import ClarkeError, ComponentError
from common.planner_components import HostedPlanner, PlanRequest, Refusal, build_planner, plan_path
from common.replan import ReplanResult
from common.robot import RobotConfig
from common.trajectory_components import HostedTrajectory, TrajectoryRequest, build_trajectories, plan_duration

from .runtime import Service


#: How long a plan waits for the trajectory service's state replies [s].
STATE_QUERY_TIMEOUT_S = 0.5


class PlanRefused(ClarkeError):
    """A request the planner refuses: ``reason`` (a planner's, or ``component_error``, ``too_slow``) and why."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


class Planner:
    """Turns requests into paths (the planner component) and paths into synchronized goal messages."""

    def __init__(self, svc: Service, robot: RobotConfig, settings: Settings, segments: list[int],
                 planner: HostedPlanner, generators: dict[int, HostedTrajectory]):
        self.svc, self.robot, self.settings, self.segments = svc, robot, settings, segments
        self.planner, self.generators = planner, generators
        self.out = {s: svc.publisher(keys.segment_key(robot.name, s, "goal"), "goal") for s in segments}
        self.lock = threading.Lock()
        self.busy_until_ns = 0
        self._states: dict[int, tuple] = {}
        #: Legs of the current path not yet published: (publish at [ns], start stamp [ns], duration [s], goals).
        self.pending: list[tuple[int, int, float, dict]] = []

    def fetch_states(self) -> None:
        """Ask the trajectory service(s) for the served segments' latest desired states.

        On demand, once per plan: a stream of every ``desired`` and ``measured`` message cost
        the planner about 9% of a core at 100 Hz x 4 segments, for a state it reads only when
        it plans. Each segment's state is a ``desired`` message, validated by
        :func:`common.schema.decode`; a malformed reply is counted (``rejected.state_reply``)
        and not used.
        """
        states: dict[int, tuple] = {}
        for reply in self.svc.session.get(keys.trajectory_state_key(self.robot.name),
                                          timeout=STATE_QUERY_TIMEOUT_S):
            if reply.ok is None:
                continue
            try:
                for k, payload in msgpack.unpackb(reply.ok.payload.to_bytes(), raw=False)["segments"].items():
                    m = schema.decode("desired", payload)          # the rules of a desired message
                    states[int(k)] = (m["stamp"], *(np.array(m[f]) for f in ("position", "velocity", "acceleration")))
            except Exception:  # anything malformed: counted, not used
                self.svc.stats.count("rejected", "state_reply")
        self._states = states

    def state(self, s: int):
        """The segment's current state for a replan: the trajectory service's latest desired
        state (of the last :meth:`fetch_states`), if fresh."""
        got = self._states.get(s)
        if got is None:
            raise ClarkeError(f"segment {s}: no desired state from the trajectory service (is it running and "
                              f"has it a measurement yet?)")
        stamp, p, v, a = got
        age_s = (time.time_ns() - stamp) * 1e-9
        if age_s > self.settings.desired_timeout_s * 5:
            raise ClarkeError(f"segment {s}: the trajectory service's desired state is {age_s:.2f} s old")
        return p, v, a

    def plan(self, goals: dict[int, np.ndarray] | None) -> dict:
        """Plan a path to ``goals`` (None: the planner chooses), one plan at a time; the reply for the requester."""
        with self.lock:  # query callbacks and the sampler loop may plan at once
            return self._plan(goals)

    def _duration(self, s: int, p, v, a, goal) -> float:
        """Segment ``s``'s shortest duration [s] from state (p, v, a) to ``goal`` with its generator."""
        t_user = self.robot.framework.t_user_s
        pair = lambda x: (float(x[0]), float(x[1]))  # noqa: E731
        zero = (0.0, 0.0)
        request = TrajectoryRequest(pair(p), pair(v), pair(a), zero, pair(goal), 0.0, t_user)
        try:
            result, duration, detail = plan_duration(self.generators[s], request)
            if result is ReplanResult.INFEASIBLE:
                # No replan from this moving state: the trajectory service defers the goal
                # until one exists; plan with the duration from rest at the current position
                # (eq. (17) for the built-ins).
                self.svc.stats.count("events", "replan_infeasible")
                result, duration, detail = plan_duration(self.generators[s], request._replace(velocity=zero,
                                                                                              acceleration=zero))
        except ComponentError as exc:
            self._component_error(exc)
            raise PlanRefused("component_error", exc.detail) from None
        if result is not ReplanResult.OK:          # INVALID: a bad goal, rejected
            raise PlanRefused("invalid", detail)
        return duration

    def _component_error(self, exc: ComponentError) -> None:
        self.svc.stats.count("events", "component_error")
        self.svc.stats.count("events", f"component_error:{exc.kind}")
        self.svc.log.warning("%s: request refused (%s)", exc.detail, exc.kind, extra={"log_kind": ("component", exc.kind)})

    def _path(self, goals: dict[int, np.ndarray] | None):
        """The planner component's path for ``goals`` from the fetched states, contained and timed."""
        positions = {}                                 # every segment the trajectory services report
        for s in sorted(self._states):
            try:
                positions[s] = tuple(float(x) for x in self.state(s)[0])
            except ClarkeError:                        # no fresh state: the planner does not see the segment
                pass
        if goals is not None:
            for s in goals:
                if s not in self.segments:
                    raise PlanRefused("invalid", f"segment {s} is not served by this planner (serves {self.segments})")
        request = PlanRequest(None if goals is None else {s: (float(g[0]), float(g[1])) for s, g in goals.items()},
                              positions)
        t0 = time.perf_counter()
        try:
            path = plan_path(self.planner, request)
        except ComponentError as exc:
            self._component_error(exc)
            raise PlanRefused("component_error", exc.detail) from None
        finally:
            took = time.perf_counter() - t0
            self.svc.stats.latency(f"component_plan:{self.planner.name}", took)
        if took > self.settings.planner_budget_s:
            detail = (f"planner {self.planner.name!r} took {took:.3g} s, over planner_budget_s = "
                      f"{self.settings.planner_budget_s:.3g} s")
            self._component_error(ComponentError("too_slow", detail))
            raise PlanRefused("too_slow", detail)
        if isinstance(path, Refusal):
            raise PlanRefused(path.reason, path.detail)
        return path

    def _plan(self, goals: dict[int, np.ndarray] | None) -> dict:
        if goals is not None and not goals:
            raise PlanRefused("invalid", "the request names no segment")
        self.fetch_states()
        path = self._path(goals)
        first = path.waypoints[0]
        own = {}
        for s, g in first.items():
            p, v, a = self.state(s)
            own[s] = self._duration(s, p, v, a, g)
        zero = (0.0, 0.0)
        legs = [max(own.values())]
        for before, wp in zip(path.waypoints, path.waypoints[1:]):   # from rest at the previous waypoint
            legs.append(max(self._duration(s, before[s], zero, zero, g) for s, g in wp.items()))
        start = time.time_ns() + int(self.settings.planner_lead_s * 1e9)
        starts = [start]
        for d in legs[:-1]:
            starts.append(starts[-1] + int(d * 1e9))
        for s, g in first.items():
            self.out[s].put(position=g, start_stamp=start, duration=legs[0])
        # Each later leg is published once the one before it has started (the trajectory service
        # then holds it as its one waiting goal), and at most half the goal lead ahead of its start.
        lead_ns = int(self.settings.goal_max_lead_s * 0.5e9)
        self.pending = [(max(starts[k - 1] + int(0.1e9), starts[k] - lead_ns), starts[k], legs[k], path.waypoints[k])
                        for k in range(1, len(legs))]
        self.busy_until_ns = starts[-1] + int(legs[-1] * 1e9)
        total = (self.busy_until_ns - start) * 1e-9
        self.svc.log.info("planned %s over %.3f s in %d waypoint(s) (own %s)", sorted(first), total,
                          len(path.waypoints), {s: round(t, 3) for s, t in own.items()})
        return {"ok": True, "start_stamp": start, "duration": total,
                "own_duration": {str(s): t for s, t in own.items()}, "waypoints": len(path.waypoints),
                "legs": [[st, d] for st, d in zip(starts, legs)], "clearance_m": path.clearance_m}

    def publish_due(self, now_ns: int) -> None:
        """Publish the pending legs that are due at ``now_ns`` (called by the service's loop)."""
        with self.lock:
            while self.pending and self.pending[0][0] <= now_ns:
                _, start, duration, goals = self.pending.pop(0)
                for s, g in goals.items():
                    self.out[s].put(position=g, start_stamp=start, duration=duration)
                self.svc.stats.count("events", "path_legs_published")

    def on_query(self, query) -> None:
        """Answer one goto request (always: ok with the duration, or the error)."""
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            req = msgpack.unpackb(payload, raw=False)
            if not isinstance(req, dict) or req.get("v") != 1 or not isinstance(req.get("goals"), dict):
                raise ClarkeError('request must be a map {"v": 1, "goals": {"<segment>": [re, im]}}')
            goals = {}
            for k, vec in req["goals"].items():
                try:
                    s = int(k)
                    g = np.array([float(vec[0]), float(vec[1])]) if len(vec) == 2 else None
                except (TypeError, ValueError):
                    g = None
                if g is None or isinstance(k, bool):
                    raise ClarkeError(f"goal {k!r}: {vec!r} is not segment -> [re, im]")
                goals[s] = g
            reply = self.plan(goals)
            self.svc.stats.count("events", "requests_planned")
        except (ClarkeError, ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
            self.svc.stats.count("rejected", "request")
            reply = {"ok": False, "error": str(exc), "reason": getattr(exc, "reason", "invalid")}
        except Exception as exc:  # never let a query kill the callback thread
            self.svc.log_exception_limited("planning a request")
            self.svc.stats.count("rejected", "internal")
            reply = {"ok": False, "error": f"internal error: {exc}"}
        query.reply(keys.planner_request_key(self.robot.name), msgpack.packb(reply, use_bin_type=True))


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the planner: goto requests (and the sampler, if chosen) to synchronized goals."""
    segments = settings.segment_indices(len(robot.segments))
    ts = settings.sample_time_for(robot)
    sampling = settings.planner_source == "sampler"
    # Built and checked before the session opens: a bad component is one line and exit 2.
    hosted = build_planner(robot, segments, ts, settings.planner_component or None, settings.planner_seed, sampling)
    generators = build_trajectories(robot, segments, ts, settings.trajectory_component or None)
    with Service("planner", robot, settings, segments) as svc:
        planner = Planner(svc, robot, settings, segments, hosted, generators)
        svc.stats.detail["planner"] = hosted.name
        svc.queryable(keys.planner_request_key(robot.name), planner.on_query)
        svc.declare_alive()
        while not svc.stop.wait(0.02):
            planner.publish_due(time.time_ns())
            if not sampling:
                continue
            if time.time_ns() < planner.busy_until_ns + int(settings.planner_dwell_s * 1e9):
                continue
            try:
                planner.plan(None)
            except ClarkeError as exc:  # no state yet: try again shortly
                svc.stats.status = f"waiting: {exc}"
                planner.busy_until_ns = time.time_ns() - int(settings.planner_dwell_s * 1e9) + int(0.2e9)
                continue
            svc.stats.status = "ok"
    return 0


__all__ = ["Planner", "main"]
