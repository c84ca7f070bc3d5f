"""The polynomial basis of the replanning trajectory: a degree-7 Hermite basis on eq. (18) (Sec. IV).

With :math:`\\tau = (t - t_0)/T \\in [0, 1]`, each Clarke component of a replanning trajectory
is the unique degree-7 polynomial with the eight boundary values

.. math::

    x(0) = p_0,\\quad x'(0) = v_0 T,\\quad x''(0) = a_0 T^2,\\quad x'''(0) = j_0 T^3,
    \\qquad x(1) = g,\\quad x'(1) = x''(1) = x'''(1) = 0

(primes are derivatives w.r.t. :math:`\\tau`). In closed form (a degree-7 Hermite basis),

.. math::

    x(\\tau) = p_0 + (g - p_0)\\,s(\\tau) + v_0 T\\,b_1(\\tau) + a_0 T^2\\,b_2(\\tau) + j_0 T^3\\,b_3(\\tau),

    b_k(\\tau) = \\frac{\\tau^k}{k!}\\,(1-\\tau)^4 \\sum_{m=0}^{3-k} \\binom{m+3}{3}\\tau^m:
    \\quad
    \\begin{aligned}
    b_1 &= \\tau - 20\\tau^4 + 45\\tau^5 - 36\\tau^6 + 10\\tau^7,\\\\
    b_2 &= \\tfrac12\\tau^2 - 5\\tau^4 + 10\\tau^5 - \\tfrac{15}{2}\\tau^6 + 2\\tau^7,\\\\
    b_3 &= \\tfrac16\\tau^3 - \\tfrac23\\tau^4 + \\tau^5 - \\tfrac23\\tau^6 + \\tfrac16\\tau^7,
    \\end{aligned}

with :math:`s` the path primitive of Sec. IV-A. The factor :math:`(1-\\tau)^4` makes every
:math:`b_k` vanish with three derivatives at :math:`\\tau = 1`; the truncated series of
:math:`(1-\\tau)^{-4}` makes :math:`b_k = \\tau^k/k! + O(\\tau^4)` at :math:`\\tau = 0`. Hence for
:math:`v_0 = a_0 = j_0 = 0` the trajectory *is* eq. (18), and its duration is eq. (17).

This module holds the monomial coefficients of :math:`s, b_1, b_2, b_3` and of their
:math:`\\tau`-derivatives, and the coefficients of a trajectory from already validated inputs
(:func:`coefficients`). The checked public entry is :func:`common.replan.replan_coefficients`.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import polynomial as _poly

# Monomial coefficients (ascending powers of tau) of s and the Hermite basis b_1..b_3.
S = np.array([0.0, 0.0, 0.0, 0.0, 35.0, -84.0, 70.0, -20.0])
B1 = np.array([0.0, 1.0, 0.0, 0.0, -20.0, 45.0, -36.0, 10.0])
B2 = np.array([0.0, 0.0, 0.5, 0.0, -5.0, 10.0, -7.5, 2.0])
B3 = np.array([0.0, 0.0, 0.0, 1.0 / 6.0, -2.0 / 3.0, 1.0, -2.0 / 3.0, 1.0 / 6.0])
BASIS = np.stack([S, B1, B2, B3])                                # (4, 8)
# k-th tau-derivatives of the basis, rows [s, b_1, b_2, b_3]: (4, 7), (4, 6), (4, 5).
# Joint i's velocity, acceleration and jerk in time units are w_i(T) @ BASIS_Dk / T^(k-1)
# with the scaled weights w_i(T) = [delta_i/T, nu_i, T alpha_i, T^2 iota_i]
# (common.replan_search).
BASIS_D1, BASIS_D2, BASIS_D3 = (_poly.polyder(BASIS, k, axis=1) for k in (1, 2, 3))
#: Powers of T in the scaled weights w_i(T) (above).
WEIGHT_POWERS = np.array([-1.0, 0.0, 1.0, 2.0])
# One product gives the velocity (7 coefficients), the acceleration (6) and the jerk times tau
# (6: degree 5, its extra root 0 is an end point, a candidate anyway).
PEAK_BASIS = np.concatenate([BASIS_D1, BASIS_D2, np.pad(BASIS_D3, ((0, 0), (1, 0)))], axis=1)

for _array in (S, B1, B2, B3, BASIS, BASIS_D1, BASIS_D2, BASIS_D3, WEIGHT_POWERS, PEAK_BASIS):
    _array.setflags(write=False)
del _array


def coefficients(p0, v0, a0, j0, goal, T):
    """Coefficients (2, 8) of :math:`p_0 + (g - p_0)\\,s + v_0 T\\,b_1 + a_0 T^2\\,b_2 + j_0 T^3\\,b_3`.

    Trusts its inputs: float arrays of shape (2,) and T > 0 (validated by the caller).
    """
    weights = np.stack([goal - p0, v0 * T, a0 * (T * T), j0 * (T * T * T)], axis=1)   # (2, 4)
    c = weights @ BASIS
    c[:, 0] += p0
    return c


def hermite_part(c: np.ndarray) -> np.ndarray:
    """The Hermite terms (2, 8) of coefficients ``c`` (2, 8): :math:`v_0 T b_1 + a_0 T^2 b_2 + j_0 T^3 b_3`.

    Uses :math:`v_0 T = c_1,\\ a_0 T^2 = 2 c_2,\\ j_0 T^3 = 6 c_3` (the basis starts as
    :math:`\\tau^k/k!`).
    """
    return np.stack([c[:, 1], 2.0 * c[:, 2], 6.0 * c[:, 3]], axis=1) @ BASIS[1:]


__all__ = ["S", "B1", "B2", "B3", "BASIS", "BASIS_D1", "BASIS_D2", "BASIS_D3", "WEIGHT_POWERS",
           "PEAK_BASIS", "coefficients", "hermite_part"]
