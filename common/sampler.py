"""Rejection-free sampling of feasible Clarke coordinates (Sec. III).

.. math::

    |\\bar\\rho_\\mathcal{U}| = \\phi_\\max\\, d\\;\\mathcal{U}[0, 1], \\qquad
    \\arg\\bar\\rho_\\mathcal{U} = \\theta_\\max\\;\\mathcal{U}[-1, 1)

with :math:`\\phi_\\max` the largest bending angle (tip orientation, Table I: 2 pi/3 rad),
:math:`\\theta_\\max` the largest bending-plane angle (Table I: pi rad) and :math:`d` the
reference joint distance [m]. Because :math:`|\\bar\\rho| = d\\phi` (eq. (12)) every sample is a
configuration with :math:`\\phi \\le \\phi_\\max`; no sample is rejected.

The paper's radius law is uniform in :math:`|\\bar\\rho|`, which concentrates samples near the
straight configuration when seen as points of the disc. ``area_uniform=True`` draws
:math:`|\\bar\\rho| = \\phi_\\max d\\sqrt{\\mathcal{U}[0,1]}` instead, uniform over the disc's area
(for :math:`\\theta_\\max = \\pi`).
"""

from __future__ import annotations

import numpy as np

from .errors import ValidationError
from .validate import non_negative, positive


def sample_clarke(rng: np.random.Generator, count: int | tuple[int, ...], *, phi_max: float,
                  theta_max: float, distance_m: float, area_uniform: bool = False) -> np.ndarray:
    """Draw Clarke coordinates by the Sec. III sampler.

    Parameters
    ----------
    rng : numpy.random.Generator
        Seeded source, e.g. ``np.random.default_rng(7)``; the result is a function of its state.
    count : int or tuple of int
        Leading shape of the result.
    phi_max : float
        Largest bending angle [rad], > 0.
    theta_max : float
        Largest bending-plane angle [rad], >= 0 (``pi`` covers every direction).
    distance_m : float
        Reference joint distance :math:`d` [m], > 0.
    area_uniform : bool
        Radius law: ``False`` the paper's uniform modulus, ``True`` uniform over the area.

    Returns
    -------
    ndarray, shape ``count + (2,)``
        :math:`[\\rho_\\mathrm{Re}, \\rho_\\mathrm{Im}]` [m].
    """
    phi_max = positive("phi_max", phi_max)
    theta_max = non_negative("theta_max", theta_max)
    if theta_max > np.pi:   # angles beyond pi wrap around: the planes would no longer be uniform
        raise ValidationError(f"theta_max must be in [0, pi], got {theta_max!r}")
    d = positive("distance_m", distance_m)
    shape = (count,) if np.isscalar(count) else tuple(count)
    if any(isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 0 for c in shape):
        raise ValidationError(f"count must be a non-negative integer or a tuple of them, got {count!r}")
    u = rng.random(shape + (2,))
    radius = u[..., 0]
    if area_uniform:
        np.sqrt(radius, out=radius)
    radius *= phi_max * d
    angle = u[..., 1]
    angle *= 2.0 * theta_max
    angle -= theta_max                     # theta_max * U[-1, 1)
    out = np.empty(shape + (2,))
    np.cos(angle, out=out[..., 0])
    np.sin(angle, out=out[..., 1])
    out *= radius[..., None]
    return out
