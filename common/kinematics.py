"""Constant-curvature kinematics of a chain of segments, from Clarke coordinates.

Per segment, eqs. (9)-(12) give the bending angle :math:`\\phi = |\\bar\\rho|/d` and the bending
plane :math:`\\theta = \\arg\\bar\\rho`; the segment bends towards :math:`\\theta` (the joints with
positive displacement are on the inside of the bend). At arc length :math:`\\sigma \\in [0, l]`
the local angle is :math:`\\alpha = \\phi\\sigma/l` and

.. math::

    p(\\sigma) = \\sigma\\begin{bmatrix}
        \\tfrac{1-\\cos\\alpha}{\\alpha}\\cos\\theta\\\\
        \\tfrac{1-\\cos\\alpha}{\\alpha}\\sin\\theta\\\\
        \\tfrac{\\sin\\alpha}{\\alpha}\\end{bmatrix},\\qquad
    R(\\sigma) = R_z(\\theta)\\,R_y(\\alpha)\\,R_z(-\\theta).

The ratios are evaluated as :math:`\\tfrac{\\sin\\alpha}{\\alpha} = \\mathrm{sinc}(\\alpha/\\pi)` and
:math:`\\tfrac{1-\\cos\\alpha}{\\alpha} = \\tfrac{\\alpha}{2}\\,\\mathrm{sinc}^2(\\alpha/2\\pi)`, both smooth
at :math:`\\alpha = 0`: the straight segment has no singularity. Each segment's frame starts at
the tip frame of the one before it.
"""

from __future__ import annotations

import numpy as np

from .errors import ValidationError
from .validate import finite_array


def _arc_frames(phi, theta, sigma):
    """Rotations ``(..., 3, 3)`` and positions ``(..., 3)`` along one arc; inputs broadcast."""
    alpha = phi * sigma
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    one_minus_cos_over = (alpha / 2.0) * np.sinc(alpha / (2.0 * np.pi)) ** 2
    sin_over = np.sinc(alpha / np.pi)
    shape = np.broadcast(alpha, theta).shape
    R = np.empty(shape + (3, 3))
    v = 1.0 - ca
    R[..., 0, 0] = 1.0 - v * ct * ct
    R[..., 0, 1] = -v * ct * st
    R[..., 0, 2] = sa * ct
    R[..., 1, 0] = -v * ct * st
    R[..., 1, 1] = 1.0 - v * st * st
    R[..., 1, 2] = sa * st
    R[..., 2, 0] = -sa * ct
    R[..., 2, 1] = -sa * st
    R[..., 2, 2] = ca
    return R, alpha, one_minus_cos_over, sin_over, ct, st


def segment_transforms(rho_bar, distance_m, length_m, fractions) -> np.ndarray:
    """Homogeneous transforms along each segment in its own base frame.

    Parameters
    ----------
    rho_bar : array_like, shape (S, 2)
        Clarke coordinates per segment [m].
    distance_m, length_m : float or array_like, shape (S,)
        Reference joint distance d and length l per segment [m], > 0.
    fractions : array_like, shape (m,)
        Arc-length fractions :math:`\\sigma/l` in [0, 1].

    Returns
    -------
    ndarray, shape (S, m, 4, 4)
    """
    rb = finite_array("rho_bar", rho_bar, last_dim=2)
    if rb.ndim != 2:
        raise ValidationError(f"rho_bar must have shape (S, 2), got {rb.shape}")
    S = rb.shape[0]
    d = np.broadcast_to(finite_array("distance_m", distance_m), (S,))
    l = np.broadcast_to(finite_array("length_m", length_m), (S,))
    if not ((d > 0).all() and (l > 0).all()):
        raise ValidationError(f"distance_m and length_m must be > 0, got {d.tolist()} and {l.tolist()}")
    f = finite_array("fractions", fractions)
    if f.ndim != 1 or (f < 0).any() or (f > 1).any():
        raise ValidationError(f"fractions must be a 1-D array in [0, 1], got {f!r:.80}")
    phi = (np.hypot(rb[:, 0], rb[:, 1]) / d)[:, None]
    theta = np.arctan2(rb[:, 1], rb[:, 0])[:, None]
    R, alpha, omc, so, ct, st = _arc_frames(phi, theta, f[None, :])
    sigma = l[:, None] * f[None, :]
    T = np.zeros((S, f.shape[0], 4, 4))
    T[..., :3, :3] = R
    T[..., 0, 3] = sigma * omc * ct
    T[..., 1, 3] = sigma * omc * st
    T[..., 2, 3] = sigma * so
    T[..., 3, 3] = 1.0
    return T


def chain_backbone(rho_bar, distance_m, length_m, points_per_segment: int = 20):
    """Backbone points and tip pose of a chain of constant-curvature segments.

    Parameters
    ----------
    rho_bar : array_like, shape (S, 2)
        Clarke coordinates of segments 0..S-1, base to tip [m].
    distance_m, length_m : float or array_like, shape (S,)
        Per-segment d and l [m].
    points_per_segment : int
        Samples per segment (>= 2), end points included.

    Returns
    -------
    points : ndarray, shape (S, points_per_segment, 3)
        Backbone points in the base frame [m].
    tip : ndarray, shape (4, 4)
        Homogeneous tip pose in the base frame.
    """
    points, tips = chain_shape(rho_bar, distance_m, length_m, points_per_segment)
    return points, tips[-1]


def chain_shape(rho_bar, distance_m, length_m, points_per_segment: int = 20):
    """Backbone points and the tip pose of every segment, in the base frame.

    Same parameters as :func:`chain_backbone`. Returns ``points`` of shape
    ``(S, points_per_segment, 3)`` [m] and ``tips`` of shape ``(S, 4, 4)``: segment ``i``'s tip
    frame, which is the base frame of segment ``i + 1``.
    """
    if points_per_segment < 2:
        raise ValidationError(f"points_per_segment must be >= 2, got {points_per_segment}")
    T = segment_transforms(rho_bar, distance_m, length_m, np.linspace(0.0, 1.0, points_per_segment))
    base = np.eye(4)
    points = np.empty(T.shape[:2] + (3,))
    tips = np.empty((T.shape[0], 4, 4))
    for i in range(T.shape[0]):
        world = base @ T[i]
        points[i] = world[:, :3, 3]
        base = tips[i] = world[-1]
    return points, tips
