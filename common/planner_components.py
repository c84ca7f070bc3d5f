"""Exchangeable planners (issue 21): the interface, the built-ins, building and calling one.

A planner is robot-wide: a task planner sees every segment, because the segments below fix
each segment's base. From a request (the goals, or none for a sampling planner) and the current
state of the served segments it returns a path of synchronized waypoints on the manifold, or a
refusal with a reason. The trajectory side follows a path point to point: each waypoint is a
synchronized goal of every segment it names, started when the previous one has been reached
(each leg at rest to rest, eq. (18), so the path between two waypoints is the straight line of
Clarke coordinates that eq. (18) interpolates). The names external code calls:

- a planner is a class constructed as ``Class(context, **params)`` (``context``: a
  :class:`PlannerContext`) with ``plan(request) -> Path | Refusal``;
- ``request`` is a :class:`PlanRequest`: ``goals``, ``{segment: (re, im)}`` [m] or None (a
  sampling planner chooses), and ``positions``, the current desired position of every served
  segment, ``{segment: (re, im)}`` [m];
- a :class:`Path` is ``waypoints``, a list of ``{segment: (re, im)}`` [m], each naming the
  same segments, the last one the goal, plus an optional ``clearance_m`` [m] the planner
  guarantees (or None);
- a :class:`Refusal` is ``reason``, one of :data:`REFUSAL_REASONS` (``unreachable``,
  ``in_collision``, ``invalid``), and ``detail``, one line for the user.

The built-ins are ``goto`` (the request's goals as one waypoint) and ``sampler`` (the Sec. III
sampler when the request has no goals; given goals, as ``goto``). The hosts (the planner
service and ``clarke simulate``) call :func:`plan_path`, which checks the answer and raises
:class:`~common.errors.ComponentError` (``raised``, ``shape``, ``non_finite``) naming the
planner; a planner that takes longer than the host's budget is refused by the host.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from .clarke import workspace_excess
from .component_loader import construct, load_class, number_pair, one_line, specs
from .errors import ComponentError
from .sampler import sample_clarke

#: Why a planner may refuse: the goal cannot be reached (workspace, no path), lies in an
#: obstacle, or the request is malformed.
REFUSAL_REASONS = ("unreachable", "in_collision", "invalid")
#: More waypoints than this is not a path a robot should follow (a planner's bug).
MAX_WAYPOINTS = 10_000


@dataclass(frozen=True, eq=False)
class PlannerContext:
    """What a planner may know, fixed at construction.

    Attributes
    ----------
    robot : common.robot.RobotConfig
        The whole robot: segments (lengths, layouts, reference distances), the framework's
        limits (Table I), the plant, the obstacles of the robot file (``robot.obstacles``).
    segments : tuple of int
        The segments this planner serves, base first.
    sample_time_s : float
        The control period [s].
    seed : int
        Seed of a sampling planner (the setting ``planner_seed``).
    """

    robot: Any
    segments: tuple[int, ...]
    sample_time_s: float
    seed: int = 0


class PlanRequest(NamedTuple):
    """A request: the goals ``{segment: (re, im)}`` [m] or None, and the served segments' current positions [m]."""

    goals: dict[int, tuple[float, float]] | None
    positions: dict[int, tuple[float, float]]


@dataclass(frozen=True)
class Path:
    """Synchronized waypoints ``[{segment: (re, im)}]`` [m], the last the goal; the clearance it keeps [m] or None."""

    waypoints: list
    clearance_m: float | None = None


@dataclass(frozen=True)
class Refusal:
    """No path: ``reason`` (one of :data:`REFUSAL_REASONS`) and a one-line ``detail``."""

    reason: str
    detail: str = ""


@dataclass(frozen=True, eq=False)
class HostedPlanner:
    """A built planner: its name (as written), the object, its context."""

    name: str
    component: Any
    context: PlannerContext
    params: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------------ built-ins

class GotoPlanner:
    """The request's goals, checked against the workspace of eq. (9), as one waypoint."""

    def __init__(self, context: PlannerContext):
        self.context = context

    def plan(self, request: PlanRequest):
        """``Path([goals])``, or ``Refusal("unreachable")`` for a goal beyond ``phi_max``, ``"invalid"`` without goals."""
        if not request.goals:
            return Refusal("invalid", "the goto planner needs goals (it samples none)")
        robot = self.context.robot
        fw = robot.framework
        for s, g in request.goals.items():
            if s not in self.context.segments:
                return Refusal("invalid", f"segment {s} is not served by this planner (serves "
                                          f"{list(self.context.segments)})")
            phi = workspace_excess(np.asarray(g, dtype=float), robot.segments[s].reference_distance_m, fw.phi_max_rad)
            if phi is not None:
                return Refusal("unreachable", f"segment {s}: goal bends {phi:.3f} rad, beyond phi_max = "
                                              f"{fw.phi_max_rad:.3f} rad")
        return Path([dict(request.goals)])


class SamplerPlanner(GotoPlanner):
    """Sec. III: one new goal per served segment from the sampler, within ``phi_max`` and ``theta_max``.

    Parameters
    ----------
    seed : int or None
        Seed of the sampler (default the context's, the setting ``planner_seed``).
    """

    def __init__(self, context: PlannerContext, seed: int | None = None):
        super().__init__(context)
        self.rng = np.random.default_rng(context.seed if seed is None else seed)

    def plan(self, request: PlanRequest):
        """Sampled goals when the request has none; given goals, as :class:`GotoPlanner`."""
        if request.goals:
            return super().plan(request)
        robot = self.context.robot
        fw = robot.framework
        goals = {s: tuple(float(x) for x in sample_clarke(self.rng, (), phi_max=fw.phi_max_rad,
                                                           theta_max=fw.theta_max_rad,
                                                           distance_m=robot.segments[s].reference_distance_m))
                 for s in self.context.segments}
        return Path([goals])


# ------------------------------------------------------------------------------------------ the hosts' calls

def planner_spec(robot, override: str | None = None, sampling: bool = False):
    """The robot's planner: ``override`` (``--planner``) > ``[framework.planner]`` > ``sampler`` when
    the host samples (``planner_source = "sampler"``), else ``goto``."""
    return specs(robot.planner, [None], override, "sampler" if sampling else "goto")[0]


def build_planner(robot, segments=None, sample_time_s: float | None = None, override: str | None = None,
                  seed: int = 0, sampling: bool = False) -> HostedPlanner:
    """Load, check and construct the robot's planner for ``segments`` (default all).

    Raises ConfigError, one line naming the planner and what is wrong, before a host starts.
    """
    spec = planner_spec(robot, override, sampling)
    cls = load_class("planner", spec.name)
    served = tuple(range(len(robot.segments)) if segments is None else segments)
    context = PlannerContext(robot, served, float(sample_time_s or robot.framework.sample_time_s), int(seed))
    return HostedPlanner(spec.name, construct("planner", cls, spec.name, context, spec.params), context, spec.params)


def _where(hosted: HostedPlanner) -> str:
    return f"planner {hosted.name!r} "


def _point(hosted: HostedPlanner, k: int, s, value) -> np.ndarray:
    pair, kind = number_pair(value)
    if kind == "shape":
        raise ComponentError("shape", _where(hosted) + f"waypoint {k}: segment {s!r}: {value!r:.60} is not (re, im)")
    if kind:
        raise ComponentError("non_finite", _where(hosted) + f"waypoint {k}: segment {s}: "
                                                            f"{[float(x) for x in value]}")
    return np.array(pair)


def plan_path(hosted: HostedPlanner, request: PlanRequest):
    """``hosted``'s ``plan(request)``, checked: a :class:`Path` of ``{segment: ndarray (2,)}`` waypoints, or a :class:`Refusal`.

    A path must have 1 to :data:`MAX_WAYPOINTS` waypoints, each naming the same served
    segments with finite ``(re, im)``; a refusal one of :data:`REFUSAL_REASONS`. Anything else
    raises ComponentError (``raised``, ``shape``, ``non_finite``).
    """
    try:
        answer = hosted.component.plan(request)
    except Exception as exc:  # noqa: BLE001 -- whatever a component raises is contained by its host
        raise ComponentError("raised", _where(hosted) + f"plan raised {type(exc).__name__}: {one_line(exc)}") from exc
    if isinstance(answer, Refusal):
        if answer.reason not in REFUSAL_REASONS:
            raise ComponentError("shape", _where(hosted) + f"refused with reason {answer.reason!r:.40}, not one of "
                                                           f"{', '.join(REFUSAL_REASONS)}")
        return Refusal(answer.reason, " ".join(str(answer.detail).split()) or answer.reason)
    waypoints = getattr(answer, "waypoints", None)
    if not isinstance(answer, Path) or not isinstance(waypoints, (list, tuple)) or not waypoints:
        raise ComponentError("shape", _where(hosted) + f"returned {answer!r:.80}, not a Path of waypoints or a Refusal")
    if len(waypoints) > MAX_WAYPOINTS:
        raise ComponentError("shape", _where(hosted) + f"returned {len(waypoints)} waypoints, more than {MAX_WAYPOINTS}")
    served = set(hosted.context.segments)
    names = None
    out = []
    for k, wp in enumerate(waypoints):
        if not isinstance(wp, dict) or not wp:
            raise ComponentError("shape", _where(hosted) + f"waypoint {k} is {wp!r:.60}, not {{segment: (re, im)}}")
        keys = set(wp)
        if names is None:
            names = keys
        if keys != names or not keys <= served:
            raise ComponentError("shape", _where(hosted) + f"waypoint {k} names segments {sorted(map(repr, keys))}; "
                                                           f"every waypoint must name the same served segments "
                                                           f"(serves {sorted(served)})")
        out.append({int(s): _point(hosted, k, s, v) for s, v in sorted(wp.items())})
    clearance = answer.clearance_m
    if clearance is not None and (isinstance(clearance, bool) or not isinstance(clearance, (int, float))
                                  or not math.isfinite(clearance)):
        raise ComponentError("shape", _where(hosted) + f"clearance_m is {clearance!r:.40}, not a finite number")
    return Path(out, None if clearance is None else float(clearance))


__all__ = ["PlannerContext", "PlanRequest", "Path", "Refusal", "REFUSAL_REASONS", "GotoPlanner", "SamplerPlanner",
           "HostedPlanner", "build_planner", "planner_spec", "plan_path"]
