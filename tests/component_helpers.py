"""Controllers of a lab that does not exist, for the tests of the component seam (issue 21).

Loaded as ``component_helpers:<Class>`` with tests/ on ``PYTHONPATH`` (the unit tests have it
on ``sys.path``; the integration tests put it in the services' environment). Nothing in the
project imports this module.
"""

from __future__ import annotations

import math
import time


class Raiser:
    """Raises on every step."""

    def __init__(self, context):
        self.context = context

    def reset(self):
        pass

    def step(self, desired, measured, t):
        raise RuntimeError("this controller always fails")


class NanReturner(Raiser):
    """Returns NaN on every step."""

    def step(self, desired, measured, t):
        return (math.nan, 0.0)


class WrongShape(Raiser):
    """Returns three numbers."""

    def step(self, desired, measured, t):
        return (0.0, 0.0, 0.0)


class Sleeper(Raiser):
    """Tracks like a plain P law, but each step sleeps ``sleep_s`` (default 50 ms) first."""

    def __init__(self, context, sleep_s: float = 0.05):
        super().__init__(context)
        self.sleep_s = sleep_s

    def step(self, desired, measured, t):
        time.sleep(self.sleep_s)
        return desired.position


class TimeAware:
    """A law that uses every input and the step time: u = p_d + T_1 v_d + g (p_d - m) + c (t - t_0).

    Its output depends on the time and on its memory (``t_0``, set at the first step after a
    reset), so equal commands from two hosts mean they call it with the same arguments.
    """

    def __init__(self, context, gain: float = 5.0, drift_m_s: float = 1e-4):
        self.t1, self.gain, self.drift = context.plant_time_constant_s, gain, drift_m_s
        self.t0 = None

    def reset(self):
        self.t0 = None

    def step(self, desired, measured, t):
        if self.t0 is None:
            self.t0 = t
        (pr, pi), (vr, vi), (mr, mi) = desired.position, desired.velocity, measured
        c = self.drift * (t - self.t0)
        return (pr + self.t1 * vr + self.gain * (pr - mr) + c, pi + self.t1 * vi + self.gain * (pi - mi) + c)


class NoStep:
    """A class without step()."""

    def __init__(self, context):
        pass

    def reset(self):
        pass


def this_module_imports_fine():
    """Present so that a missing class is told apart from a missing module."""
    return True


class _Line:
    """A straight line at constant speed from ``p0`` (at ``t0``) to ``goal``: a motion of the trajectory interface."""

    def __init__(self, p0, goal, t0: float, speed: float, min_duration_s: float):
        self.p0, self.goal, self.start_time_s = p0, goal, t0
        dist = math.hypot(goal[0] - p0[0], goal[1] - p0[1])
        self.duration_s = max(dist / speed, min_duration_s)
        self.end_time_s = t0 + self.duration_s
        T = self.duration_s or 1.0
        self.v = ((goal[0] - p0[0]) / T, (goal[1] - p0[1]) / T)

    def state_at(self, t):
        if t >= self.end_time_s:
            return self.goal, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)
        dt = max(t - self.start_time_s, 0.0)
        return (self.p0[0] + self.v[0] * dt, self.p0[1] + self.v[1] * dt), self.v, (0.0, 0.0), (0.0, 0.0)


class LineTrajectory:
    """A trajectory generator of a lab that does not exist: straight lines at ``speed_m_s`` [m/s] (no limits, no duration())."""

    def __init__(self, context, speed_m_s: float = 0.001):
        self.context, self.speed = context, speed_m_s

    def plan(self, request):
        from common.trajectory_components import ReplanResult, TrajectoryPlan
        return TrajectoryPlan(ReplanResult.OK, self._line(request), "")

    def _line(self, request):
        return _Line(request.position, request.goal, request.start_time_s, self.speed, request.min_duration_s)


class _FlakyLine(_Line):
    def state_at(self, t):
        if t - self.start_time_s > 0.5:
            return (math.nan, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)
        return super().state_at(t)


class FlakyTrajectory(LineTrajectory):
    """Raises for a goal with a negative real part; its motions return NaN from 0.5 s after their start."""

    def plan(self, request):
        from common.trajectory_components import ReplanResult, TrajectoryPlan
        if request.goal[0] < 0:
            raise ValueError("this generator cannot go left")
        return TrajectoryPlan(ReplanResult.OK, _FlakyLine(request.position, request.goal, request.start_time_s,
                                                         self.speed, request.min_duration_s), "")


class ViaPlanner:
    """A planner of a lab that does not exist: to the goals through one via point per segment, the midpoint
    of start and goal moved by ``offset_m`` [m] in the imaginary part."""

    def __init__(self, context, offset_m: float = 0.002):
        self.context, self.offset = context, offset_m

    def plan(self, request):
        from common.planner_components import Path, Refusal
        if not request.goals:
            return Refusal("invalid", "the via planner needs goals")
        via = {}
        for s, g in request.goals.items():
            p = request.positions.get(s, (0.0, 0.0))
            via[s] = ((p[0] + g[0]) / 2, (p[1] + g[1]) / 2 + self.offset)
        return Path([via, dict(request.goals)], clearance_m=0.001)


class RaisingPlanner(ViaPlanner):
    """Raises on every plan."""

    def plan(self, request):
        raise RuntimeError("this planner always fails")


class SlowPlanner(ViaPlanner):
    """Sleeps ``sleep_s`` [s] (default 0.5 s), then plans as :class:`ViaPlanner`."""

    def __init__(self, context, sleep_s: float = 0.5):
        super().__init__(context)
        self.sleep_s = sleep_s

    def plan(self, request):
        time.sleep(self.sleep_s)
        return super().plan(request)
