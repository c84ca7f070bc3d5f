"""``clarke goto``: ask the planner to move segments, goals in Clarke, arc or joint terms."""

from __future__ import annotations

import time
from typing import NamedTuple

import msgpack
import numpy as np

from common import keys
from common.clarke import clarke_from_arc
from common.config import Settings
from common.errors import ClarkeError
from common.robot import RobotConfig

from .session import open_session


class GoalNames(NamedTuple):
    """How the forms of a goal are called in messages: by the command line's flags, or by the
    client's keyword arguments (:data:`CLI_NAMES`, ``clarke.client``)."""

    clarke: str = "--clarke RE IM"
    arc: str = "--arc KAPPA THETA"
    bend: str = "--bend PHI THETA"
    joints: str = "--joints"
    project: str = "--project"
    goals: str = "--clarke, --arc, --bend or --joints"


#: The command line's names (``clarke goto``).
CLI_NAMES = GoalNames()


def _segment(robot: RobotConfig, value) -> int:
    try:
        s = int(value)
    except (TypeError, ValueError):
        raise ClarkeError(f"segment must be an integer, got {value!r}") from None
    if not 0 <= s < len(robot.segments):
        raise ClarkeError(f"segment {s} does not exist: robot {robot.name!r} has 0..{len(robot.segments) - 1}")
    return s


def _floats(values, what: str) -> list[float]:
    try:
        out = [float(v) for v in values]
    except (TypeError, ValueError):
        raise ClarkeError(f"{what} must be numbers, got {values}") from None
    if not np.isfinite(out).all():
        raise ClarkeError(f"{what} must be finite, got {values}")
    return out


#: Joint values given to ``--joints`` may sum to this much [m] (1 um, far below the sensor
#: noise): rounding of printed values, not a different goal.
JOINTS_TOLERANCE_M = 1e-6


def joint_goal(robot: RobotConfig, s: int, values: list[float], project: bool = False, say=None,
               names: GoalNames = CLI_NAMES) -> np.ndarray:
    """Segment ``s``'s goal in Clarke coordinates from its joint values [m] (eq. (5)).

    The joint values of a displacement-actuated segment sum to zero (with equally spaced joints
    at one distance, eq. (1); in general, to the sum of the valid values nearest to them). Values
    that do not (by more than :data:`JOINTS_TOLERANCE_M`) are refused with a ClarkeError naming their sum,
    unless ``project``: then they are encoded anyway (eq. (5), the least-squares fit, which
    drops the sum) and ``say`` gets a line naming the sum and the values the goal stands for.
    Values that sum to zero but are no decoded Clarke coordinates (a segment of more than three
    joints has only two degrees of freedom) are encoded likewise, and ``say`` gets that line too.
    ``names``: what the messages call the joint goal and the projection (:class:`GoalNames`).
    """
    layout = robot.segments[s].layout
    rho = np.array(values, dtype=float)
    clarke = layout.clarke_from_joints(rho)
    nearest = layout.joints_from_clarke(clarke)
    total, valid = float(rho.sum()), float(nearest.sum())
    near = " ".join(f"{x:.6g}" for x in nearest)
    off_mm = float(np.abs(rho - nearest).max()) * 1e3
    if abs(total - valid) > JOINTS_TOLERANCE_M:
        should = "0" if abs(valid) <= JOINTS_TOLERANCE_M else f"{valid:.6g} m (the sum of the nearest valid values)"
        if not project:
            raise ClarkeError(f"{names.joints} for segment {s}: {' '.join(f'{x:g}' for x in rho)} sum to "
                              f"{total:.6g} m, not {should} (the joint values of a segment are displacements that "
                              f"sum to zero); add {names.project} to move to the nearest valid values, {near}")
        if say is not None:
            say(f"goto: {names.joints} for segment {s} sum to {total:.6g} m, not {should}: projected to {near} "
                f"(moved up to {off_mm:.3g} mm)")
    elif off_mm > JOINTS_TOLERANCE_M * 1e3 and say is not None:
        say(f"goto: {names.joints} for segment {s} are not reachable exactly by its {layout.n} joints (two degrees of "
            f"freedom): the goal is the nearest, {near} (up to {off_mm:.3g} mm away)")
    return clarke


def goals_from_args(robot: RobotConfig, clarke, arc, bend, joints, project: bool = False,
                    say=None, names: GoalNames = CLI_NAMES) -> dict[int, list[float]]:
    """Convert every form of goal to Clarke coordinates [m] (eqs. (5), (9), (12)).

    ``clarke``, ``arc``, ``bend``: items ``(segment, a, b)`` (RE IM [m]; KAPPA [1/m] THETA [rad];
    PHI THETA [rad]); ``joints``: items ``(segment, j1, ..., jn)`` [m]. Values may be strings
    (the command line's) or numbers. ``project``, ``say``: for joint values that are not a
    displacement of the segment (see :func:`joint_goal`). ``names``: what the messages call each form.
    """
    goals: dict[int, list[float]] = {}

    def add(s, g):
        """One segment's goal; a second goal for the same segment is an error."""
        if s in goals:
            raise ClarkeError(f"segment {s} has more than one goal")
        goals[s] = [float(g[0]), float(g[1])]

    for seg, re, im in clarke:
        add(_segment(robot, seg), _floats([re, im], names.clarke))
    for seg, kappa, theta in arc:
        s = _segment(robot, seg)
        k, t = _floats([kappa, theta], names.arc)
        d = robot.segments[s]
        add(s, clarke_from_arc(k, t, d.reference_distance_m, d.length_m))
    for seg, phi, theta in bend:
        s = _segment(robot, seg)
        p, t = _floats([phi, theta], names.bend)
        r = p * robot.segments[s].reference_distance_m
        add(s, [r * np.cos(t), r * np.sin(t)])
    for item in joints:
        s = _segment(robot, item[0])
        n = robot.segments[s].n
        vals = _floats(item[1:], f"{names.joints} values")
        if len(vals) != n:
            raise ClarkeError(f"segment {s} has {n} joints, {names.joints} gave {len(vals)} values")
        add(s, joint_goal(robot, s, vals, project, say, names))
    if not goals:
        raise ClarkeError(f"give at least one goal: {names.goals}")
    return goals


def ask_on(session, key: str, payload: bytes, timeout_s: float) -> dict | None:
    """One query on an open session: the first answer (a msgpack map), or None if nobody answered
    within ``timeout_s`` [s]."""
    querier = session.declare_querier(key, timeout=timeout_s)
    try:
        # A fresh session learns the routes to queryables shortly after it opens.
        deadline = time.monotonic() + timeout_s
        while not querier.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        for reply in querier.get(payload=payload):
            if reply.ok is not None:
                return msgpack.unpackb(reply.ok.payload.to_bytes(), raw=False)
    finally:
        querier.undeclare()
    return None


def ask(settings: Settings, robot: RobotConfig, key: str, payload: bytes, timeout_s: float) -> dict | None:
    """One query as the operator on a session of its own: the first answer (a msgpack map), or None."""
    with open_session(settings, "operator", robot.name) as session:
        return ask_on(session, key, payload, timeout_s)


def request_goals(session, robot: RobotConfig, settings: Settings, goals: dict[int, list[float]],
                  timeout_s: float = 2.0) -> dict:
    """Ask the planner on ``session`` to move to ``goals`` (segment -> Clarke coordinates [m]).

    Returns its reply (``ok``, ``start_stamp`` [ns], ``duration`` [s], ``own_duration``, or
    ``error``) with the ``goals`` sent; when no planner answered within ``timeout_s`` [s], a reply
    ``ok: false`` whose ``error`` says so. The planner's admission decides; nothing here does.
    """
    sent = {str(s): [float(g[0]), float(g[1])] for s, g in goals.items()}
    request = msgpack.packb({"v": 1, "goals": sent}, use_bin_type=True)
    key = keys.planner_request_key(robot.name)
    answer = ask_on(session, key, request, timeout_s)
    if answer is not None:
        answer["goals"] = sent
        return answer
    return {"ok": False, "error": f"no planner answered on {key} within {timeout_s} s "
                                  f"(is `clarke run planner` running and connected to {list(settings.zenoh_connect)}?)"}


def goto(robot: RobotConfig, settings: Settings, clarke, arc, bend, joints, timeout_s: float = 2.0,
         project: bool = False, say=None) -> dict:
    """Send one request to the planner on a session of its own and return its reply (``ok``, ``duration``, ...).

    The goals of :func:`goals_from_args`, sent by :func:`request_goals` (what ``clarke.Robot.goto``
    does on its session). ``project``, ``say``: for ``--joints`` that are not a displacement (:func:`joint_goal`).
    """
    goals = goals_from_args(robot, clarke, arc, bend, joints, project, say)
    with open_session(settings, "operator", robot.name) as session:
        return request_goals(session, robot, settings, goals, timeout_s)


def reset_faults(robot: RobotConfig, settings: Settings, timeout_s: float = 10.0) -> dict:
    """Ask the CANopen bridge to clear its drives' faults and enable them again (clarke reset-faults)."""
    key = keys.reset_faults_key(robot.name)
    answer = ask(settings, robot, key, msgpack.packb({"v": 1}, use_bin_type=True), timeout_s)
    if answer is not None:
        return answer
    return {"ok": False, "error": f"no bridge answered on {key} within {timeout_s} s (is the bridge running "
                                  f"with bus_protocol = canopen and connected to {list(settings.zenoh_connect)}?)"}
