"""Replanning from a moving state: C3 point-to-point trajectories that start mid-motion (Sec. IV).

When a new goal arrives while an eq. (18) trajectory runs, the new trajectory must start at
the current desired state :math:`(p_0, v_0, a_0, j_0)` (Clarke coordinates [m] and their
first three time derivatives) without a jump, end at the goal :math:`g` at rest, and keep
every joint :math:`\\rho = D\\bar\\rho` (D the decoder, eq. (8)) within
:math:`|\\dot\\rho_i| \\le v_\\max` and :math:`|\\ddot\\rho_i| \\le a_\\max`.

Each Clarke component is a degree-7 polynomial in :math:`\\tau = (t - t_0)/T`,

.. math::

    x(\\tau) = p_0 + (g - p_0)\\,s(\\tau) + v_0 T\\,b_1(\\tau) + a_0 T^2\\,b_2(\\tau) + j_0 T^3\\,b_3(\\tau),

with :math:`s` the path primitive of Sec. IV-A and :math:`b_k` a Hermite basis
(:mod:`common.replan_basis`); for :math:`v_0 = a_0 = j_0 = 0` it *is* eq. (18) and its duration
is eq. (17). T is the shortest duration within the joint limits that the search of
:mod:`common.replan_search` finds; feasibility is not monotone in T, and about one replan in
five from a random instant of a Table I eq. (18) motion has no feasible duration at all.

The entry point (in the style of Ruckig): a :class:`ReplanInput` goes into :func:`replan`,
which returns a :class:`ReplanResult` with the trajectory (or None) and a detail message:

* ``OK``: a :class:`PolyTrajectory`;
* ``INFEASIBLE``: the input is valid but no duration up to 1e4 s keeps the joints within the
  limits from this state (or the state itself already breaks one); a later state may admit
  one, so the caller keeps the running trajectory and tries again;
* ``INVALID``: the input is wrong (NaN, a wrong shape, a bad limit or mode, a goal outside
  the workspace); retrying cannot help, the goal is to be rejected.

The input is validated once, in :func:`replan` (and :func:`replan_duration`, which returns
the duration without building the trajectory); the basis, the search and the trajectory
construction trust it. :func:`plan_from_state` is the former entry point, raising
:class:`~common.errors.ValidationError` on INVALID and INFEASIBLE alike.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import polynomial as _poly

from .clarke import workspace_excess
from .errors import ValidationError
from .layout import JointLayout
from .replan_basis import S as _S, coefficients as _coefficients, hermite_part as _hermite_part
from .replan_search import (DURATION_REL_TOL, LIMIT_REL_TOL, MAX_DURATION_S, MIN_SEARCH_S, SEARCH_FACTOR,
                            Problem as _Problem, exact_joint_peaks as _joint_peaks, plan_duration as _plan_duration,
                            stopping_lower_bound)
from .trajectory import MODES, path_primitive
from .validate import finite_array, non_negative, positive


def _vector2(name: str, value, where: str) -> np.ndarray:
    arr = finite_array(name, value, where=where)
    if arr.shape != (2,):
        raise ValidationError(f"{where}{name} must have shape (2,), got {arr.shape}")
    return arr


def _problem(p0, v0, a0, j0, goal, layout, v_max, a_max, where) -> _Problem:
    """The one validation of a replanning problem (raises ValidationError naming the parameter)."""
    if not isinstance(layout, JointLayout):
        raise ValidationError(f"{where}layout must be a JointLayout, got {type(layout).__name__}")
    v_max = positive("v_max", v_max, where)
    a_max = positive("a_max", a_max, where)
    p0, v0, a0, j0, goal = (_vector2(name, value, where) for name, value in
                            (("p0", p0), ("v0", v0), ("a0", a0), ("j0", j0), ("goal", goal)))
    joint_weights = layout.decoder @ np.stack([goal - p0, v0, a0, j0], axis=1)        # (n, 4)
    return _Problem(p0, v0, a0, j0, goal, joint_weights, v_max, a_max, where)


def replan_coefficients(p0, v0, a0, j0, goal, duration_s: float) -> np.ndarray:
    """Coefficients of the replanning polynomial in :math:`\\tau` (module docstring).

    .. math::

        \\bar\\rho(\\tau) = \\sum_{k=0}^{7} c_k \\tau^k
        = p_0 + (g - p_0)\\,s + v_0 T\\,b_1 + a_0 T^2\\,b_2 + j_0 T^3\\,b_3

    Parameters
    ----------
    p0, v0, a0, j0 : array_like, shape (2,)
        Clarke coordinates [m] and their velocity [m/s], acceleration [m/s^2], jerk [m/s^3]
        at :math:`\\tau = 0`.
    goal : array_like, shape (2,)
        Clarke coordinates reached at rest at :math:`\\tau = 1` [m].
    duration_s : float
        T [s], > 0.

    Returns
    -------
    ndarray, shape (2, 8)
        Row per Clarke component, column k the coefficient of :math:`\\tau^k` [m]. For
        :math:`v_0 = a_0 = j_0 = 0` the rows are :math:`p_0 e_0 + (g - p_0)\\,s`, eq. (18).
    """
    state = [_vector2(name, value, "") for name, value in
             (("p0", p0), ("v0", v0), ("a0", a0), ("j0", j0), ("goal", goal))]
    return _coefficients(*state, positive("duration_s", duration_s))


def joint_peaks(p0, v0, a0, j0, goal, layout: JointLayout, duration_s: float, where: str = ""):
    """Exact largest joint speed and acceleration of the replanning trajectory of duration T.

    .. math::

        \\hat v = \\max_i \\max_{\\tau\\in[0,1]} |\\dot\\rho_i|, \\qquad
        \\hat a = \\max_i \\max_{\\tau\\in[0,1]} |\\ddot\\rho_i|

    over the end points and the real roots in [0, 1] of :math:`\\ddot\\rho_i` and
    :math:`\\dddot\\rho_i` (no sampling; :func:`common.replan_search.exact_joint_peaks`).

    Parameters
    ----------
    p0, v0, a0, j0, goal : array_like, shape (2,)
        See :func:`replan_coefficients`.
    layout : JointLayout
        Its decoder maps Clarke coordinates to joint values.
    duration_s : float
        T [s], > 0.

    Returns
    -------
    v_peak, a_peak : float
        [m/s], [m/s^2].
    """
    problem = _problem(p0, v0, a0, j0, goal, layout, 1.0, 1.0, where)
    T = positive("duration_s", duration_s, where)
    v_peak, a_peak = _joint_peaks(problem.joint_weights, np.array([T]))
    return float(v_peak[0]), float(a_peak[0])


@dataclass(frozen=True, eq=False)
class PolyTrajectory:
    """A degree-7 replanning trajectory in Clarke coordinates (module docstring).

    Attributes
    ----------
    start_time_s : float
        :math:`t_0` [s], where :math:`\\tau = 0`.
    duration_s : float
        T [s], >= 0; with T = 0 the trajectory sits at the goal.
    coefficients : ndarray, shape (2, 8)
        :math:`c_k` of :math:`\\tau^k` per Clarke component [m] (:func:`replan_coefficients`);
        they must end at ``goal`` at rest (checked to a relative 1e-9).
    goal : ndarray, shape (2,)
        Clarke coordinates at the end [m].

    Notes
    -----
    :meth:`evaluate` uses the Hermite form of the module docstring, with :math:`s` and its
    derivatives from :func:`common.trajectory.path_primitive` and
    :math:`v_0 T = c_1,\\ a_0 T^2 = 2 c_2,\\ j_0 T^3 = 6 c_3`. From rest the Hermite terms
    vanish exactly, so the values are bit for bit those of
    :meth:`common.trajectory.Trajectory.evaluate` of eq. (18) (before the end time).
    """

    start_time_s: float
    duration_s: float
    coefficients: np.ndarray
    goal: np.ndarray

    def __post_init__(self):
        t0 = finite_array("start_time_s", self.start_time_s)
        if t0.ndim != 0:
            raise ValidationError(f"start_time_s must be a scalar, got shape {t0.shape}")
        object.__setattr__(self, "start_time_s", float(t0))
        T = non_negative("duration_s", self.duration_s)
        object.__setattr__(self, "duration_s", T)
        c = finite_array("coefficients", self.coefficients).copy()
        if c.shape != (2, 8):
            raise ValidationError(f"coefficients must have shape (2, 8), got {c.shape}")
        g = _vector2("goal", self.goal, "").copy()
        p0 = c[:, 0]
        hermite = _hermite_part(c)
        expected = np.outer(g - p0, _S) + hermite
        expected[:, 0] += p0
        scale = max(np.abs(expected).max(), np.abs(g).max())
        if not np.allclose(c, expected, rtol=1e-9, atol=1e-9 * scale):
            raise ValidationError(
                f"coefficients must end at goal = {g.tolist()} at rest (zero velocity, acceleration "
                f"and jerk at tau = 1), got coefficients {c.tolist()}")
        self._prepare(c, g, hermite)

    @classmethod
    def _planned(cls, start_time_s: float, duration_s: float, coefficients: np.ndarray,
                 goal: np.ndarray) -> "PolyTrajectory":
        """A trajectory from :func:`replan`'s validated values, unchecked (``coefficients`` its own)."""
        self = object.__new__(cls)
        object.__setattr__(self, "start_time_s", start_time_s)
        object.__setattr__(self, "duration_s", duration_s)
        self._prepare(coefficients, goal.copy(), _hermite_part(coefficients))
        return self

    def _prepare(self, c: np.ndarray, g: np.ndarray, hermite: np.ndarray) -> None:
        for name, value in (("coefficients", c), ("goal", g)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        # Per derivative k = 0..3: the time scale T^-k and the Hermite part d^k/dt^k (2, 8-k).
        T = self.duration_s
        parts = ()
        if T > 0.0:
            # The time scales are spelled as in Trajectory.evaluate, so eq. (18) is matched bit for bit.
            scales = (1.0, 1.0 / T, 1.0 / (T * T), 1.0 / (T * T * T))
            parts = tuple((k, _poly.polyder(hermite, i, axis=1) * k) for i, k in enumerate(scales))
        object.__setattr__(self, "_p0", c[:, 0].copy())
        object.__setattr__(self, "_parts", parts)

    @property
    def end_time_s(self) -> float:
        """When the motion ends at rest on the goal [s]."""
        return self.start_time_s + self.duration_s

    def state_at(self, t: float):
        """``evaluate`` at one time, as tuples of floats (the services' per-sample fast path)."""
        if self.duration_s == 0.0:
            return (float(self.goal[0]), float(self.goal[1])), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)
        if not hasattr(self, "_coef_lists"):
            object.__setattr__(self, "_coef_lists", self.coefficients.tolist())
        return _state_at(self._coef_lists, self.start_time_s, self.duration_s, self.goal, float(t))

    def evaluate(self, t):
        """Position, velocity, acceleration and jerk at times ``t``.

        Same convention as :meth:`common.trajectory.Trajectory.evaluate`. For
        :math:`t \\ge t_0 + T` the goal at rest is returned exactly. For :math:`t < t_0` the
        values at :math:`\\tau = 0` (the replanning state :math:`p_0, v_0, a_0, j_0`) are
        returned: the trajectory is defined from its start on, earlier times belong to the
        motion it replaced. ``t`` [s] is on the clock of ``start_time_s``; the four arrays
        (position, velocity, acceleration, jerk in m, m/s, m/s^2, m/s^3) have shape
        ``t.shape + (2,)``.
        """
        t = np.asarray(t, dtype=np.float64)
        if not np.isfinite(t).all():
            finite_array("t", t)
        shape = t.shape + (2,)
        T = self.duration_s
        if T == 0.0:
            return np.broadcast_to(self.goal, shape).copy(), np.zeros(shape), np.zeros(shape), np.zeros(shape)
        tau = t - self.start_time_s
        tau *= 1.0 / T
        primitives = path_primitive(tau)                        # s, s', s'', s''' (clipped tau)
        tau_row = np.clip(tau, 0.0, 1.0).reshape(1, -1)
        delta = self.goal - self._p0
        values = []
        for prim, (k, hermite) in zip(primitives, self._parts):
            value = prim[..., None] * (delta * k)               # as Trajectory.evaluate, eq. (18)
            value += _horner(hermite, tau_row).T.reshape(shape)
            values.append(value)
        values[0] += self._p0
        done = t >= self.end_time_s
        if done.any():
            values[0][done] = self.goal
            for value in values[1:]:
                value[done] = 0.0
        return tuple(values)


def _horner(coef: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Polynomials ``coef`` (..., K) (ascending powers) at ``tau`` (..., m), result (..., m)."""
    out = np.broadcast_to(coef[..., -1:], np.broadcast_shapes(coef.shape[:-1] + (1,), tau.shape)).copy()
    for k in range(coef.shape[-1] - 2, -1, -1):
        out *= tau
        out += coef[..., k:k + 1]
    return out


def _state_at(coefficients: list[list[float]], t0: float, T: float, goal, t: float):
    """Scalar fast path of an evaluation: Horner in Python floats, no arrays (about 5 us)."""
    if t >= t0 + T:
        g = (float(goal[0]), float(goal[1]))
        return g, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)
    tau = min(max((t - t0) / T, 0.0), 1.0)
    out = []
    for c in coefficients:
        p = v = a = j = 0.0
        for k in range(7, -1, -1):       # value and three derivatives in one Horner pass
            j = j * tau + 3.0 * a
            a = a * tau + 2.0 * v
            v = v * tau + p
            p = p * tau + c[k]
        out.append((p, v / T, a / (T * T), j / (T * T * T)))
    (px, vx, ax, jx), (py, vy, ay, jy) = out
    return (px, py), (vx, vy), (ax, ay), (jx, jy)


class ReplanResult(enum.Enum):
    """Outcome of :func:`replan` (module docstring): retry only ``INFEASIBLE``, reject ``INVALID``."""

    OK = "ok"
    INFEASIBLE = "infeasible"
    INVALID = "invalid"


@dataclass(frozen=True, eq=False)
class ReplanInput:
    """Everything a replan needs; checked by :func:`replan`, not here (a bad value is ``INVALID``).

    Attributes
    ----------
    p0, v0, a0, j0 : array_like, shape (2,)
        Current desired Clarke coordinates [m], velocity [m/s], acceleration [m/s^2],
        jerk [m/s^3].
    goal : array_like, shape (2,)
        New goal [m], reached at rest.
    layout : JointLayout
        The segment's joint layout.
    v_max, a_max : float
        Joint-space velocity [m/s] and acceleration [m/s^2] limits, > 0.
    start_time_s : float
        :math:`t_0` [s], the time of the state.
    min_duration_s : float
        :math:`T_\\mathrm{user}` [s], >= 0.
    mode : {"paper", "exact"}
        Duration mode of eq. (17) at rest, see :func:`common.trajectory.clarke_duration`;
        from a moving state the limits are checked exactly.
    phi_max_rad : float or None
        Workspace: a goal bending more than this, :math:`|g|/d_\\mathrm{ref} > \\varphi_\\max`
        (``layout.reference_distance_m``), is ``INVALID``; None: not checked.
    where : str
        Prefix of detail messages, e.g. ``"segment 2: "``.
    """

    p0: object
    v0: object
    a0: object
    j0: object
    goal: object
    layout: JointLayout
    v_max: float
    a_max: float
    start_time_s: float = 0.0
    min_duration_s: float = 0.0
    mode: str = "exact"
    phi_max_rad: float | None = None
    where: str = ""


def _validate(inp: ReplanInput):
    """(problem, t0, t_user) of a valid input; raises ValidationError naming the bad parameter."""
    where = inp.where
    problem = _problem(inp.p0, inp.v0, inp.a0, inp.j0, inp.goal, inp.layout, inp.v_max, inp.a_max, where)
    t0 = finite_array("start_time_s", inp.start_time_s, where=where)
    if t0.ndim != 0:
        raise ValidationError(f"{where}start_time_s must be a scalar, got shape {t0.shape}")
    t_user = non_negative("min_duration_s", inp.min_duration_s, where)
    if inp.mode not in MODES:
        raise ValidationError(f"{where}mode must be one of {MODES}, got {inp.mode!r}")
    if inp.phi_max_rad is not None:
        phi_max = positive("phi_max_rad", inp.phi_max_rad, where)
        phi = workspace_excess(problem.goal, inp.layout.reference_distance_m, phi_max)
        if phi is not None:
            raise ValidationError(f"{where}goal bends {phi:.3f} rad, beyond phi_max = {phi_max:.3f} rad")
    return problem, float(t0), t_user


def replan_duration(inp: ReplanInput) -> tuple[ReplanResult, float | None, str]:
    """The duration T [s] :func:`replan` would give, without building the trajectory.

    Returns ``(result, T or None, detail)``; ``detail`` is empty on ``OK``. Used by the planner,
    which needs only the (synchronized) durations.
    """
    result, _, _, T, detail = _solve(inp)
    return result, T, detail


def _solve(inp: ReplanInput):
    """Validate once and find T: ``(result, problem, t0, T, detail)`` (problem and T None unless OK)."""
    try:
        problem, t0, t_user = _validate(inp)
    except ValidationError as exc:
        return ReplanResult.INVALID, None, None, None, str(exc)
    T, why = _plan_duration(problem, inp.layout, t_user, inp.mode)
    if T is None:
        return ReplanResult.INFEASIBLE, None, None, None, why
    return ReplanResult.OK, problem, t0, T, ""


def replan(inp: ReplanInput) -> tuple[ReplanResult, PolyTrajectory | None, str]:
    """Plan the shortest replanning trajectory from a moving state to the goal at rest.

    At rest (:math:`v_0 = a_0 = j_0 = 0`, exactly) the trajectory is eq. (18) and T comes in
    closed form from eq. (17) through :func:`common.trajectory.clarke_duration`. Otherwise T is
    the smallest duration :math:`T \\ge \\max\\{T_\\mathrm{user}, T_\\mathrm{stop}, 1\\,\\mathrm{ms}\\}`
    with the exact joint peaks within :math:`v_\\max, a_\\max` (to a relative 1e-9) that
    :func:`common.replan_search.shortest_duration` finds (geometric steps of 1.05 up to 1e4 s,
    a fine look around the step closest to feasible, bisection to 1e-4; always feasible).

    Never raises for a bad input value: it is ``INVALID``.

    Returns
    -------
    result : ReplanResult
    trajectory : PolyTrajectory or None
        The trajectory on ``OK``, else None.
    detail : str
        Empty on ``OK``; else why, naming the parameter and its value (``INVALID``) or the
        state, goal and limits (``INFEASIBLE``, a message containing "no feasible duration"
        or "exceeds the joint limit").
    """
    result, problem, t0, T, detail = _solve(inp)
    if result is not ReplanResult.OK:
        return result, None, detail
    c = _coefficients(problem.p0, problem.v0, problem.a0, problem.j0, problem.goal, T)
    return ReplanResult.OK, PolyTrajectory._planned(t0, T, c, problem.goal), ""


def plan_from_state(p0, v0, a0, j0, goal, layout: JointLayout, v_max: float, a_max: float,
                    start_time_s: float, min_duration_s: float = 0.0, mode: str = "exact",
                    where: str = "") -> PolyTrajectory:
    """:func:`replan` with the parameters of :class:`ReplanInput` (no workspace check), raising.

    Returns
    -------
    PolyTrajectory

    Raises
    ------
    ValidationError
        On ``INVALID`` (a malformed input) and on ``INFEASIBLE`` (the state itself breaks a
        limit, :math:`|D v_0|_i > v_\\max` or :math:`|D a_0|_i > a_\\max`, or no duration up to
        1e4 s is feasible) alike; use :func:`replan` to tell them apart.
    """
    result, traj, detail = replan(ReplanInput(p0, v0, a0, j0, goal, layout, v_max, a_max, start_time_s,
                                              min_duration_s, mode, where=where))
    if result is not ReplanResult.OK:
        raise ValidationError(detail)
    return traj


__all__ = ["ReplanInput", "ReplanResult", "replan", "replan_duration", "plan_from_state", "PolyTrajectory",
           "replan_coefficients", "joint_peaks", "stopping_lower_bound", "LIMIT_REL_TOL", "DURATION_REL_TOL",
           "SEARCH_FACTOR", "MAX_DURATION_S", "MIN_SEARCH_S"]
