"""The Clarke transform and the quantities derived from Clarke coordinates (Sec. II).

Shapes: joint values ``rho`` are ``(..., n)``, Clarke coordinates ``rho_bar`` are
``(..., 2)`` with ``[..., 0] = rho_Re`` and ``[..., 1] = rho_Im``; every length is in metres.

=====================  ===========================================================
eq. (1)                symmetric joint angles, :func:`common.layout.symmetric_angles`
eqs. (2), (6), (8)     :func:`joints_from_clarke`
eqs. (5), (7)          :func:`clarke_from_joints`
eqs. (9)-(12)          :func:`arc_from_clarke`, :func:`clarke_from_arc`
eq. (13)               :func:`modulus_from_joints`
eq. (3)                :func:`displacement_residual`
=====================  ===========================================================
"""

from __future__ import annotations

import math

import numpy as np

from .errors import ValidationError
from .layout import JointLayout, symmetric_angles
from .validate import finite_array, joint_count, positive, real_array

__all__ = [
    "clarke_from_joints", "joints_from_clarke", "modulus_from_joints", "arc_from_clarke", "workspace_excess",
    "clarke_from_arc", "virtual_displacement", "displacement_residual", "symmetric_angles",
]


def _layout(n: int, psi) -> JointLayout:
    if psi is None:
        return JointLayout.symmetric(n)
    layout = JointLayout(psi)
    if layout.n != n:
        raise ValidationError(f"psi has {layout.n} joint angles but the joint values have n={n}")
    return layout


def clarke_from_joints(rho, psi=None) -> np.ndarray:
    """Clarke coordinates of joint values, eq. (5) with eq. (7).

    .. math::

        \\bar\\rho = M_\\mathcal{P}\\,\\rho, \\qquad
        M_\\mathcal{P} = \\frac{2}{n}\\begin{bmatrix}\\cos\\psi_1 & \\cdots & \\cos\\psi_n\\\\
        \\sin\\psi_1 & \\cdots & \\sin\\psi_n\\end{bmatrix}

    Parameters
    ----------
    rho : array_like, shape (..., n), n >= 3
        Joint displacements [m]. For the symmetric layout they should obey eq. (3),
        :math:`\\sum_i \\rho_i = 0`; a common-mode part is discarded by the transform.
    psi : array_like, shape (n,), optional
        Joint angles [rad]; default eq. (1). For non-symmetric angles the least-squares left
        inverse of eq. (2) replaces eq. (7) (see :mod:`common.layout`).

    Returns
    -------
    ndarray, shape (..., 2)
        :math:`[\\rho_\\mathrm{Re}, \\rho_\\mathrm{Im}]` [m].
    """
    arr = real_array("rho", rho)
    if arr.ndim == 0:
        raise ValidationError(f"rho must have shape (..., n) with n >= 3, got a scalar {rho!r}")
    n = joint_count(arr.shape[-1], where="rho: ")
    return _layout(n, psi).clarke_from_joints(arr)


def joints_from_clarke(rho_bar, n: int, psi=None) -> np.ndarray:
    """Joint values of Clarke coordinates, eq. (6) with eq. (8) (i.e. eq. (2)).

    .. math::

        \\rho_i = \\rho_\\mathrm{Re}\\cos\\psi_i + \\rho_\\mathrm{Im}\\sin\\psi_i

    Parameters
    ----------
    rho_bar : array_like, shape (..., 2)
        Clarke coordinates [m].
    n : int, >= 3
        Number of joints.
    psi : array_like, shape (n,), optional
        Joint angles [rad]; default eq. (1).

    Returns
    -------
    ndarray, shape (..., n)
        Joint displacements [m]; for the symmetric layout they obey eq. (3).
    """
    return _layout(joint_count(n), psi).joints_from_clarke(rho_bar)


def modulus_from_joints(rho, project: bool = False) -> np.ndarray:
    """Modulus of the Clarke coordinates from joint values alone, eq. (13).

    .. math:: |\\bar\\rho| = \\sqrt{2/n}\\,\\sqrt{\\rho^\\top\\rho}

    Valid for the symmetric layout eq. (1) and joint values obeying eq. (3). Joint values
    whose sum is not zero (beyond rounding: ``1e-9`` of their absolute sum) are refused, as
    eq. (13) would then disagree with :func:`clarke_from_joints`; with ``project=True`` their
    common mode (the mean) is removed first, which is what the transform itself discards.
    ``rho`` has shape ``(..., n)``; returns ``(...)`` [m].
    """
    arr = finite_array("rho", rho, min_last=3)
    common = arr.sum(axis=-1)
    if project:
        arr = arr - (common / arr.shape[-1])[..., None]
    elif np.any(np.abs(common) > 1e-9 * np.abs(arr).sum(axis=-1) + 1e-15):
        worst = float(np.abs(common).max())
        raise ValidationError(f"rho must sum to zero (eq. (3)) for eq. (13), got a sum of {worst:.3g} m; "
                              f"pass project=True to remove the common mode first")
    n = arr.shape[-1]
    return np.sqrt(2.0 / n) * np.sqrt(np.einsum("...i,...i->...", arr, arr))


def virtual_displacement(rho_bar) -> np.ndarray:
    """Virtual displacement :math:`\\hat\\rho_1 = |\\bar\\rho| = -\\hat\\rho_2` (Sec. II-C), ``(..., 2)`` -> ``(...)`` [m].

    The displacement of a virtual antagonistic joint pair aligned with the bending plane.
    """
    arr = finite_array("rho_bar", rho_bar, last_dim=2)
    return np.hypot(arr[..., 0], arr[..., 1])


def workspace_excess(rho_bar, distance_m: float, phi_max_rad: float) -> float | None:
    """The bending angle :math:`\\varphi = |\\bar\\rho| / d` (eq. (9)) when it exceeds ``phi_max_rad``, else None.

    The one workspace check (goals, replanning, simulated start positions): outside means
    beyond ``phi_max_rad`` by more than a relative 1e-9 (rounding of a goal on the edge).
    """
    phi = math.hypot(float(rho_bar[0]), float(rho_bar[1])) / distance_m
    return phi if phi > phi_max_rad * (1 + 1e-9) else None


def arc_from_clarke(rho_bar, distance_m: float, length_m: float):
    """Arc parameters of Clarke coordinates, eqs. (9)-(12).

    .. math::

        \\kappa = \\frac{|\\bar\\rho|}{d\\,l}, \\quad \\theta = \\arg\\bar\\rho, \\quad
        \\phi = l\\kappa = \\frac{|\\bar\\rho|}{d}

    Parameters
    ----------
    rho_bar : array_like, shape (..., 2)
        Clarke coordinates [m].
    distance_m : float
        Reference joint distance :math:`d` [m], > 0.
    length_m : float
        Segment length :math:`l` [m], > 0.

    Returns
    -------
    kappa : ndarray (...)
        Curvature [1/m].
    theta : ndarray (...)
        Bending-plane angle in (-pi, pi] [rad]; 0 for the straight segment by convention.
    phi : ndarray (...)
        Bending angle (tip orientation) [rad].
    """
    d = positive("distance_m", distance_m)
    l = positive("length_m", length_m)
    arr = finite_array("rho_bar", rho_bar, last_dim=2)
    mod = np.hypot(arr[..., 0], arr[..., 1])
    theta = np.arctan2(arr[..., 1], arr[..., 0])
    phi = mod / d
    return phi / l, theta, phi


def clarke_from_arc(kappa, theta, distance_m: float, length_m: float) -> np.ndarray:
    """Clarke coordinates of arc parameters, eq. (9): :math:`\\bar\\rho = d\\,l\\kappa[\\cos\\theta, \\sin\\theta]`.

    ``kappa`` [1/m] and ``theta`` [rad] broadcast together to ``(...)``; returns ``(..., 2)`` [m].
    """
    d = positive("distance_m", distance_m)
    l = positive("length_m", length_m)
    k = finite_array("kappa", kappa)
    t = finite_array("theta", theta)
    mod = d * l * k
    return np.stack(np.broadcast_arrays(mod * np.cos(t), mod * np.sin(t)), axis=-1)


def displacement_residual(rho) -> np.ndarray:
    """Residual of the displacement constraint eq. (3), :math:`\\sum_i \\rho_i`; ``(..., n)`` -> ``(...)`` [m]."""
    return finite_array("rho", rho, min_last=3).sum(axis=-1)
