"""Joint layouts: where the n displacement-actuated joints sit on the cross-section.

A layout is the list of joint angles :math:`\\psi_i` [rad] and joint distances
:math:`d_i` [m] from the centre-line, plus a reference distance :math:`d` [m] that fixes the
scale of the Clarke coordinates (eq. (9): :math:`\\bar\\rho = d\\,l\\kappa[\\cos\\theta,\\sin\\theta]`).

Decoder (eq. (2) generalised to per-joint distances, as in the encoder-decoder work [8]):

.. math::

    \\rho_i = \\frac{d_i}{d}\\left(\\rho_\\mathrm{Re}\\cos\\psi_i + \\rho_\\mathrm{Im}\\sin\\psi_i\\right),
    \\qquad \\rho = D\\,\\bar\\rho,\\quad D \\in \\mathbb{R}^{n\\times 2}.

Encoder: the least-squares left inverse :math:`E = (D^\\top D)^{-1} D^\\top`, so that
:math:`E D = I_2`. For the symmetric layout eq. (1) (:math:`\\psi_i = 2\\pi(i-1)/n`,
:math:`d_i = d`), :math:`D^\\top D = (n/2) I_2`, hence :math:`E = (2/n) D^\\top`, which is exactly
the generalised Clarke transformation matrix eq. (7), and :math:`D` is eq. (8).

A layout whose :math:`D` has rank < 2 (all joints on one line through the centre, fewer than
two distinct directions) cannot represent both Clarke coordinates and is rejected.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from .errors import LayoutError, ValidationError
from .validate import finite_array, joint_count, positive, real_array

# Relative singular-value threshold below which a layout counts as rank < 2.
_RANK_TOL = 1e-9


def symmetric_angles(n: int) -> np.ndarray:
    """Joint angles of n equally distributed joints, eq. (1): :math:`\\psi_i = 2\\pi(i-1)/n` [rad].

    Returns an array of shape ``(n,)``.
    """
    n = joint_count(n)
    return 2.0 * np.pi * np.arange(n) / n


@dataclass(frozen=True, eq=False)
class JointLayout:
    """Joint angles and distances of one segment, with its decoder and encoder matrices.

    Parameters
    ----------
    psi : array_like, shape (n,)
        Joint angles :math:`\\psi_i` [rad].
    distance_m : float or array_like, shape (n,)
        Joint distances :math:`d_i` from the centre-line [m]; a scalar means all equal.
        Default 1.0 (pure angle layout, e.g. for :func:`common.clarke.clarke_from_joints`).
    reference_distance_m : float, optional
        The :math:`d` of eq. (9) [m]. Default: the mean of ``distance_m``.

    Attributes
    ----------
    decoder : ndarray, shape (n, 2)
        :math:`D`, maps Clarke coordinates to joint values (eq. (2), eq. (8)).
    encoder : ndarray, shape (2, n)
        :math:`E = (D^\\top D)^{-1}D^\\top`, maps joint values to Clarke coordinates (eq. (5), eq. (7)).
    """

    psi: np.ndarray
    distance_m: np.ndarray
    reference_distance_m: float
    decoder: np.ndarray = field(repr=False)
    encoder: np.ndarray = field(repr=False)
    _decoder_t: np.ndarray = field(repr=False)
    _encoder_t: np.ndarray = field(repr=False)

    def __init__(self, psi, distance_m=1.0, reference_distance_m: float | None = None,
                 where: str = ""):
        psi = finite_array("psi", psi, where=where)
        if psi.ndim != 1:
            raise ValidationError(f"{where}psi must be a 1-D array of joint angles, got shape {psi.shape}")
        n = joint_count(psi.shape[0], where=where)
        dist = finite_array("distance_m", distance_m, where=where)
        if dist.ndim == 0:
            dist = np.full(n, float(dist))
        if dist.shape != (n,):
            raise ValidationError(
                f"{where}distance_m must be a scalar or have shape ({n},) like psi, got {dist.shape}")
        if not (dist > 0).all():
            i = int(np.argmin(dist > 0))
            raise ValidationError(f"{where}distance_m must be > 0 for every joint, got {dist[i]} at joint {i}")
        if reference_distance_m is None:
            d_ref = float(dist[0]) if (dist == dist[0]).all() else float(dist.mean())
        else:
            d_ref = positive(
                "reference_distance_m", reference_distance_m, where)
        decoder = (dist / d_ref)[:, None] * np.stack([np.cos(psi), np.sin(psi)], axis=1)
        sv = np.linalg.svd(decoder, compute_uv=False)
        if sv[-1] <= _RANK_TOL * sv[0]:
            raise LayoutError(
                f"{where}joint layout has rank < 2 (singular values {sv.tolist()}): the joints at "
                f"psi={np.round(psi, 6).tolist()} rad do not span two directions")
        encoder = np.linalg.solve(decoder.T @ decoder, decoder.T)
        for name, value in (("psi", psi), ("distance_m", dist), ("decoder", decoder), ("encoder", encoder),
                            ("_decoder_t", np.ascontiguousarray(decoder.T)),
                            ("_encoder_t", np.ascontiguousarray(encoder.T))):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "reference_distance_m", d_ref)

    @classmethod
    def symmetric(cls, n: int, distance_m: float = 1.0) -> "JointLayout":
        """The layout of eq. (1): n equally spaced joints at one distance [m]."""
        return _symmetric_cached(joint_count(n), float(distance_m))

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.psi.shape[0]

    def clarke_from_joints(self, rho, out: np.ndarray | None = None) -> np.ndarray:
        """Encode joint values ``(..., n)`` [m] into Clarke coordinates ``(..., 2)`` [m], eq. (5).

        ``out`` (float64, shape ``(..., 2)``) receives the result without a new allocation.
        """
        return _apply("rho", rho, self._encoder_t, self.n, out)

    def joints_from_clarke(self, rho_bar, out: np.ndarray | None = None) -> np.ndarray:
        """Decode Clarke coordinates ``(..., 2)`` [m] into joint values ``(..., n)`` [m], eq. (6).

        ``out`` (float64, shape ``(..., n)``) receives the result without a new allocation.
        """
        return _apply("rho_bar", rho_bar, self._decoder_t, 2, out)

    def __repr__(self) -> str:
        return (f"JointLayout(n={self.n}, psi={np.round(self.psi, 4).tolist()}, "
                f"distance_m={self.distance_m.tolist()}, reference_distance_m={self.reference_distance_m})")


@lru_cache(maxsize=64)
def _symmetric_cached(n: int, distance_m: float) -> JointLayout:
    return JointLayout(symmetric_angles(n), distance_m)


def _apply(name: str, x, matrix_t: np.ndarray, width: int, out=None) -> np.ndarray:
    """``x @ matrix_t`` with shape checks; finiteness is checked on the result.

    NaN or Inf in ``x`` always yields a non-finite result (NaN*c = NaN, Inf*0 = NaN), so the
    input is only scanned, to name the bad entry, when the result is not finite.
    """
    arr = real_array(name, x)
    if arr.ndim == 0 or arr.shape[-1] != width:
        raise ValidationError(f"{name} must have shape (..., {width}), got {arr.shape}")
    out = np.matmul(arr, matrix_t, out=out)
    if not np.isfinite(out).all():
        finite_array(name, arr)  # raises naming the bad entry
        raise ValidationError(f"{name} is too large: the transform overflowed to Inf")
    return out


def joints_between(rho_b, layout_b: JointLayout, layout_a: JointLayout,
                   match: str = "clarke") -> np.ndarray:
    """Encoder-decoder between two robot designs, eq. (14): joints of B -> Clarke -> joints of A.

    .. math::

        \\rho_{(A)} = D_{(A)}\\, c\\, E_{(B)}\\, \\rho_{(B)}

    Parameters
    ----------
    rho_b : array_like, shape (..., n_B)
        Joint values of robot B [m].
    layout_b, layout_a : JointLayout
        Source and target designs.
    match : {"clarke", "bending"}
        ``"clarke"`` (eq. (14) as written, :math:`c=1`): both robots get the same Clarke
        coordinates. ``"bending"``: the same bending angle :math:`\\phi` and plane
        :math:`\\theta` (eq. (12)), i.e. :math:`c = d_{(A)}/d_{(B)}` with the reference distances.

    Returns
    -------
    ndarray, shape (..., n_A)
    """
    if match not in ("clarke", "bending"):
        raise ValidationError(f"match must be 'clarke' or 'bending', got {match!r}")
    rho_bar = layout_b.clarke_from_joints(rho_b)
    if match == "bending":
        rho_bar = rho_bar * (layout_a.reference_distance_m / layout_b.reference_distance_m)
    return layout_a.joints_from_clarke(rho_bar)


def float_encoder(layout: JointLayout):
    """Eq. (5) of ``layout`` in plain floats: ``f(joints) -> (re, im)`` [m], joints a sequence of n floats.

    For services that encode one segment per message: numpy's per-call cost on a 5-vector was most
    of that work (issue 12). No checks: the caller passes n finite values.
    """
    rows = tuple(tuple(float(x) for x in row) for row in layout.encoder)

    def encode(joints):
        return tuple(sum(e * rho for e, rho in zip(row, joints)) for row in rows)
    return encode


def float_decoder(layout: JointLayout):
    """Eq. (6) of ``layout`` in plain floats: ``f((re, im)) -> [rho_1 .. rho_n]`` [m] (see :func:`float_encoder`)."""
    rows = tuple((float(a), float(b)) for a, b in layout.decoder)

    def decode(clarke):
        re, im = clarke
        return [a * re + b * im for a, b in rows]
    return decode
