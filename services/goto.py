"""``clarke goto``: ask the planner to move segments, goals in Clarke, arc or joint terms."""

from __future__ import annotations

import time

import msgpack
import numpy as np

from common import keys
from common.clarke import clarke_from_arc
from common.config import Settings
from common.errors import ClarkeError
from common.robot import RobotConfig

from .session import open_session


def _segment(robot: RobotConfig, value) -> int:
    try:
        s = int(value)
    except ValueError:
        raise ClarkeError(f"segment must be an integer, got {value!r}") from None
    if not 0 <= s < len(robot.segments):
        raise ClarkeError(f"segment {s} does not exist: robot {robot.name!r} has 0..{len(robot.segments) - 1}")
    return s


def _floats(values, what: str) -> list[float]:
    try:
        out = [float(v) for v in values]
    except ValueError:
        raise ClarkeError(f"{what} must be numbers, got {values}") from None
    if not np.isfinite(out).all():
        raise ClarkeError(f"{what} must be finite, got {values}")
    return out


def goals_from_args(robot: RobotConfig, clarke, arc, bend, joints) -> dict[int, list[float]]:
    """Convert every form of goal to Clarke coordinates [m] (eqs. (5), (9), (12))."""
    goals: dict[int, list[float]] = {}

    def add(s, g):
        """One segment's goal; a second goal for the same segment is an error."""
        if s in goals:
            raise ClarkeError(f"segment {s} has more than one goal")
        goals[s] = [float(g[0]), float(g[1])]

    for seg, re, im in clarke:
        add(_segment(robot, seg), _floats([re, im], "--clarke RE IM"))
    for seg, kappa, theta in arc:
        s = _segment(robot, seg)
        k, t = _floats([kappa, theta], "--arc KAPPA THETA")
        d = robot.segments[s]
        add(s, clarke_from_arc(k, t, d.reference_distance_m, d.length_m))
    for seg, phi, theta in bend:
        s = _segment(robot, seg)
        p, t = _floats([phi, theta], "--bend PHI THETA")
        r = p * robot.segments[s].reference_distance_m
        add(s, [r * np.cos(t), r * np.sin(t)])
    for item in joints:
        s = _segment(robot, item[0])
        n = robot.segments[s].n
        vals = _floats(item[1:], "--joints values")
        if len(vals) != n:
            raise ClarkeError(f"segment {s} has {n} joints, --joints gave {len(vals)} values")
        add(s, robot.segments[s].layout.clarke_from_joints(np.array(vals)))
    if not goals:
        raise ClarkeError("give at least one goal: --clarke, --arc, --bend or --joints")
    return goals


def goto(robot: RobotConfig, settings: Settings, clarke, arc, bend, joints, timeout_s: float = 2.0) -> dict:
    """Send one request to the planner and return its reply (``ok``, ``duration``, ...)."""
    goals = goals_from_args(robot, clarke, arc, bend, joints)
    request = msgpack.packb({"v": 1, "goals": {str(s): g for s, g in goals.items()}}, use_bin_type=True)
    key = keys.planner_request_key(robot.name)
    with open_session(settings, "operator", robot.name) as session:
        querier = session.declare_querier(key, timeout=timeout_s)
        try:
            # A fresh session learns the routes to queryables shortly after it opens.
            deadline = time.monotonic() + timeout_s
            while not querier.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            for reply in querier.get(payload=request):
                if reply.ok is not None:
                    answer = msgpack.unpackb(reply.ok.payload.to_bytes(), raw=False)
                    answer["goals"] = {str(s): g for s, g in goals.items()}
                    return answer
        finally:
            querier.undeclare()
    return {"ok": False, "error": f"no planner answered on {key} within {timeout_s} s "
                                  f"(is `clarke run planner` running and connected to {list(settings.zenoh_connect)}?)"}
