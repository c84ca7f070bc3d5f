"""Feasibility and duration search of the replanning trajectory (Sec. IV, eqs. (8), (17), (18)).

Joint limits. Every joint :math:`\\rho = D\\bar\\rho` (D the decoder, eq. (8)) must keep
:math:`|\\dot\\rho_i| \\le v_\\max` and :math:`|\\ddot\\rho_i| \\le a_\\max`. Joint i sees the form of
:mod:`common.replan_basis` with the scalars :math:`\\delta_i = D_i(g - p_0)`,
:math:`\\nu_i = D_i v_0`, :math:`\\alpha_i = D_i a_0`, :math:`\\iota_i = D_i j_0`; its velocity and
acceleration are polynomials in :math:`\\tau` of degree 6 and 5,

.. math::

    \\dot\\rho_i = \\frac{\\delta_i}{T}s' + \\nu_i b_1' + T\\alpha_i b_2' + T^2\\iota_i b_3', \\qquad
    \\ddot\\rho_i = \\frac{\\delta_i}{T^2}s'' + \\frac{\\nu_i}{T} b_1'' + \\alpha_i b_2'' + T\\iota_i b_3''.

Their largest absolute values on [0, 1] are taken exactly: at the end points and at the real
roots of the next derivative (the eigenvalues of its companion matrix). The terms in
:math:`\\nu_i` and :math:`\\alpha_i` do not shrink with T and the terms in :math:`\\iota_i` grow
with it, so, unlike eq. (17), feasibility is not monotone in T: a state with jerk may have
only a bounded window of feasible durations, or none at all. With the limits of Table I
(n = 5, :math:`v_\\max = a_\\max = 0.01`) about one replan in five from a random instant of an
eq. (18) motion has no feasible duration (the state's velocity, acceleration and jerk leave
too little room, and this family has T as its only freedom); the search then reports it
(:func:`plan_duration` returns None), and the caller keeps the running trajectory or tries
again later.

Duration. At rest (:math:`v_0 = a_0 = j_0 = 0`) T is eq. (17), in closed form
(:func:`common.trajectory.clarke_duration`); otherwise the smallest T the search of
:func:`shortest_duration` finds above :math:`T_\\mathrm{lb} = \\max\\{T_\\mathrm{user},
T_\\mathrm{stop}, 1\\,\\mathrm{ms}\\}` (:func:`stopping_lower_bound`).

Everything here trusts its inputs: a :class:`Problem` is built from validated values by
:mod:`common.replan`, which is the checked entry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import polynomial as _poly

from .replan_basis import BASIS_D1, BASIS_D2, PEAK_BASIS, WEIGHT_POWERS
from .trajectory import clarke_duration

#: Relative slack on the joint limits (floating-point rounding of the extrema).
LIMIT_REL_TOL = 1e-9
#: Relative width of the final bisection bracket of :func:`shortest_duration`.
DURATION_REL_TOL = 1e-4
#: Step factor of the upward geometric search for a feasible duration. Feasible windows
#: narrower than a step exist (module docstring): in 1000 Table I replans a step of 1.1
#: stepped over a shorter window once (returning 2.78 s for a 1.67 s window), 1.05 never,
#: at the same median cost.
SEARCH_FACTOR = 1.05
#: Largest duration :func:`shortest_duration` searches [s].
MAX_DURATION_S = 1e4
#: Smallest duration searched from a moving state [s]. Without a jerk limit a state whose
#: only non-zero quantity is its acceleration could stop in an arbitrarily short time; 1 ms
#: is an order of magnitude below the framework's 10 ms sample time.
MIN_SEARCH_S = 1e-3

_DEG = 5                                  # degree of every polynomial whose roots are taken
_SUBDIAG = (slice(None), np.arange(1, _DEG), np.arange(_DEG - 1))
_VANDERMONDE_POWERS = np.arange(7.0)
# Witness points: a sampled value above a limit proves infeasibility (never feasibility).
_WITNESS_TAU = np.linspace(0.0, 1.0, 33)
_WITNESS_BASIS = np.concatenate([_poly.polyval(_WITNESS_TAU, BASIS_D1.T),
                                 _poly.polyval(_WITNESS_TAU, BASIS_D2.T)], axis=1)     # (4, 66)
_REFINE_POINTS = 201        # fine grid over two coarse steps when the coarse grid finds nothing


def _companion_roots(c: np.ndarray) -> np.ndarray:
    """Real parts of the roots of degree-5 polynomials ``c`` (K, 6), clipped to [0, 1], (K, 5).

    Extra candidates inside [0, 1] cannot raise a maximum above the true one, so the real
    parts of complex roots are kept (a double root often comes out as a close complex pair).
    Rows whose leading coefficient vanishes (a joint orthogonal to the whole motion, or an
    exact cancellation) go through :func:`numpy.polynomial.polynomial.polyroots` one by one.
    """
    lead = c[:, _DEG]
    scale = np.abs(c).max(axis=1)
    healthy = np.abs(lead) > 1e-12 * scale
    comp = np.zeros((c.shape[0], _DEG, _DEG))
    comp[_SUBDIAG] = 1.0
    if healthy.all():
        comp[:, :, -1] = c[:, :_DEG] / -c[:, _DEG:]
        out = np.linalg.eigvals(comp).real
    else:
        comp[healthy, :, -1] = c[healthy, :_DEG] / -c[healthy, _DEG:]
        out = np.linalg.eigvals(comp).real           # unhealthy rows: zero matrix, roots 0
        for k in np.flatnonzero(~healthy):
            trimmed = _poly.polytrim(c[k], tol=1e-12 * scale[k])
            out[k] = 0.0
            if trimmed.size > 1:
                r = _poly.polyroots(trimmed).real
                out[k, :r.size] = r
    np.clip(out, 0.0, 1.0, out=out)
    return out


def _scaled_weights(joint_weights: np.ndarray, durations: np.ndarray) -> np.ndarray:
    """:math:`w_i(T)` of shape (m, n, 4) for durations (m,) and joint weights (n, 4)."""
    return joint_weights * durations[:, None, None] ** WEIGHT_POWERS


def exact_joint_peaks(joint_weights: np.ndarray, durations: np.ndarray):
    """Exact :math:`\\max_{i,\\tau}|\\dot\\rho_i|` and :math:`\\max_{i,\\tau}|\\ddot\\rho_i|` per duration.

    Parameters
    ----------
    joint_weights : ndarray, shape (n, 4)
        Columns :math:`\\delta_i, \\nu_i, \\alpha_i, \\iota_i` (module docstring).
    durations : ndarray, shape (m,)
        Durations T [s], > 0.

    Returns
    -------
    v_peak, a_peak : ndarray, shape (m,)
        [m/s], [m/s^2].
    """
    polys = _scaled_weights(joint_weights, durations) @ PEAK_BASIS           # (m, n, 19)
    vel, acc = polys[..., :7], polys[..., 7:13]                             # acc: times T
    m, n = polys.shape[:2]
    # Critical points of the velocity are the roots of the acceleration (degree 5); those of
    # the acceleration the roots of the jerk (times tau): one batched eigenvalue call.
    roots = _companion_roots(polys[..., 7:].reshape(m * n * 2, _DEG + 1)).reshape(m, n, 2, _DEG)
    # Both polynomials at their candidates as one product with the Vandermonde matrices.
    coef = np.zeros((m, n, 2, 7, 1))
    coef[:, :, 0, :, 0] = vel
    coef[:, :, 1, :6, 0] = acc
    values = (roots[..., None] ** _VANDERMONDE_POWERS) @ coef                # (m, n, 2, 5, 1)
    peaks = np.abs(values).max(axis=(1, 3, 4))                               # (m, 2)
    v_peak = peaks[:, 0]
    a_peak = peaks[:, 1] / durations
    # End points: tau = 0 holds the state (nu_i, alpha_i), tau = 1 is at rest.
    v_peak = np.maximum(v_peak, np.abs(joint_weights[:, 1]).max())
    a_peak = np.maximum(a_peak, np.abs(joint_weights[:, 2]).max())
    return v_peak, a_peak


@dataclass(frozen=True, eq=False)
class Problem:
    """A validated replanning problem; ``joint_weights`` (n, 4) as in :func:`exact_joint_peaks`.

    ``where`` prefixes the detail messages (e.g. ``"segment 2: "``).
    """

    p0: np.ndarray
    v0: np.ndarray
    a0: np.ndarray
    j0: np.ndarray
    goal: np.ndarray
    joint_weights: np.ndarray
    v_max: float
    a_max: float
    where: str = ""

    @property
    def at_rest(self) -> bool:
        """:math:`v_0 = a_0 = j_0 = 0` exactly: the trajectory is eq. (18)."""
        return not (self.v0.any() or self.a0.any() or self.j0.any())

    def witness_ratio(self, durations: np.ndarray) -> np.ndarray:
        """max(sampled |joint velocity|/v_max, sampled |joint acceleration|/a_max), (m,).

        A lower bound on the exact ratio (33 points of [0, 1]); > 1 + tol proves infeasibility.
        """
        values = _scaled_weights(self.joint_weights, durations) @ _WITNESS_BASIS    # (m, n, 66)
        k = _WITNESS_TAU.size
        v = np.abs(values[..., :k]).max(axis=(1, 2)) / self.v_max
        a = np.abs(values[..., k:]).max(axis=(1, 2)) / (self.a_max * durations)
        return np.maximum(v, a)

    def feasible(self, durations: np.ndarray, ratio: np.ndarray | None = None) -> np.ndarray:
        """Exact feasibility (bool, (m,)) of each duration; ``ratio`` from :meth:`witness_ratio`."""
        if ratio is None:
            ratio = self.witness_ratio(durations)
        ok = ratio <= 1.0 + LIMIT_REL_TOL
        idx = np.flatnonzero(ok)
        if idx.size:
            v_peak, a_peak = exact_joint_peaks(self.joint_weights, durations[idx])
            ok[idx] = ((v_peak <= self.v_max * (1.0 + LIMIT_REL_TOL))
                       & (a_peak <= self.a_max * (1.0 + LIMIT_REL_TOL)))
        return ok

    def first_feasible(self, grid: np.ndarray):
        """Index of the first feasible duration of the increasing ``grid`` (or -1), and the witness ratios.

        Durations that pass the witness test are checked exactly in order, in batches of
        1, 2, 4, ... (usually the first candidate is feasible).
        """
        ratio = self.witness_ratio(grid)
        candidates = np.flatnonzero(ratio <= 1.0 + LIMIT_REL_TOL)
        first, batch = 0, 1
        while first < candidates.size:
            idx = candidates[first:first + batch]
            ok = self.feasible(grid[idx], ratio[idx])
            if ok.any():
                return int(idx[np.argmax(ok)]), ratio
            first, batch = first + batch, 2 * batch
        return -1, ratio

    def least_violating_feasible(self, grid: np.ndarray, tries: int = 8):
        """A feasible bracket in ``grid``, whose first point must be known infeasible.

        The ``tries`` durations with the smallest witness ratio are checked exactly; the
        smallest feasible one is ``hi``, and ``lo`` is the largest grid point below it known
        infeasible (by the witness test or the exact check). Returns ``(lo, hi)`` or ``None``.
        """
        ratio = self.witness_ratio(grid)
        order = np.argsort(ratio)[:tries]
        order = order[ratio[order] <= 1.0 + LIMIT_REL_TOL]
        ok = self.feasible(grid[order], ratio[order]) if order.size else np.zeros(0, bool)
        if not ok.any():
            return None
        k = int(order[ok].min())
        if k == 0:
            return None
        known_bad = ratio > 1.0 + LIMIT_REL_TOL
        known_bad[order[~ok]] = True
        known_bad[0] = True
        return float(grid[np.flatnonzero(known_bad[:k])[-1]]), float(grid[k])


def state_limit_violation(problem: Problem) -> str | None:
    """Why the state itself breaks a limit (:math:`|D v_0|_i > v_\\max` or :math:`|D a_0|_i > a_\\max`), or None."""
    where = problem.where
    for name, column, limit_name, limit, unit in (("v0", 1, "v_max", problem.v_max, "m/s"),
                                                  ("a0", 2, "a_max", problem.a_max, "m/s^2")):
        joint = np.abs(problem.joint_weights[:, column])
        i = int(np.argmax(joint))
        if joint[i] > limit * (1.0 + LIMIT_REL_TOL):
            return (f"{where}{name} exceeds the joint limit: joint {i} is at {joint[i]!r} {unit} "
                    f"> {limit_name} = {limit!r} {unit} (state {name} = {getattr(problem, name).tolist()})")
    return None


def stopping_lower_bound(joint_weights: np.ndarray, v_max: float, a_max: float) -> float:
    """A lower bound on the duration of *any* motion of the joints within the limits [s].

    Joint i must move by :math:`\\delta_i` from velocity :math:`\\nu_i` to rest. With only
    :math:`|\\dot\\rho_i| \\le v_\\max`, that takes at least :math:`|\\delta_i|/v_\\max`. With only
    :math:`|\\ddot\\rho_i| \\le a_\\max` it takes at least the bang-bang time of the double
    integrator (signs chosen so that :math:`\\delta_i \\ge 0`):

    .. math::

        T_i = \\begin{cases}
        \\left(\\nu_i + 2\\sqrt{\\nu_i^2/2 - a_\\max\\delta_i}\\right)/a_\\max, &
            \\nu_i \\ge 0,\\ \\nu_i^2 \\ge 2 a_\\max \\delta_i \\text{ (overshoot, brake first)},\\\\
        \\left(-\\nu_i + 2\\sqrt{\\nu_i^2/2 + a_\\max\\delta_i}\\right)/a_\\max, & \\text{otherwise.}
        \\end{cases}

    Each is the optimum of a relaxation, so their maximum over both and all joints bounds
    the degree-7 family from below too.

    Parameters
    ----------
    joint_weights : ndarray, shape (n, >=2)
        Columns :math:`\\delta_i` [m] and :math:`\\nu_i` [m/s] (further columns are ignored).
    v_max, a_max : float
        Joint limits [m/s], [m/s^2], > 0.
    """
    delta = joint_weights[:, 0]
    nu = np.where(delta < 0.0, -joint_weights[:, 1], joint_weights[:, 1])
    delta = np.abs(delta)
    brake_first = (nu >= 0.0) & (nu * nu >= 2.0 * a_max * delta)
    radicand = np.where(brake_first, 0.5 * nu * nu - a_max * delta, 0.5 * nu * nu + a_max * delta)
    t_acc = (np.where(brake_first, nu, -nu) + 2.0 * np.sqrt(np.maximum(radicand, 0.0))) / a_max
    return float(max(t_acc.max(), (delta / v_max).max()))


def shortest_duration(problem: Problem, t_user: float) -> tuple[float | None, str]:
    """The smallest feasible duration the search finds from a moving state, or (None, why).

    .. math::

        T \\ge T_\\mathrm{lb} = \\max\\{T_\\mathrm{user},\\ T_\\mathrm{stop},\\ 1\\,\\mathrm{ms}\\},
        \\qquad \\hat v(T) \\le v_\\max (1 + 10^{-9}),\\quad \\hat a(T) \\le a_\\max (1 + 10^{-9}),

    with the exact joint peaks :math:`\\hat v, \\hat a` of :func:`exact_joint_peaks` and
    :math:`T_\\mathrm{stop}` of :func:`stopping_lower_bound`:

    1. durations :math:`T_\\mathrm{lb}\\,1.05^k` up to 1e4 s, in order, to the first feasible one
       (if that is :math:`T_\\mathrm{lb}` itself, it is returned); each is first tested at 33
       sampled :math:`\\tau` (a sample above a limit proves infeasibility, cheaply), and only
       the survivors get the exact extrema;
    2. if none is, 201 durations over the two steps around the one closest to feasible (a
       feasible window can be narrower than a step), the best eight checked exactly;
    3. bisection of the bracket (infeasible, feasible) to a relative width of 1e-4; the
       feasible upper end is returned, so the result is always feasible.

    Feasibility is not monotone in T (the jerk term grows with T), so a shorter feasible
    duration can exist below the returned one in a window the search stepped over.
    """
    where = problem.where
    lower = max(t_user, stopping_lower_bound(problem.joint_weights, problem.v_max, problem.a_max),
                MIN_SEARCH_S)
    if lower > MAX_DURATION_S:
        return None, f"{where}no feasible duration: the lower bound {lower!r} s exceeds {MAX_DURATION_S} s"
    steps = int(np.ceil(np.log(MAX_DURATION_S / lower) / np.log(SEARCH_FACTOR)))
    grid = np.minimum(lower * SEARCH_FACTOR ** np.arange(steps + 1), MAX_DURATION_S)
    k, ratio = problem.first_feasible(grid)
    if k == 0:
        return float(grid[0]), ""
    if k > 0:
        lo, hi = float(grid[k - 1]), float(grid[k])
    else:
        # A feasible window narrower than one step can fall between grid points: look again,
        # finely, around the grid point closest to feasible.
        i = int(np.argmin(ratio))
        fine = np.geomspace(grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)], _REFINE_POINTS)
        bracket = problem.least_violating_feasible(fine)
        if bracket is None:
            return None, (
                f"{where}no feasible duration in [{lower!r}, {MAX_DURATION_S}] s: the state (v0 = "
                f"{problem.v0.tolist()}, a0 = {problem.a0.tolist()}, j0 = {problem.j0.tolist()}) "
                f"cannot reach goal = {problem.goal.tolist()} within v_max = {problem.v_max!r}, "
                f"a_max = {problem.a_max!r} by a degree-7 polynomial")
        lo, hi = bracket
    while hi - lo > DURATION_REL_TOL * hi:
        mid = 0.5 * (lo + hi)
        if problem.feasible(np.array([mid]))[0]:
            hi = mid
        else:
            lo = mid
    return hi, ""


def plan_duration(problem: Problem, layout, t_user: float, mode: str) -> tuple[float | None, str]:
    """The replanning duration T [s], or (None, why) when no duration is feasible.

    A state that already breaks a limit has none. At rest T is eq. (17) through
    :func:`common.trajectory.clarke_duration` (``mode``, :math:`T_\\mathrm{user}` = ``t_user``),
    so the trajectory is eq. (18); otherwise :func:`shortest_duration` (``mode`` does not
    matter there: the limits are checked exactly).
    """
    why = state_limit_violation(problem)
    if why is not None:
        return None, why
    if problem.at_rest:
        return float(clarke_duration(problem.p0, problem.goal, layout, problem.v_max, problem.a_max,
                                     mode, t_user, problem.where)), ""
    return shortest_duration(problem, t_user)


__all__ = ["LIMIT_REL_TOL", "DURATION_REL_TOL", "SEARCH_FACTOR", "MAX_DURATION_S", "MIN_SEARCH_S",
           "Problem", "exact_joint_peaks", "state_limit_violation", "stopping_lower_bound",
           "shortest_duration", "plan_duration"]
