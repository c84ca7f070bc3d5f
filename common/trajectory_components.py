"""Exchangeable trajectory generators (issue 21): the interface, the built-ins, building and calling one.

A trajectory generator of one segment turns a state on the manifold and a goal into a motion
that ends at the goal at rest, within the joint limits. The paper's generator is eq. (18)
with the duration of eq. (17) (from rest); replanning from a moving state is the degree-7
polynomial of :mod:`common.replan`. The names external code calls:

- a generator is a class constructed as ``Class(context, **params)`` (``context``: the
  segment's :class:`~common.components.ControllerContext`, the same a controller gets) with
  ``plan(request) -> TrajectoryPlan``;
- ``request`` is a :class:`TrajectoryRequest`: the state at the start, ``position`` [m],
  ``velocity`` [m/s], ``acceleration`` [m/s^2] and ``jerk`` [m/s^3], each ``(re, im)``; the
  ``goal`` ``(re, im)`` [m]; ``start_time_s`` [s] on the host's clock; ``min_duration_s`` [s],
  the synchronized duration the planner asks for (the motion may take longer, never shorter);
- the answer is a :class:`TrajectoryPlan` ``(result, motion, detail)``, ``result`` a
  :class:`~common.replan.ReplanResult`: ``OK`` with a ``motion``; ``INFEASIBLE`` (no motion
  from this state yet: the host retries later); ``INVALID`` (a bad request: refused);
- a ``motion`` has ``state_at(t) -> (position, velocity, acceleration, jerk)`` for a time
  ``t`` [s] (each ``(re, im)``; at and after ``end_time_s`` the goal at rest), and the
  attributes ``end_time_s`` [s], ``duration_s`` [s] and ``goal`` ``(re, im)`` [m];
- optionally ``duration(request) -> (result, duration_s or None, detail)``: what ``plan`` would
  give, for a planner that only needs durations (the built-ins answer without building the
  polynomial; other generators are asked ``plan``).

The built-ins ``paper`` and ``exact`` are :func:`common.replan.replan` with the duration mode
of that name (eq. (17) with eqs. (19)-(21), or the exact joint-space extent); the default of a
segment is the robot file's ``framework.trajectory_mode``. Hosts (the trajectory service, the
planner service and ``clarke simulate``) call :func:`plan_motion`, :func:`plan_duration` and
:func:`state_of`, which check what a component returns and raise
:class:`~common.errors.ComponentError` (``raised``, ``shape``, ``non_finite``) naming segment and
component.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

from .component_loader import construct, load_class, number_pair, one_line, specs
from .components import ControllerContext, controller_context
from .errors import ComponentError
from .replan import ReplanInput, ReplanResult, replan, replan_duration


class TrajectoryRequest(NamedTuple):
    """A motion to plan for one segment: the state at ``start_time_s`` [s], the goal, the least duration [s].

    ``position`` [m], ``velocity`` [m/s], ``acceleration`` [m/s^2], ``jerk`` [m/s^3] and
    ``goal`` [m] are ``(re, im)`` each.
    """

    position: tuple[float, float]
    velocity: tuple[float, float]
    acceleration: tuple[float, float]
    jerk: tuple[float, float]
    goal: tuple[float, float]
    start_time_s: float = 0.0
    min_duration_s: float = 0.0


class TrajectoryPlan(NamedTuple):
    """A generator's answer: ``result`` (:class:`ReplanResult`), the motion on ``OK`` (else None), why not."""

    result: ReplanResult
    motion: Any
    detail: str = ""


# ------------------------------------------------------------------------------------------ built-ins

class _ReplanGenerator:
    """:func:`common.replan.replan` with one duration mode: eq. (18) from rest, degree 7 from a moving state."""

    mode = "exact"

    def __init__(self, context: ControllerContext):
        self.context = context
        self._where = f"segment {context.segment}: "

    def _input(self, request: TrajectoryRequest) -> ReplanInput:
        c = self.context
        return ReplanInput(request.position, request.velocity, request.acceleration, request.jerk, request.goal,
                           c.layout, c.v_max_m_s, c.a_max_m_s2, request.start_time_s, request.min_duration_s,
                           self.mode, where=self._where)

    def plan(self, request: TrajectoryRequest) -> TrajectoryPlan:
        """The shortest motion within the limits, at least ``min_duration_s`` long (:func:`replan`)."""
        return TrajectoryPlan(*replan(self._input(request)))

    def duration(self, request: TrajectoryRequest) -> tuple[ReplanResult, float | None, str]:
        """The duration :meth:`plan` would give, without building the polynomial (:func:`replan_duration`)."""
        return replan_duration(self._input(request))


class PaperTrajectory(_ReplanGenerator):
    """The paper's generator: eq. (18) with the duration of eq. (17) and the bounds of eqs. (19)-(21)."""

    mode = "paper"


class ExactTrajectory(_ReplanGenerator):
    """Eq. (18) with the shortest duration the exact joint-space extent of the motion allows."""

    mode = "exact"


# ------------------------------------------------------------------------------------------ the hosts' calls

@dataclass(frozen=True, eq=False)
class HostedTrajectory:
    """A built trajectory generator of one segment: its name (as written), the object, its context."""

    name: str
    component: Any
    context: ControllerContext


def trajectory_specs(robot, override: str | None = None):
    """The generator of every segment: ``override`` (``--trajectory``) > the segment's ``trajectory``
    table > ``[framework.trajectory]`` > ``framework.trajectory_mode`` (``paper`` or ``exact``)."""
    return specs(robot.trajectory, [seg.trajectory for seg in robot.segments], override,
                 robot.framework.trajectory_mode)


def build_trajectories(robot, segments=None, sample_time_s: float | None = None,
                       override: str | None = None) -> dict[int, HostedTrajectory]:
    """Load, check and construct the generator of each of ``segments`` (default all): ``{segment: hosted}``.

    Raises ConfigError, one line naming the segment, the component and what is wrong, before a
    host starts (:mod:`common.component_loader`).
    """
    all_specs = trajectory_specs(robot, override)
    out = {}
    for s in (range(len(robot.segments)) if segments is None else segments):
        spec, where = all_specs[s], f"segment {s}: "
        cls = load_class("trajectory", spec.name)
        context = controller_context(robot, s, sample_time_s)
        out[s] = HostedTrajectory(spec.name, construct("trajectory", cls, spec.name, context, spec.params, where),
                                  context)
    return out


def _where(hosted: HostedTrajectory) -> str:
    return f"segment {hosted.context.segment}: trajectory generator {hosted.name!r} "


def plan_motion(hosted: HostedTrajectory, request: TrajectoryRequest) -> TrajectoryPlan:
    """``hosted``'s ``plan(request)``, its answer checked.

    Raises ComponentError: ``raised`` (plan raised), ``shape`` (not a TrajectoryPlan-like
    ``(result, motion, detail)``, or an ``OK`` motion without ``state_at`` and ``end_time_s``),
    ``non_finite`` (an end time that is not a finite number).
    """
    try:
        answer = hosted.component.plan(request)
    except Exception as exc:  # noqa: BLE001 -- whatever a component raises is contained by its host
        raise ComponentError("raised", _where(hosted) + f"plan raised {type(exc).__name__}: {one_line(exc)}") from exc
    try:
        result, motion, detail = answer
    except (TypeError, ValueError):
        raise ComponentError("shape", _where(hosted) + f"plan returned {answer!r:.80}, not (result, motion, "
                                                       f"detail)") from None
    if not isinstance(result, ReplanResult):
        raise ComponentError("shape", _where(hosted) + f"plan returned result {result!r:.60}, not a ReplanResult")
    if result is not ReplanResult.OK:
        return TrajectoryPlan(result, None, str(detail))
    if not callable(getattr(motion, "state_at", None)):
        raise ComponentError("shape", _where(hosted) + f"plan returned OK with {motion!r:.60}, which has no state_at()")
    end = getattr(motion, "end_time_s", None)
    if isinstance(end, bool) or not isinstance(end, (int, float)):
        raise ComponentError("shape", _where(hosted) + f"motion.end_time_s is {end!r:.60}, not a number")
    if not math.isfinite(end):
        raise ComponentError("non_finite", _where(hosted) + f"motion.end_time_s is {end!r}")
    return TrajectoryPlan(result, motion, "")


def plan_duration(hosted: HostedTrajectory, request: TrajectoryRequest) -> tuple[ReplanResult, float | None, str]:
    """The duration [s] ``hosted`` would plan for ``request``: its ``duration()`` if it has one, else
    ``plan()``'s ``end_time_s - start_time_s``. Raises ComponentError like :func:`plan_motion`."""
    ask = getattr(hosted.component, "duration", None)
    if not callable(ask):
        plan = plan_motion(hosted, request)
        if plan.motion is None:
            return plan.result, None, plan.detail
        return plan.result, float(plan.motion.end_time_s) - float(request.start_time_s), ""
    try:
        result, duration, detail = ask(request)
    except Exception as exc:  # noqa: BLE001 -- contained like plan
        raise ComponentError("raised", _where(hosted) + f"duration raised {type(exc).__name__}: "
                                                        f"{one_line(exc)}") from exc
    if not isinstance(result, ReplanResult):
        raise ComponentError("shape", _where(hosted) + f"duration returned result {result!r:.60}")
    if result is ReplanResult.OK and (isinstance(duration, bool) or not isinstance(duration, (int, float))
                                      or not math.isfinite(duration) or duration < 0):
        raise ComponentError("non_finite", _where(hosted) + f"duration returned {duration!r:.60}")
    return result, (float(duration) if result is ReplanResult.OK else None), str(detail)


def state_of(hosted: HostedTrajectory, motion, t: float):
    """``motion.state_at(t)`` checked: ``(position, velocity, acceleration, jerk)``, each ``(re, im)`` floats.

    Raises ComponentError: ``raised``, ``shape`` (not four pairs of numbers) or ``non_finite``.
    """
    try:
        state = motion.state_at(t)
    except Exception as exc:  # noqa: BLE001 -- contained by the host
        raise ComponentError("raised", _where(hosted) + f"state_at raised {type(exc).__name__}: "
                                                        f"{one_line(exc)}") from exc
    try:
        p, v, a, j = state
    except (TypeError, ValueError):
        raise ComponentError("shape", _where(hosted) + f"state_at returned {state!r:.80}, not (p, v, a, j)") from None
    checked = [number_pair(x) for x in (p, v, a, j)]
    kinds = {kind for _, kind in checked if kind}
    if kinds:
        kind = "shape" if "shape" in kinds else "non_finite"
        raise ComponentError(kind, _where(hosted) + f"state_at({t!r}) returned {state!r:.120}")
    return tuple(pair for pair, _ in checked)


__all__ = ["TrajectoryRequest", "TrajectoryPlan", "PaperTrajectory", "ExactTrajectory", "HostedTrajectory",
           "build_trajectories", "trajectory_specs", "plan_motion", "plan_duration", "state_of"]
