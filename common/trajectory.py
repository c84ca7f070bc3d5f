"""C3-smooth point-to-point trajectories in joint space and on the manifold (Sec. IV).

Path primitive (Sec. IV-A, from [14]), :math:`\\tau = (t - t_0)/T` clipped to [0, 1]:

.. math::

    s(\\tau) = 35\\tau^4 - 84\\tau^5 + 70\\tau^6 - 20\\tau^7, \\qquad
    s' = 140\\,u^3, \\quad s'' = 420\\,u^2(1 - 2\\tau), \\quad s''' = 840\\,u(1 - 5u),
    \\quad u = \\tau(1-\\tau)

with :math:`\\max s' = s'(1/2) = 35/16` and :math:`\\max s'' = s''((5-\\sqrt5)/10) = 84/(5\\sqrt5)`.
All derivatives vanish at both ends, so clipping :math:`\\tau` gives C3 trajectories for all t.

Joint space, eq. (15): :math:`\\rho_d(t) = \\rho_\\mathrm{start} + (\\rho_\\mathrm{goal}-\\rho_\\mathrm{start})\\,s`,
with the duration eq. (17) over :math:`\\Delta\\rho` of eq. (16).

Manifold, eq. (18): :math:`\\bar\\rho_d(t) = \\bar\\rho_\\mathrm{start} + (\\bar\\rho_\\mathrm{goal}-\\bar\\rho_\\mathrm{start})\\,s`.
Because the decoder is linear, the joint trajectory of eq. (18) is eq. (15) between the decoded
end points, so it obeys the displacement constraint eq. (3) at every instant. Its duration
comes from one of two modes (see :func:`clarke_duration`):

``"paper"``
    eq. (17) with :math:`\\Delta\\bar\\rho` of eq. (19) and the manifold limits eqs. (20)-(21).
    This bound is conservative: it uses :math:`\\|x\\|_\\infty \\le \\|x\\|_2`.
``"exact"``
    eq. (17) with the joint-space extent :math:`\\Delta\\rho = \\|D(\\bar\\rho_\\mathrm{goal}-\\bar\\rho_\\mathrm{start})\\|_\\infty`
    (D the decoder, eq. (8)), so the busiest joint meets :math:`v_\\max` or :math:`a_\\max` exactly:
    the shortest duration this primitive allows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ValidationError
from .layout import JointLayout
from .validate import finite_array, non_negative, positive, real_array

#: :math:`\max_\tau s'(\tau) = 35/16`, at :math:`\tau = 1/2`.
S1_MAX = 35.0 / 16.0
#: :math:`\max_\tau |s''(\tau)| = 84/(5\sqrt5)`, at :math:`\tau = (5 \mp \sqrt5)/10`.
S2_MAX = 84.0 / (5.0 * np.sqrt(5.0))
#: Time primitives of the velocity and acceleration peaks.
TAU_V_PEAK = 0.5
TAU_A_PEAK = (5.0 - np.sqrt(5.0)) / 10.0

MODES = ("paper", "exact")


def path_primitive(tau):
    """The C3 path primitive and its derivatives w.r.t. tau (Sec. IV-A).

    Parameters
    ----------
    tau : array_like
        Time primitive :math:`\\tau = t/T`; values outside [0, 1] are clipped, so that
        :math:`s = 0` before the start and :math:`s = 1` after the end, all derivatives 0.
        NaN and +-Inf are refused (an infinite time is no time on the path).

    Returns
    -------
    s, ds, dds, ddds : ndarray
        :math:`s, s', s'', s'''` (derivatives w.r.t. :math:`\\tau`), each of tau's shape.
    """
    raw = real_array("tau", tau)
    if not np.isfinite(raw).all():
        finite_array("tau", raw)
    t = np.clip(raw, 0.0, 1.0)
    # In-place arithmetic: on long arrays every temporary costs as much as the arithmetic.
    u = 1.0 - t
    u *= t                                   # u = tau (1 - tau)
    w = u * u
    ds = w * u
    ds *= 140.0                              # s'   = 140 u^3
    dds = t * -2.0
    dds += 1.0
    dds *= w
    dds *= 420.0                             # s''  = 420 u^2 (1 - 2 tau)
    ddds = u * -5.0
    ddds += 1.0
    ddds *= u
    ddds *= 840.0                            # s''' = 840 u (1 - 5 u)
    s = t * -20.0
    s += 70.0
    s *= t
    s -= 84.0
    s *= t
    s += 35.0
    t4 = t * t
    t4 *= t4
    s *= t4                                  # s = tau^4 (35 - 84 tau + 70 tau^2 - 20 tau^3)
    return s, ds, dds, ddds


def duration(delta, v_max, a_max, t_user=0.0):
    """Duration of a synchronized point-to-point motion, eq. (17).

    .. math::

        T = \\max\\left\\{\\frac{35\\,\\Delta}{16\\,v_\\max},\\;
        \\sqrt{\\frac{84\\,\\Delta}{5\\sqrt5\\,a_\\max}},\\; T_\\mathrm{user}\\right\\}

    Parameters
    ----------
    delta : float or array_like
        Largest absolute displacement :math:`\\Delta` [m] (eq. (16) or eq. (19)), >= 0.
    v_max : float or array_like
        Velocity limit [m/s], > 0.
    a_max : float or array_like
        Acceleration limit [m/s^2], > 0.
    t_user : float
        Lower bound on the duration [s], >= 0.

    Returns
    -------
    float or ndarray
        T [s], of the broadcast shape of the inputs (a float for scalars).
    """
    d = finite_array("delta", delta)
    if (d < 0).any():
        raise ValidationError(f"delta must be >= 0, got {d.min()}")
    v = finite_array("v_max", v_max)
    a = finite_array("a_max", a_max)
    if not (v > 0).all():
        raise ValidationError(f"v_max must be > 0, got {v.min()}")
    if not (a > 0).all():
        raise ValidationError(f"a_max must be > 0, got {a.min()}")
    t_user = non_negative("t_user", t_user)
    T = np.maximum(np.maximum(S1_MAX * d / v, np.sqrt(S2_MAX * d / a)), t_user)
    return float(T) if T.ndim == 0 else T


def manifold_limits(delta_bar, v_max: float, a_max: float, n: int):
    """The manifold limits of eqs. (20)-(21) for a motion :math:`\\Delta\\bar\\rho` ``(..., 2)`` [m].

    .. math::

        \\bar v_\\max = \\sqrt{2/n}\\,\\frac{\\|\\Delta\\bar\\rho\\|_\\infty}{\\|\\Delta\\bar\\rho\\|_2}\\,v_\\max,
        \\qquad
        \\bar a_\\max = \\sqrt{2/n}\\,\\frac{\\|\\Delta\\bar\\rho\\|_\\infty}{\\|\\Delta\\bar\\rho\\|_2}\\,a_\\max

    Returns ``(v_bar_max, a_bar_max)`` of shape (...); for a zero motion the ratio is taken as 1.
    """
    return _scaled_limits(delta_bar, v_max, a_max, np.sqrt(n / 2.0))


def _scaled_limits(delta_bar, v_max, a_max, decoder_norm):
    """eqs. (20)-(21) with :math:`\\sqrt{n/2}` written as the decoder's 2-norm."""
    db = finite_array("delta_bar", delta_bar, last_dim=2)
    inf = np.abs(db).max(axis=-1)
    two = np.hypot(db[..., 0], db[..., 1])
    ratio = np.divide(inf, two, out=np.ones_like(two), where=two > 0)
    scale = ratio / decoder_norm
    return scale * v_max, scale * a_max


def clarke_duration(start, goal, layout: JointLayout, v_max: float, a_max: float,
                    mode: str = "exact", t_user: float = 0.0, where: str = ""):
    """Duration of the eq. (18) trajectory from ``start`` to ``goal`` under joint limits.

    Parameters
    ----------
    start, goal : array_like, shape (..., 2)
        Clarke coordinates [m].
    layout : JointLayout
        The segment's joint layout (its decoder maps the motion into joint space).
    v_max, a_max : float
        Joint-space velocity [m/s] and acceleration [m/s^2] limits, > 0.
    mode : {"paper", "exact"}
        ``"paper"``: eqs. (17), (19)-(21). For a layout other than eq. (1) the factor
        :math:`\\sqrt{n/2}` behind eqs. (20)-(21) (the bound :math:`\\|D x\\|_2 \\le \\sqrt{n/2}\\|x\\|_2`)
        is replaced by the largest singular value of D, which keeps the bound valid.
        ``"exact"``: eq. (17) with :math:`\\Delta\\rho = \\|D\\,\\Delta\\bar\\rho\\|_\\infty`.
    t_user : float
        Lower bound on the duration [s].

    Returns
    -------
    float or ndarray of shape (...)
        T [s].
    """
    v_max = positive("v_max", v_max, where)
    a_max = positive("a_max", a_max, where)
    s = finite_array("start", start, last_dim=2, where=where)
    g = finite_array("goal", goal, last_dim=2, where=where)
    delta_bar = g - s
    if mode == "exact":
        delta = np.abs(layout.joints_from_clarke(delta_bar)).max(axis=-1)
        return duration(delta, v_max, a_max, t_user)
    if mode == "paper":
        sigma = np.linalg.norm(layout.decoder, 2)  # = sqrt(n/2) for the layout of eq. (1)
        v_bar, a_bar = _scaled_limits(delta_bar, v_max, a_max, sigma)
        return duration(np.abs(delta_bar).max(axis=-1), v_bar, a_bar, t_user)
    raise ValidationError(f"{where}mode must be one of {MODES}, got {mode!r}")


@dataclass(frozen=True)
class Trajectory:
    """A batch of synchronized point-to-point trajectories, eq. (15) or eq. (18).

    Attributes
    ----------
    start, goal : ndarray, shape (..., k)
        End points (joint values, k = n, or Clarke coordinates, k = 2) [m].
    duration_s : float
        The common duration T [s], >= 0; with T = 0 the trajectory sits at the goal.
    start_time_s : float
        :math:`t_0` [s], the time at which :math:`\\tau = 0`.
    """

    start: np.ndarray
    goal: np.ndarray
    duration_s: float
    start_time_s: float = 0.0

    def __post_init__(self):
        s = finite_array("start", self.start)
        g = finite_array("goal", self.goal)
        if s.shape != g.shape or s.ndim == 0:
            raise ValidationError(f"start and goal must have one shape (..., k), got {s.shape} and {g.shape}")
        object.__setattr__(self, "start", s)
        object.__setattr__(self, "goal", g)
        object.__setattr__(self, "duration_s", non_negative("duration_s", self.duration_s))
        t0 = finite_array("start_time_s", self.start_time_s)
        object.__setattr__(self, "start_time_s", float(t0))

    @property
    def end_time_s(self) -> float:
        """When the motion ends at rest on the goal [s]."""
        return self.start_time_s + self.duration_s

    def evaluate(self, t):
        """Position, velocity, acceleration and jerk at times ``t``.

        Parameters
        ----------
        t : float or array_like, shape (m,)
            Times [s] on the clock of ``start_time_s``.

        Returns
        -------
        position, velocity, acceleration, jerk : ndarray, shape t.shape + start.shape
            In m, m/s, m/s^2, m/s^3.
        """
        t = np.asarray(t, dtype=np.float64)
        T = self.duration_s
        if T > 0.0:
            tau = t - self.start_time_s
            tau *= 1.0 / T
            s, ds, dds, ddds = path_primitive(tau)
        else:
            s = (t >= self.start_time_s).astype(np.float64)
            ds = dds = ddds = np.zeros_like(s)
        delta = self.goal - self.start
        if T == 0.0:
            position = self.start + delta * s[(...,) + (None,) * self.start.ndim]
            zero = np.zeros_like(position)
            return position, zero, zero.copy(), zero.copy()
        primitives = (s, ds, dds, ddds)
        time_scales = (1.0, 1.0 / T, 1.0 / (T * T), 1.0 / (T * T * T))
        if t.size < 4 * self.start.size:
            expand = (...,) + (None,) * self.start.ndim
            position, velocity, acceleration, jerk = (
                (delta * k) * c[expand] for c, k in zip(primitives, time_scales))
        else:
            # Long time axes: one contiguous pass per component beats broadcasting over a
            # trailing axis of length 2 (numpy's inner loop would run 2 elements at a time).
            position, velocity, acceleration, jerk = (np.empty(t.shape + self.start.shape) for _ in range(4))
            flat_delta = delta.reshape(-1)
            for out, c, k in zip((position, velocity, acceleration, jerk), primitives, time_scales):
                view = out.reshape(t.shape + (-1,))
                for j, dj in enumerate(flat_delta):
                    np.multiply(c, dj * k, out=view[..., j])
        position += self.start
        return position, velocity, acceleration, jerk


def plan_synchronized(starts, goals, layouts, v_max: float, a_max: float, mode: str = "exact",
                      t_user: float = 0.0, start_time_s: float = 0.0):
    """Plan eq. (18) trajectories for several segments with one start time and one duration.

    Each segment's duration comes from :func:`clarke_duration`; all segments use the longest,
    which only slows the others down, so every segment stays within its limits.

    Parameters
    ----------
    starts, goals : array_like, shape (S, 2)
        Clarke coordinates per segment [m].
    layouts : sequence of JointLayout, length S
    v_max, a_max, mode, t_user : see :func:`clarke_duration`.

    Returns
    -------
    trajectory : Trajectory
        Start/goal of shape (S, 2) and the common duration.
    durations : ndarray, shape (S,)
        The duration each segment alone would need [s].
    """
    starts = finite_array("starts", starts, last_dim=2)
    goals = finite_array("goals", goals, last_dim=2)
    if starts.shape != goals.shape or starts.ndim != 2 or len(layouts) != starts.shape[0]:
        raise ValidationError(
            f"starts, goals must be (S, 2) with S = len(layouts) = {len(layouts)}, "
            f"got {starts.shape} and {goals.shape}")
    durations = np.array([
        clarke_duration(starts[i], goals[i], layouts[i], v_max, a_max, mode, t_user, where=f"segment {i}: ")
        for i in range(starts.shape[0])])
    return Trajectory(starts, goals, float(durations.max(initial=t_user)), start_time_s), durations
