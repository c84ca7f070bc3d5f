"""Controllers on Clarke coordinates (Sec. V), batched over segments: arrays are ``(S, 2)`` [m].

Why pre-compensation, for a PT1 plant
-------------------------------------
Every joint is a PT1 element, :math:`T_1\\dot y_i + y_i = u_i`, with one time constant
:math:`T_1` [s] for all joints. The decoder D (eq. (8)) and encoder E (eq. (7)) are constant and
:math:`E D = I`, so for commands :math:`u = D\\bar u` on the manifold the Clarke coordinates of the
plant, :math:`\\bar\\rho = E y`, obey the same law, :math:`T_1\\dot{\\bar\\rho} + \\bar\\rho = \\bar u`:
two decoupled PT1 elements.

A plain P law, :math:`\\bar u = K_p(\\bar\\rho_d - \\bar\\rho)`, leaves a static error
(:math:`\\bar\\rho \\to (I+K_p)^{-1}K_p\\bar\\rho_d`) and lags the motion. *Pre-compensation*
feeds forward the inverse of the plant along the desired trajectory,
:math:`\\bar u_\\mathrm{ff} = \\bar\\rho_d + T_1\\dot{\\bar\\rho}_d`; with
:math:`\\bar u = \\bar u_\\mathrm{ff} + K_p e`, :math:`e = \\bar\\rho_d - \\bar\\rho`, the error obeys

.. math:: T_1\\,\\dot e = -(I + K_p)\\,e,

which decays exponentially whenever the eigenvalues of :math:`I+K_p` have positive real parts;
for :math:`K_p = k_p I` with time constant :math:`T_1/(1+k_p)` (18 ms for Table I's
:math:`k_p = 10`, :math:`T_1 = 200` ms). Perfect tracking needs the desired velocity, which the
C3 trajectory of eq. (18) supplies exactly.

Sampled form
------------
The loop runs at :math:`T_s` with zero-order hold, where the plant is exactly
:math:`\\bar\\rho_{k+1} = a\\bar\\rho_k + (1-a)\\bar u_k`, :math:`a = e^{-T_s/T_1}`. Its inverse along
the desired path is :math:`\\bar u_{\\mathrm{ff},k} = (\\bar\\rho_{d,k+1} - a\\bar\\rho_{d,k})/(1-a)`; a
Taylor step of :math:`\\bar\\rho_{d,k+1}` gives

.. math::

    \\bar u_{\\mathrm{ff},k} = \\bar\\rho_d + c_1\\dot{\\bar\\rho}_d + c_2\\ddot{\\bar\\rho}_d,\\qquad
    c_1 = \\frac{T_s}{1-a} \\approx T_1 + \\frac{T_s}{2},\\quad c_2 = \\frac{T_s^2}{2(1-a)},

exact up to :math:`O(T_s^3\\dddot{\\bar\\rho}_d)`. The error then obeys
:math:`e_{k+1} = (aI - (1-a)K_p)\\,e_k`, which converges iff the spectral radius of
:math:`aI-(1-a)K_p` is below 1; for scalar gains, :math:`-1 < k_p < (1+a)/(1-a)`. With Table I
(:math:`T_s` = 10 ms, :math:`a = 0.9512`) the pole is 0.463 and the gain limit 40.

PD: :math:`\\bar u = \\bar u_\\mathrm{ff} + K_p e_k + K_d (e_k - e_{k-1})/T_s`; its error state
:math:`(e_k, e_{k-1})` evolves by the 4x4 matrix in :func:`closed_loop_matrix`.

Gains are a scalar or a full 2x2 matrix shared by the batch. Construction fails with a clear
error when the sampled closed loop with the given plant model would be unstable.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import ValidationError
from .validate import finite_array, positive

PRECOMPENSATION = ("sampled", "continuous", "none")


def _gain(name: str, value) -> np.ndarray:
    g = finite_array(name, value)
    if g.ndim == 0:
        return float(g) * np.eye(2)
    if g.shape != (2, 2):
        raise ValidationError(f"{name} must be a scalar or a 2x2 matrix, got shape {g.shape}")
    return g


def closed_loop_matrix(k_p, k_d, time_constant_s: float, sample_time_s: float) -> np.ndarray:
    """Error dynamics of the sampled loop with ideal pre-compensation, state :math:`(e_k, e_{k-1})`.

    .. math::

        \\begin{bmatrix}e_{k+1}\\\\e_k\\end{bmatrix} =
        \\begin{bmatrix}aI - b(K_p + K_d/T_s) & bK_d/T_s\\\\ I & 0\\end{bmatrix}
        \\begin{bmatrix}e_k\\\\e_{k-1}\\end{bmatrix},\\quad a = e^{-T_s/T_1},\\; b = 1 - a.

    Returns the 4x4 matrix; the loop converges iff its spectral radius is < 1.
    """
    kp, kd = _gain("k_p", k_p), _gain("k_d", k_d)
    ts = positive("sample_time_s", sample_time_s)
    a = np.exp(-ts / positive("time_constant_s", time_constant_s))
    b = 1.0 - a
    top = np.hstack([a * np.eye(2) - b * (kp + kd / ts), b * kd / ts])
    return np.vstack([top, np.hstack([np.eye(2), np.zeros((2, 2))])])


class ClarkeController:
    """P (``k_d = 0``) or PD controller with pre-compensation, for S segments at once.

    Parameters
    ----------
    k_p : float or (2, 2) array_like
        Proportional gain :math:`K_p` [-] (Table I: 10).
    time_constant_s : float
        Plant time constant :math:`T_1` [s] used by the pre-compensation (200 ms in the demo).
    sample_time_s : float
        Controller period :math:`T_s` [s] (10 ms in the demo).
    k_d : float or (2, 2) array_like
        Derivative gain :math:`K_d` [s]; 0 gives the P controller.
    segments : int
        Batch size S.
    precompensation : {"sampled", "continuous", "none"}
        Feed-forward law: the sampled plant inverse (default), :math:`\\bar\\rho_d + T_1\\dot{\\bar\\rho}_d`,
        or none (plain P/PD).
    """

    def __init__(self, k_p, time_constant_s: float, sample_time_s: float, k_d=0.0,
                 segments: int = 1, precompensation: str = "sampled"):
        if precompensation not in PRECOMPENSATION:
            raise ValidationError(f"precompensation must be one of {PRECOMPENSATION}, got {precompensation!r}")
        self.k_p = _gain("k_p", k_p)
        self.k_d = _gain("k_d", k_d)
        self.time_constant_s = positive("time_constant_s", time_constant_s)
        self.sample_time_s = positive("sample_time_s", sample_time_s)
        rho = max(abs(np.linalg.eigvals(
            closed_loop_matrix(self.k_p, self.k_d, self.time_constant_s, self.sample_time_s))))
        if rho >= 1.0:
            raise ValidationError(
                f"k_p={self.k_p.tolist()}, k_d={self.k_d.tolist()} make the sampled loop unstable "
                f"(spectral radius {rho:.3f} >= 1 for T1={self.time_constant_s} s, Ts={self.sample_time_s} s)")
        self.spectral_radius = float(rho)
        a = np.exp(-self.sample_time_s / self.time_constant_s)
        ts = self.sample_time_s
        self.c1, self.c2 = {
            "sampled": (ts / (1.0 - a), ts * ts / (2.0 * (1.0 - a))),
            "continuous": (self.time_constant_s, 0.0),
            "none": (0.0, 0.0),
        }[precompensation]
        self.precompensation = precompensation
        self._scalar_gains = (np.allclose(self.k_p, self.k_p[0, 0] * np.eye(2))
                              and np.allclose(self.k_d, self.k_d[0, 0] * np.eye(2)))
        self._kp_t = np.ascontiguousarray(self.k_p.T)
        self._kd_t = np.ascontiguousarray(self.k_d.T / ts)
        self._kp_s = float(self.k_p[0, 0])
        self._kd_s = float(self.k_d[0, 0]) / ts
        self._has_d = bool(np.any(self.k_d))
        self.segments = int(segments)
        self._last_error = None
        self._last_error_one: tuple[float, float] | None = None

    def reset(self) -> None:
        """Forget the previous error (the derivative term restarts from zero)."""
        self._last_error = None
        self._last_error_one = None

    def step(self, desired_position, desired_velocity, desired_acceleration, measured_position) -> np.ndarray:
        """One control step; every argument is ``(S, 2)`` [m, m/s, m/s^2, m]; returns the command ``(S, 2)`` [m].

        Inputs must be finite (the services validate messages before they get here); a
        non-finite command is never returned.
        """
        e = desired_position - measured_position
        if self.precompensation == "none":
            u = np.zeros_like(e)
        else:
            u = desired_position + self.c1 * desired_velocity
            if self.c2:
                u += self.c2 * desired_acceleration
        if self._scalar_gains:
            u += self._kp_s * e
            if self._has_d and self._last_error is not None:
                u += self._kd_s * (e - self._last_error)
        else:
            u += e @ self._kp_t
            if self._has_d and self._last_error is not None:
                u += (e - self._last_error) @ self._kd_t
        self._last_error = e
        if not np.isfinite(u).all():
            for name, value in (("desired_position", desired_position), ("desired_velocity", desired_velocity),
                                ("desired_acceleration", desired_acceleration),
                                ("measured_position", measured_position)):
                finite_array(name, value)
            raise ValidationError("controller output overflowed")
        return u

    def step_one(self, desired_position, desired_velocity, desired_acceleration,
                 measured_position) -> tuple[float, float]:
        """:meth:`step` for one segment in plain floats: each argument ``(re, im)``; returns ``(re, im)`` [m].

        The same law, term for term, for the scalar gains of Table I; numpy's per-call cost on
        2-vectors was most of a step in the controller service (issue 12). Other gains, and a
        non-finite result (to raise :meth:`step`'s error), go through :meth:`step`. An instance
        steps with one of the two methods; they keep their derivative memory apart.
        """
        args = (desired_position, desired_velocity, desired_acceleration, measured_position)
        if not self._scalar_gains:
            return tuple(self.step(*(np.array([a], float) for a in args))[0])
        (dr, di), (mr, mi) = desired_position, measured_position
        er, ei = dr - mr, di - mi
        if self.precompensation == "none":
            ur = ui = 0.0
        else:
            (vr, vi), c1 = desired_velocity, self.c1
            ur, ui = dr + c1 * vr, di + c1 * vi
            if self.c2:
                (ar, ai), c2 = desired_acceleration, self.c2
                ur, ui = ur + c2 * ar, ui + c2 * ai
        kp = self._kp_s
        ur, ui = ur + kp * er, ui + kp * ei
        last = self._last_error_one
        if self._has_d and last is not None:
            kd = self._kd_s
            ur, ui = ur + kd * (er - last[0]), ui + kd * (ei - last[1])
        self._last_error_one = (er, ei)
        if not (math.isfinite(ur) and math.isfinite(ui)):
            self.step(*(np.array([a], float) for a in args))   # raises, naming the bad input
            raise ValidationError("controller output overflowed")
        return ur, ui


class DelayCompensator:
    """The plant's Clarke coordinates at a control step, predicted from an older measurement.

    A networked controller acts at time :math:`t` on a measurement stamped :math:`t_m < t`: the
    sensing time, plus the wait in the bridge and the network hops (several milliseconds, more
    on a busy machine or across hosts). A P loop closed on that value sees a delayed plant, and
    at Table I's :math:`k_p = 10` its damping falls quickly with the delay: the largest root of
    :math:`z^{d+1} - a z^d + (1-a) k_p` (:math:`T_s` = 10 ms, :math:`T_1` = 200 ms) is 0.46 for no
    delay and 0.70, 0.93, 1.01 for one, two and three samples (``tests/vcan/test_hil.py`` has the
    same for the VM's 20 ms feedback period).

    The plant model the pre-compensation already uses, two decoupled PT1 elements on the
    manifold (see this module's notes), moves the measurement forward over the delay with the
    commands this controller sent meanwhile, each held from when it was sent (a Smith
    predictor):

    .. math:: \\bar\\rho(\\tau_{i+1}) = \\bar u_i + (\\bar\\rho(\\tau_i) - \\bar u_i)\\,e^{-(\\tau_{i+1}-\\tau_i)/T_1}

    over the pieces :math:`[\\tau_i, \\tau_{i+1}]` of :math:`[t_m, t]` in which command
    :math:`\\bar u_i` was in force. The prediction is anchored on every measurement, so a model
    error changes the transient only: with the commands at rest the prediction is the
    measurement itself, and the final position is unchanged. Before the first recorded command
    (start, or after :meth:`reset`) nothing is predicted. The horizon is capped at
    ``max_horizon_s``: a measurement that old is refused by the controller's age rule anyway.
    """

    def __init__(self, time_constant_s: float, max_horizon_s: float = 0.1, history: int = 64):
        self.time_constant_s = positive("time_constant_s", time_constant_s)
        self.max_horizon_s = positive("max_horizon_s", max_horizon_s)
        self._history: list[tuple[float, float, float]] = []   # (sent [s], u_re, u_im), oldest first
        self._limit = int(history)

    def reset(self) -> None:
        """Forget the commands (the loop restarts, e.g. after a measurement timeout)."""
        self._history.clear()

    def record(self, sent_s: float, command) -> None:
        """Command ``(re, im)`` [m] sent at ``sent_s`` [s]; it holds until the next one."""
        self._history.append((float(sent_s), float(command[0]), float(command[1])))
        if len(self._history) > self._limit:
            del self._history[: len(self._history) - self._limit]

    def predict(self, measured, measured_s: float, now_s: float) -> np.ndarray:
        """The prediction at ``now_s`` [s] of ``measured`` ``(re, im)`` [m] stamped ``measured_s``; shape (2,)."""
        return np.array(self.predict_one(measured, measured_s, now_s))

    def predict_one(self, measured, measured_s: float, now_s: float) -> tuple[float, float]:
        """:meth:`predict` as a tuple ``(re, im)`` [m]."""
        re, im = float(measured[0]), float(measured[1])
        hist = self._history
        start = max(measured_s, now_s - self.max_horizon_s)
        if now_s <= start or not hist or hist[0][0] > now_s:
            return re, im
        # the command in force at `start`: the last one sent at or before it (none: from the first),
        # looked for from the newest: `start` is a few samples back, the history 64 commands long
        i = len(hist) - 1
        while i > 0 and hist[i][0] > start:
            i -= 1
        tau = max(start, hist[i][0])
        t1 = self.time_constant_s
        while True:
            _, u_re, u_im = hist[i]
            end = hist[i + 1][0] if i + 1 < len(hist) and hist[i + 1][0] < now_s else now_s
            if end > tau:
                k = math.exp(-(end - tau) / t1)
                re, im = u_re + (re - u_re) * k, u_im + (im - u_im) * k
                tau = end
            if end >= now_s:
                return re, im
            i += 1
