"""A planner's path as one synchronized motion of every segment: the offline twin of the planner service.

A path (:class:`common.planner_components.Path`) is a list of synchronized waypoints. As the
planner service schedules it, each waypoint is one leg of every segment it names, from rest at
the previous waypoint (the first from the start) to rest at this one:

- a leg's duration is the longest of its segments' own shortest durations, each asked of the
  segment's trajectory generator (:func:`common.trajectory_components.plan_duration`, at least
  ``framework.t_user_s``), so every segment stays within its limits (eq. (17));
- every segment's motion of the leg is its generator's plan with that duration as the least
  one (for the built-ins, eq. (18) with the synchronized duration);
- the next leg starts when this one ends.

:class:`PathTrajectory` evaluates the legs like :class:`common.trajectory.Trajectory` evaluates
one synchronized motion: ``(K, S, 2)`` arrays of position, velocity, acceleration and jerk. For
a built-in generator (from rest, eq. (18)) the values are bit for bit those of
:class:`~common.trajectory.Trajectory`, before the end of the leg.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ValidationError
from .replan import ReplanResult
from .trajectory_components import HostedTrajectory, TrajectoryRequest, plan_duration, plan_motion, state_of

ZERO = (0.0, 0.0)


@dataclass(frozen=True, eq=False)
class Leg:
    """One leg of a path: its start [s] and duration [s], every segment's goal (S, 2) [m] and motion."""

    start_time_s: float
    duration_s: float
    goals: np.ndarray
    motions: tuple

    @property
    def end_time_s(self) -> float:
        """When every segment of the leg is at rest on its goal [s]."""
        return self.start_time_s + self.duration_s


class PathTrajectory:
    """The legs of a path, one after the other, evaluated at any times (the interface of :class:`Trajectory`).

    Attributes
    ----------
    legs : tuple of Leg
    generators : tuple of HostedTrajectory
        Each segment's generator, whose motions the legs hold (for :func:`state_of`).
    """

    def __init__(self, legs, generators):
        if not legs:
            raise ValidationError("a path needs at least one leg")
        self.legs, self.generators = tuple(legs), tuple(generators)

    @property
    def start_time_s(self) -> float:
        """When the first leg starts [s]."""
        return self.legs[0].start_time_s

    @property
    def end_time_s(self) -> float:
        """When the last leg ends at rest on the path's goal [s]."""
        return self.legs[-1].end_time_s

    @property
    def duration_s(self) -> float:
        """The whole path's duration [s]."""
        return self.end_time_s - self.start_time_s

    def evaluate(self, t):
        """Position, velocity, acceleration and jerk at times ``t`` [s]: each ``t.shape + (S, 2)`` [m, m/s, m/s^2, m/s^3].

        A time belongs to the last leg that has started by then (times before the first leg to
        the first). A motion with a vectorized ``evaluate`` (the built-ins) is evaluated at once;
        others point by point through :func:`state_of`.
        """
        t = np.asarray(t, dtype=np.float64)
        flat = t.reshape(-1)
        S = len(self.generators)
        out = [np.empty((flat.size, S, 2)) for _ in range(4)]
        starts = np.array([leg.start_time_s for leg in self.legs])
        which = np.clip(np.searchsorted(starts, flat, side="right") - 1, 0, len(self.legs) - 1)
        for k, leg in enumerate(self.legs):
            idx = np.flatnonzero(which == k)
            if not idx.size:
                continue
            tk = flat[idx]
            for s, motion in enumerate(leg.motions):
                if hasattr(motion, "evaluate"):
                    values = motion.evaluate(tk)
                else:
                    values = np.array([state_of(self.generators[s], motion, float(x)) for x in tk]).transpose(1, 0, 2)
                for arr, value in zip(out, values):
                    arr[idx, s] = value
        return tuple(arr.reshape(t.shape + (S, 2)) for arr in out)


def _duration(hosted: HostedTrajectory, start, goal, t_user: float, where: str) -> float:
    result, duration, detail = plan_duration(hosted, TrajectoryRequest(tuple(start), ZERO, ZERO, ZERO, tuple(goal),
                                                                       0.0, t_user))
    if result is not ReplanResult.OK:
        raise ValidationError(f"{where}no motion from rest: {detail}")
    return duration


def plan_path_motion(starts, waypoints, generators: list[HostedTrajectory], t_user_s: float = 0.0,
                     start_time_s: float = 0.0) -> tuple[PathTrajectory, np.ndarray]:
    """The synchronized legs through ``waypoints`` from ``starts`` (module docstring).

    Parameters
    ----------
    starts : array_like, shape (S, 2)
        Every segment's start [m], at rest.
    waypoints : list of dict
        ``{segment: (re, im)}`` [m] per waypoint (a segment a waypoint does not name stays where it is).
    generators : list of HostedTrajectory, length S
    t_user_s : float
        The least duration of a leg [s] (``framework.t_user_s``).

    Returns
    -------
    trajectory : PathTrajectory
    own_durations : ndarray, shape (S,)
        The first leg's shortest duration of each segment alone [s].

    Raises
    ------
    ValidationError
        A leg has no motion from rest (a goal the generator finds invalid).
    ComponentError
        A generator failed (:func:`common.trajectory_components.plan_motion`).
    """
    here = np.array(starts, dtype=float)
    S = here.shape[0]
    legs, own_first = [], None
    t0 = float(start_time_s)
    for k, wp in enumerate(waypoints):
        goals = here.copy()
        for s, g in wp.items():
            goals[s] = g
        own = np.array([_duration(generators[s], here[s], goals[s], t_user_s, f"waypoint {k}: segment {s}: ")
                        for s in range(S)])
        T = float(own.max(initial=t_user_s))
        motions = []
        for s in range(S):
            plan = plan_motion(generators[s], TrajectoryRequest(tuple(here[s]), ZERO, ZERO, ZERO, tuple(goals[s]),
                                                                 t0, T))
            if plan.motion is None:
                raise ValidationError(f"waypoint {k}: segment {s}: no motion from rest: {plan.detail}")
            motions.append(plan.motion)
        legs.append(Leg(t0, T, goals, tuple(motions)))
        own_first = own if own_first is None else own_first
        here, t0 = goals, t0 + T
    return PathTrajectory(legs, generators), own_first



def tip_path(robot, origin, waypoints, per_leg: int = 16) -> np.ndarray:
    """The tip's path [m], ``(M, 3)`` in the base frame, along a path's legs: what the figures and the
    Foxglove scene draw as the planned path.

    Along each leg the whole chain moves on the straight line of its Clarke coordinates (module
    docstring); ``per_leg`` configurations per leg (>= 1, the leg's end included) are mapped to
    the tip with the constant-curvature kinematics of eqs. (9)-(12). ``origin`` is ``(S, 2)``
    [m]; ``waypoints`` a list of ``(S, 2)`` configurations [m].
    """
    from .kinematics import chain_shape

    distance = np.array([seg.reference_distance_m for seg in robot.segments])
    length = np.array([seg.length_m for seg in robot.segments])
    here = np.asarray(origin, dtype=float)
    configurations = [here]
    for wp in waypoints:
        wp = np.asarray(wp, dtype=float)
        for sigma in np.arange(1, per_leg + 1) / per_leg:
            configurations.append(here + sigma * (wp - here))
        here = wp
    return np.array([chain_shape(q, distance, length, 2)[1][-1][:3, 3] for q in configurations])


__all__ = ["Leg", "PathTrajectory", "plan_path_motion", "tip_path"]
