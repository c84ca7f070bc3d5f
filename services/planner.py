"""Planner service: goals for the served segments, synchronized (Sec. III and VI).

Goals come from ``clarke goto`` (a query on ``clarke/<robot>/planner/goto``) or, with
``planner_source = "sampler"``, from the Sec. III sampler with the robot's ``phi_max`` and
``theta_max`` (Table I), one new motion after each ``planner_dwell_s`` rest.

Synchronization: for every segment of a request the planner computes the shortest duration
its joint limits allow from its current desired state, asked of the trajectory service when it
plans (its ``trajectory/state`` queryable) (the same computation as the trajectory
service, :func:`common.replan.replan_duration`, without building the trajectory), takes the
longest, and publishes every goal with one ``start_stamp`` (now + ``planner_lead_s``) and that
``duration``. A goal the replan finds ``INVALID`` (not finite, beyond ``phi_max``) rejects the
request; one that is ``INFEASIBLE`` from the moving state gets the duration from rest at the
current position (the trajectory service defers it until a replan exists).

Request (msgpack map): ``{"v": 1, "goals": {"<segment>": [re, im], ...}}``.
Reply: ``{"ok": true, "start_stamp": ns, "duration": s, "own_duration": {"<segment>": s}}`` or
``{"ok": false, "error": "..."}``.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import msgpack
import numpy as np

from common import keys, schema
from common.clarke import workspace_excess
from common.config import Settings
from common.errors import ClarkeError
from common.replan import ReplanInput, ReplanResult, replan_duration
from common.robot import RobotConfig
from common.sampler import sample_clarke

from .runtime import Service


#: How long a plan waits for the trajectory service's state replies [s].
STATE_QUERY_TIMEOUT_S = 0.5


class Planner:
    """Turns goal requests into synchronized goal messages."""

    def __init__(self, svc: Service, robot: RobotConfig, settings: Settings, segments: list[int]):
        self.svc, self.robot, self.settings, self.segments = svc, robot, settings, segments
        self.out = {s: svc.publisher(keys.segment_key(robot.name, s, "goal"), "goal") for s in segments}
        self.lock = threading.Lock()
        self.busy_until_ns = 0
        self._states: dict[int, tuple] = {}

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

    def plan(self, goals: dict[int, np.ndarray]) -> dict:
        """Plan synchronized goals (one plan at a time); the reply for the requester."""
        with self.lock:  # query callbacks and the sampler loop may plan at once
            return self._plan(goals)

    def _plan(self, goals: dict[int, np.ndarray]) -> dict:
        fw = self.robot.framework
        self.fetch_states()
        own = {}
        for s, g in goals.items():
            if s not in self.segments:
                raise ClarkeError(f"segment {s} is not served by this planner (serves {self.segments})")
            seg = self.robot.segments[s]
            phi = workspace_excess(g, seg.reference_distance_m, fw.phi_max_rad)
            if phi is not None:     # a bad goal is refused as such, whatever the state
                raise ClarkeError(f"segment {s}: goal bends {phi:.3f} rad, beyond phi_max = {fw.phi_max_rad:.3f} rad")
            p, v, a = self.state(s)
            inp = ReplanInput(p, v, a, np.zeros(2), g, seg.layout, fw.v_max_m_s, fw.a_max_m_s2,
                              min_duration_s=fw.t_user_s, mode=fw.trajectory_mode, phi_max_rad=fw.phi_max_rad,
                              where=f"segment {s}: ")
            result, own[s], detail = replan_duration(inp)
            if result is ReplanResult.INFEASIBLE:
                # No replan from this moving state: the trajectory service defers the goal
                # until one exists; plan with the duration from rest at the current position
                # (eq. (17), which replan_duration gives from rest).
                self.svc.stats.count("events", "replan_infeasible")
                zero = np.zeros(2)
                result, own[s], detail = replan_duration(dataclasses.replace(inp, v0=zero, a0=zero))
            if result is not ReplanResult.OK:          # INVALID: a bad goal, rejected
                raise ClarkeError(detail)
        if not own:
            raise ClarkeError("the request names no segment")
        duration = max(own.values())
        start = time.time_ns() + int(self.settings.planner_lead_s * 1e9)
        for s, g in goals.items():
            self.out[s].put(position=g, start_stamp=start, duration=duration)
        self.busy_until_ns = start + int(duration * 1e9)
        self.svc.log.info("planned %s over %.3f s (own %s)", sorted(goals), duration,
                          {s: round(t, 3) for s, t in own.items()})
        return {"ok": True, "start_stamp": start, "duration": duration,
                "own_duration": {str(s): t for s, t in own.items()}}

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
            reply = {"ok": False, "error": str(exc)}
        except Exception as exc:  # never let a query kill the callback thread
            self.svc.log_exception_limited("planning a request")
            self.svc.stats.count("rejected", "internal")
            reply = {"ok": False, "error": f"internal error: {exc}"}
        query.reply(keys.planner_request_key(self.robot.name), msgpack.packb(reply, use_bin_type=True))


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the planner: goto requests (and the sampler, if chosen) to synchronized goals."""
    segments = settings.segment_indices(len(robot.segments))
    fw = robot.framework
    with Service("planner", robot, settings, segments) as svc:
        planner = Planner(svc, robot, settings, segments)
        svc.queryable(keys.planner_request_key(robot.name), planner.on_query)
        svc.declare_alive()
        rng = np.random.default_rng(settings.planner_seed)
        while not svc.stop.wait(0.05):
            if settings.planner_source != "sampler":
                continue
            if time.time_ns() < planner.busy_until_ns + int(settings.planner_dwell_s * 1e9):
                continue
            goals = {s: sample_clarke(rng, (), phi_max=fw.phi_max_rad, theta_max=fw.theta_max_rad,
                                      distance_m=robot.segments[s].reference_distance_m) for s in segments}
            try:
                planner.plan(goals)
            except ClarkeError as exc:  # no state yet: try again shortly
                svc.stats.status = f"waiting: {exc}"
                planner.busy_until_ns = time.time_ns() - int(settings.planner_dwell_s * 1e9) + int(0.2e9)
                continue
            svc.stats.status = "ok"
    return 0


__all__ = ["Planner", "main"]
