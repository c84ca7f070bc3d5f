"""A discrete LQR with integral action on the manifold, designed for a late feedback path.

Another family of controller than the paper's (Sec. V: two independent P controllers with
pre-compensation, :math:`k_\\mathrm{p}` = 10 of Table I): the feedback is the optimal state feedback
of a quadratic cost on a model that includes the measurement delay, so the loop stays well
damped where the P loop rings.

Plant
-----
On the manifold the actuators' PT1 elements (Sec. VI: :math:`T_1` = 200 ms) act as two decoupled,
identical PT1 elements, one per Clarke coordinate (the decoder eq. (6) and encoder eq. (5) are
constant with :math:`ED = I`). Sampled with zero-order hold at :math:`T_s`:

.. math:: \\bar\\rho_{k+1} = a\\bar\\rho_k + b\\bar u_k,\\qquad a = e^{-T_s/T_1},\\; b = 1 - a.

The controller receives at step k the measurement of step :math:`k - d`,
:math:`d = \\mathrm{round}(\\tau/T_s)` for the feedback delay :math:`\\tau` it is designed for.

Law
---
The command is the pre-compensation of the paper's controller (the sampled plant inverse along
the desired trajectory of eq. (18), :mod:`common.control`) plus a feedback term :math:`w_k`:

.. math:: \\bar u_k = \\bar\\rho_{d,k} + c_1\\dot{\\bar\\rho}_{d,k} + c_2\\ddot{\\bar\\rho}_{d,k} + w_k,\\qquad
          c_1 = \\frac{T_s}{1-a},\\; c_2 = \\frac{T_s^2}{2(1-a)}.

With it the tracking error :math:`e_k = \\bar\\rho_{d,k} - \\bar\\rho_k` obeys
:math:`e_{k+1} = a e_k - b w_k` per coordinate. The controller keeps the desired positions of the
last d steps, so the measured error :math:`\\varepsilon_k = \\bar\\rho_{d,k-d} - \\bar\\rho_{m,k}`
is :math:`e_{k-d}` (plus noise). The augmented state per coordinate, of size :math:`d + 2`,

.. math:: z_k = (e_{k-d},\\; w_{k-d}, \\dots, w_{k-1},\\; \\sigma_k),\\qquad
          \\sigma_{k+1} = \\sigma_k + T_s\\,e_{k-d},

is known exactly (the past feedback terms are this controller's own), and evolves as
:math:`z_{k+1} = A z_k + B w_k` with

.. math::

    e_{k-d+1} = a e_{k-d} - b w_{k-d},\\quad (w_{k-d+1}, \\dots, w_k) \\text{ shifted in},\\quad
    \\sigma_{k+1} = \\sigma_k + T_s e_{k-d}

(for :math:`d = 0`: :math:`z_k = (e_k, \\sigma_k)`, :math:`e_{k+1} = a e_k - b w_k`). The feedback
:math:`w_k = -K z_k` minimizes

.. math:: J = \\sum_k q_e e_{k-d}^2 + q_\\sigma \\sigma_k^2 + r\\,w_k^2,

with :math:`K = (r + B^\\top P B)^{-1} B^\\top P A` and P the stabilizing solution of the discrete
algebraic Riccati equation

.. math:: P = Q + A^\\top P A - A^\\top P B (r + B^\\top P B)^{-1} B^\\top P A,

found by iterating it from :math:`P = Q` (:func:`riccati_by_iteration`; no scipy). The same K acts
on both Clarke coordinates (:math:`K \\otimes I_2`). The integral state removes a constant error
the feed-forward leaves, e.g. from a constant joint bias (friction, tendon slack) or a model
error of :math:`T_1`; the delay states let the gain act on the error the delayed measurement
implies now, as a Smith predictor would, inside one quadratic design.
"""

from __future__ import annotations

import collections
import math

import numpy as np

#: Largest feedback delay [s] the design accepts (as the simulated actuators' ``sim_delay_s``).
MAX_FEEDBACK_DELAY_S = 1.0


def augmented_plant(a: float, b: float, sample_time_s: float, delay_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the augmented error state :math:`z = (e_{k-d}, w_{k-d..k-1}, \\sigma)`, shapes (d+2, d+2), (d+2, 1).

    ``a``, ``b``: the sampled PT1 plant :math:`e_{k+1} = a e_k - b w_k` [-]; ``sample_time_s``
    :math:`T_s` [s] (the integral's step); ``delay_samples`` d >= 0.
    """
    d = int(delay_samples)
    n = d + 2
    A, B = np.zeros((n, n)), np.zeros((n, 1))
    A[0, 0] = a
    if d == 0:
        B[0, 0] = -b
    else:
        A[0, 1] = -b
        for i in range(1, d):          # w_{k-d+i} moves one place towards the oldest
            A[i, i + 1] = 1.0
        B[d, 0] = 1.0                  # w_k enters as the newest
    A[n - 1, 0] = sample_time_s        # sigma += Ts * e_{k-d}
    A[n - 1, n - 1] = 1.0
    return A, B


def riccati_by_iteration(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, tolerance: float = 1e-12,
                         max_iterations: int = 200_000) -> tuple[np.ndarray, np.ndarray, int]:
    """The stabilizing solution P of the discrete algebraic Riccati equation and its gain K, by fixed-point iteration.

    .. math:: P_{j+1} = Q + A^\\top P_j A - A^\\top P_j B (R + B^\\top P_j B)^{-1} B^\\top P_j A,\\quad P_0 = Q,

    until :math:`\\lVert P_{j+1} - P_j\\rVert_\\infty \\le` ``tolerance`` :math:`\\lVert P_{j+1}\\rVert_\\infty`;
    :math:`K = (R + B^\\top P B)^{-1} B^\\top P A`, so that :math:`u = -Kz`. Converges for (A, B)
    stabilizable and (A, :math:`Q^{1/2}`) detectable. Returns ``(P, K, iterations)``; raises
    ValueError naming ``max_iterations`` when it does not converge within them.
    """
    P = Q.copy()
    for j in range(1, max_iterations + 1):
        bp = B.T @ P
        K = np.linalg.solve(R + bp @ B, bp @ A)
        nxt = Q + A.T @ P @ (A - B @ K)
        nxt = 0.5 * (nxt + nxt.T)
        if np.abs(nxt - P).max() <= tolerance * max(np.abs(nxt).max(), 1e-300):
            bp = B.T @ nxt
            return nxt, np.linalg.solve(R + bp @ B, bp @ A), j
        P = nxt
    raise ValueError(f"max_iterations: the Riccati iteration did not converge in {max_iterations} iterations")


def _positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


class LqrController:
    """LQR with integral action and delay states, one segment (module docstring).

    Parameters
    ----------
    context : common.components.ControllerContext
        Uses ``sample_time_s`` :math:`T_s` [s] and ``plant_time_constant_s`` :math:`T_1` [s].
    q_position : float
        Weight :math:`q_e` of the squared tracking error [1/m^2] (> 0).
    q_integral : float
        Weight :math:`q_\\sigma` of the squared integral of the error [1/(m s)^2] (> 0: the
        integral state must be penalized to be stabilized).
    r_command : float
        Weight :math:`r` of the squared feedback term [1/m^2] (> 0); smaller is a faster, noisier loop.
    feedback_delay_s : float
        The delay :math:`\\tau` [s] of the measurement this design expects, in [0, 1] s, rounded
        to :math:`d = \\mathrm{round}(\\tau/T_s)` samples (0: no delay states).
    precompensation : bool
        Feed forward the sampled plant inverse (the paper's pre-compensation); False: feedback only.
    max_iterations : int
        Bound of the Riccati iteration (> 0).

    Attributes
    ----------
    A, B, Q : ndarray
        The augmented plant and the state weight of the design.
    P, K : ndarray
        The Riccati solution and the gain, shapes (d+2, d+2) and (1, d+2).
    delay_samples : int
        d.
    """

    def __init__(self, context, q_position: float = 1.0, q_integral: float = 100.0, r_command: float = 0.01,
                 feedback_delay_s: float = 0.0, precompensation: bool = True, max_iterations: int = 200_000):
        ts = _positive("sample_time_s", context.sample_time_s)
        t1 = _positive("plant_time_constant_s", context.plant_time_constant_s)
        q_e, q_s, r = (_positive("q_position", q_position), _positive("q_integral", q_integral),
                       _positive("r_command", r_command))
        if isinstance(feedback_delay_s, bool) or not isinstance(feedback_delay_s, (int, float)) or not (
                math.isfinite(feedback_delay_s) and 0.0 <= feedback_delay_s <= MAX_FEEDBACK_DELAY_S):
            raise ValueError(f"feedback_delay_s must be a finite number of seconds in [0, {MAX_FEEDBACK_DELAY_S:g}], "
                             f"got {feedback_delay_s!r}")
        if not isinstance(precompensation, bool):
            raise ValueError(f"precompensation must be true or false, got {precompensation!r}")
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 1:
            raise ValueError(f"max_iterations must be an integer > 0, got {max_iterations!r}")
        a = math.exp(-ts / t1)
        b = 1.0 - a
        self.delay_samples = d = int(round(feedback_delay_s / ts))
        self.A, self.B = augmented_plant(a, b, ts, d)
        self.Q = np.zeros((d + 2, d + 2))
        self.Q[0, 0], self.Q[-1, -1] = q_e, q_s
        self.P, self.K, self.iterations = riccati_by_iteration(self.A, self.B, self.Q, np.array([[r]]),
                                                               max_iterations=max_iterations)
        radius = float(np.abs(np.linalg.eigvals(self.A - self.B @ self.K)).max())
        if not radius < 1.0:
            raise ValueError(f"r_command: the design's closed loop is not stable (spectral radius {radius:.6g})")
        self.closed_loop_radius = radius
        self._c1, self._c2 = (ts / b, ts * ts / (2.0 * b)) if precompensation else (0.0, 0.0)
        self._pre = precompensation
        self._ts = ts
        k = self.K[0].tolist()
        self._k_error, self._k_past, self._k_integral = k[0], k[1:d + 1], k[d + 1]
        self.reset()

    def reset(self) -> None:
        """Forget the past: the stored desired positions, the past feedback terms (zero) and the integral."""
        self._desired = collections.deque(maxlen=self.delay_samples + 1)   # (re, im) of steps k-d..k [m]
        self._past = collections.deque([(0.0, 0.0)] * self.delay_samples, maxlen=self.delay_samples)  # w [m]
        self._integral = [0.0, 0.0]                                         # sigma [m s]

    def step(self, desired, measured, t: float) -> tuple[float, float]:
        """The command ``(re, im)`` [m] for the desired state and the (delayed) measurement ``(re, im)`` [m]; ``t`` unused.

        Before d steps have passed since :meth:`reset`, the oldest desired position stored stands
        in for :math:`\\bar\\rho_{d,k-d}`.
        """
        (dr, di), (mr, mi) = desired.position, measured
        self._desired.append((dr, di))
        old_r, old_i = self._desired[0]
        er, ei = old_r - mr, old_i - mi                       # e_{k-d} per coordinate [m]
        sr, si = self._integral
        wr = self._k_error * er + self._k_integral * sr
        wi = self._k_error * ei + self._k_integral * si
        for kj, (pr, pi) in zip(self._k_past, self._past):    # w_{k-d} .. w_{k-1}
            wr += kj * pr
            wi += kj * pi
        wr, wi = -wr, -wi
        self._integral = [sr + self._ts * er, si + self._ts * ei]
        if self.delay_samples:
            self._past.append((wr, wi))
        if self._pre:
            (vr, vi), (ar, ai) = desired.velocity, desired.acceleration
            return (dr + self._c1 * vr + self._c2 * ar + wr, di + self._c1 * vi + self._c2 * ai + wi)
        return wr, wi
