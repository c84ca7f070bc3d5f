"""Clearance between a continuum robot's backbone and spherical obstacles (issue 21, section 6).

A configuration of an S-segment chain is the array ``clarke`` of shape (S, 2): one row of
Clarke coordinates :math:`\\bar\\rho_i` [m] per segment, base first. By eqs. (9)-(12) segment i
bends by :math:`\\phi_i = |\\bar\\rho_i|/d_i` in the plane :math:`\\theta_i = \\arg\\bar\\rho_i`
(:math:`d_i` its reference joint distance [m], :math:`l_i` its length [m]); the backbone is the
chain of constant-curvature arcs of :mod:`common.kinematics`, each segment's base the tip frame
of the one below it.

Backbone samples
----------------
Every segment is sampled at the same :math:`m` arc-length fractions
:math:`0, 1/(m-1), \\dots, 1` (both ends included) with

.. math:: m = \\max_i \\lceil l_i / \\Delta s \\rceil + 1,

so the spacing :math:`l_i/(m-1)` of every segment is at most the step :math:`\\Delta s`
(``step_m``). The tip of segment i and the base of segment i + 1 are the same point; both are kept.

Clearance
---------
An obstacle is a sphere of centre :math:`c_j` [m] and radius :math:`r_j` [m] in the robot's base
frame (``robot.obstacles``, the ``[[obstacles]]`` of a robot file). The clearance of obstacle j
is the smallest distance of a backbone sample :math:`p_k` to the sphere's surface,

.. math:: c_j(\\bar\\rho) = \\min_k \\lVert p_k(\\bar\\rho) - c_j\\rVert - r_j \\quad [m],

negative when the backbone enters the sphere. Between two samples at most :math:`\\Delta s/2`
of backbone is unseen, so the clearance of the continuous backbone is at least
:math:`c_j - \\Delta s/2` (a chord is never longer than its arc).

How far the backbone moves along a leg
--------------------------------------
A leg of a synchronized motion is the straight line
:math:`\\bar\\rho(\\sigma) = \\bar\\rho_a + \\sigma(\\bar\\rho_b - \\bar\\rho_a)`, :math:`\\sigma \\in [0, 1]`,
of all segments at once (eq. (18): every segment follows the same path primitive). The rotation
of segment i at arc fraction f is a rotation about the in-plane axis
:math:`(-\\sin\\theta_i, \\cos\\theta_i, 0)` by :math:`f\\phi_i`, i.e. the rotation vector
:math:`\\omega_i = (f/d_i)\\,(-\\rho_{\\mathrm{Im},i}, \\rho_{\\mathrm{Re},i}, 0)`, linear in the Clarke
coordinates; a rotation moves by at most :math:`|\\Delta\\omega|` when its rotation vector does. The
backbone's tangent at any point is a product of such rotations, so it turns by at most the sum of
theirs, and a point, the integral of the tangent, moves by at most (:func:`displacement_bound_m`)

.. math:: B = \\sum_i \\frac{|\\Delta\\bar\\rho_i|}{d_i}\\Big(\\frac{l_i}{2} + \\sum_{j>i} l_j\\Big) \\quad [m]

over the whole leg; at :math:`\\sigma` steps of :math:`\\Delta s/B` no backbone point moves more than
:math:`\\Delta s` between two of them.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import ValidationError
from .kinematics import segment_transforms
from .validate import finite_array

#: Configurations evaluated per block in :func:`clearances` (bounds the temporary arrays to ~10 MB).
_BLOCK_POINTS = 300_000


def _step(step_m) -> float:
    if isinstance(step_m, bool) or not isinstance(step_m, (int, float)) or not (math.isfinite(step_m) and step_m > 0):
        raise ValidationError(f"step_m must be a finite number of metres > 0, got {step_m!r}")
    return float(step_m)


def _geometry(robot) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment reference distance d and length l [m], each shape (S,)."""
    segments = getattr(robot, "segments", None)
    if not segments:
        raise ValidationError(f"robot must be a RobotConfig with segments, got {robot!r:.80}")
    return (np.array([s.reference_distance_m for s in segments], dtype=float),
            np.array([s.length_m for s in segments], dtype=float))


def _configurations(robot, clarke) -> tuple[np.ndarray, bool]:
    """``clarke`` as shape (K, S, 2) and whether it was one configuration (S, 2)."""
    S = len(robot.segments)
    q = finite_array("clarke", clarke, last_dim=2)
    if q.ndim not in (2, 3) or q.shape[-2] != S:
        raise ValidationError(f"clarke must have shape (S, 2) or (K, S, 2) with S = {S} segments of the robot, "
                              f"got {q.shape}")
    return (q[None], True) if q.ndim == 2 else (q, False)


def points_per_segment(robot, step_m: float = 0.001) -> int:
    """The samples m per segment, ends included, so that every segment's spacing is <= ``step_m`` [m] (module docstring)."""
    _, length = _geometry(robot)
    step = _step(step_m)
    return int(math.ceil(float(length.max()) / step - 1e-9)) + 1


def _points(q: np.ndarray, distance: np.ndarray, length: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """Backbone samples (K, S*m, 3) [m] of configurations ``q`` (K, S, 2), via segment_transforms."""
    K, S, _ = q.shape
    m = fractions.shape[0]
    T = segment_transforms(q.reshape(K * S, 2), np.tile(distance, K), np.tile(length, K), fractions)
    T = T.reshape(K, S, m, 4, 4)
    out = np.empty((K, S, m, 3))
    base_R = np.broadcast_to(np.eye(3), (K, 3, 3))
    base_t = np.zeros((K, 3))
    for i in range(S):
        out[:, i] = T[:, i, :, :3, 3] @ base_R.transpose(0, 2, 1) + base_t[:, None, :]
        base_t = out[:, i, -1]
        base_R = base_R @ T[:, i, -1, :3, :3]
    return out.reshape(K, S * m, 3)


def backbone_points(robot, clarke, step_m: float = 0.001) -> np.ndarray:
    """Samples of the whole chain's backbone in the base frame, at ``step_m`` or finer along every segment.

    Parameters
    ----------
    robot : common.robot.RobotConfig
        Its segments' lengths :math:`l_i` and reference distances :math:`d_i` [m].
    clarke : array_like, shape (S, 2) or (K, S, 2)
        Clarke coordinates [m] of every segment, base first (eqs. (9)-(12)); K configurations.
    step_m : float
        Largest arc-length spacing of the samples [m], > 0.

    Returns
    -------
    ndarray, shape (S*m, 3) or (K, S*m, 3)
        Segment by segment, base to tip, m samples each (:func:`points_per_segment`), ends
        included [m].

    Raises ValidationError naming ``clarke`` or ``step_m``.
    """
    distance, length = _geometry(robot)
    q, single = _configurations(robot, clarke)
    m = points_per_segment(robot, step_m)
    pts = _points(q, distance, length, np.linspace(0.0, 1.0, m))
    return pts[0] if single else pts


def _obstacle_arrays(robot) -> tuple[np.ndarray, np.ndarray]:
    obstacles = tuple(getattr(robot, "obstacles", ()) or ())
    centres = np.array([o.center_m for o in obstacles], dtype=float).reshape(len(obstacles), 3)
    radii = np.array([o.radius_m for o in obstacles], dtype=float)
    return centres, radii


def clearances(robot, clarke, step_m: float = 0.001) -> np.ndarray:
    """Per obstacle, the smallest distance of a backbone sample to the sphere's surface [m] (module docstring).

    Parameters
    ----------
    robot : common.robot.RobotConfig
        Segments as in :func:`backbone_points`; the spheres ``robot.obstacles`` (centre, radius [m]).
    clarke : array_like, shape (S, 2) or (K, S, 2)
        One configuration, or K of them (a whole recording) [m].
    step_m : float
        Backbone sample spacing [m], > 0: the continuous backbone's clearance is at least the
        returned value minus ``step_m / 2``.

    Returns
    -------
    ndarray, shape (n_obstacles,) or (K, n_obstacles)
        :math:`c_j = \\min_k \\lVert p_k - c_j\\rVert - r_j` [m]; negative: the backbone penetrates
        obstacle j by that much.
    """
    distance, length = _geometry(robot)
    q, single = _configurations(robot, clarke)
    m = points_per_segment(robot, step_m)
    fractions = np.linspace(0.0, 1.0, m)
    centres, radii = _obstacle_arrays(robot)
    K, S, _ = q.shape
    out = np.empty((K, radii.shape[0]))
    if radii.shape[0]:
        block = max(1, _BLOCK_POINTS // (S * m))
        for k0 in range(0, K, block):
            pts = _points(q[k0:k0 + block], distance, length, fractions)           # (k, N, 3)
            # |p - c|^2 = |p|^2 - 2 p.c + |c|^2, with the smallest over the samples per obstacle
            d2 = ((pts * pts).sum(axis=-1)[:, :, None] - 2.0 * (pts @ centres.T)
                  + (centres * centres).sum(axis=-1)[None, None, :])
            out[k0:k0 + block] = np.sqrt(np.maximum(d2.min(axis=1), 0.0)) - radii
    return out[0] if single else out


def displacement_bound_m(robot, clarke_a, clarke_b) -> np.ndarray:
    """Upper bound B [m] on how far any backbone point moves along the straight leg from ``clarke_a`` to ``clarke_b``.

    .. math:: B = \\sum_i \\frac{|\\bar\\rho_{b,i} - \\bar\\rho_{a,i}|}{d_i}\\Big(\\frac{l_i}{2} + \\sum_{j>i} l_j\\Big)

    (module docstring). ``clarke_a``, ``clarke_b``: shape (..., S, 2) [m], broadcast; returns
    shape (...). Along the leg a point moves at most :math:`B\\,|\\Delta\\sigma|` between
    :math:`\\sigma` and :math:`\\sigma + \\Delta\\sigma`.
    """
    distance, length = _geometry(robot)
    a = finite_array("clarke_a", clarke_a, last_dim=2)
    b = finite_array("clarke_b", clarke_b, last_dim=2)
    S = distance.shape[0]
    for name, arr in (("clarke_a", a), ("clarke_b", b)):
        if arr.ndim < 2 or arr.shape[-2] != S:
            raise ValidationError(f"{name} must have shape (..., {S}, 2), got {arr.shape}")
    lever = length / 2.0 + (np.cumsum(length[::-1])[::-1] - length)     # l_i/2 + sum_{j>i} l_j
    return (np.linalg.norm(b - a, axis=-1) / distance * lever).sum(axis=-1)


__all__ = ["backbone_points", "clearances", "displacement_bound_m", "points_per_segment"]
