"""Constant-curvature kinematics from Clarke coordinates (common/kinematics.py)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from common.clarke import clarke_from_arc
from common.errors import ValidationError
from common.kinematics import chain_backbone, segment_transforms
from common.layout import JointLayout

D, L = 0.01, 0.07


def _tip(rho_bar, d=D, l=L):
    return segment_transforms(np.atleast_2d(rho_bar), d, l, [1.0])[0, 0]


def test_straight_segment_tip_is_on_the_axis_with_identity_rotation():
    """rho_bar = 0 puts the tip at (0, 0, l) with identity orientation, without NaN."""
    T = _tip([0.0, 0.0])
    assert np.isfinite(T).all()
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, L], atol=1e-18)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-18)
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])


def test_tiny_bending_is_continuous_with_the_straight_segment():
    """|rho_bar| = 1e-15 m gives the straight pose up to ~1e-13 (no 0/0 blow-up near phi = 0)."""
    for direction in ([1.0, 0.0], [0.0, -1.0], [0.6, 0.8]):
        T = segment_transforms(1e-15 * np.array([direction]), D, L, np.linspace(0, 1, 11))[0]
        straight = segment_transforms(np.zeros((1, 2)), D, L, np.linspace(0, 1, 11))[0]
        assert np.isfinite(T).all()
        np.testing.assert_allclose(T, straight, rtol=0, atol=1e-13)


@pytest.mark.parametrize("theta", [0.0, np.pi / 2, 2.0, -np.pi / 4, np.pi])
def test_quarter_circle_tip_position_and_orientation(theta):
    """phi = pi/2 in plane theta puts the tip at (2l/pi)(cos theta, sin theta, 1), tangent along the plane."""
    rho_bar = clarke_from_arc(np.pi / 2 / L, theta, D, L)
    T = _tip(rho_bar)
    r = 2 * L / np.pi
    np.testing.assert_allclose(T[:3, 3], [r * np.cos(theta), r * np.sin(theta), r], atol=1e-15)
    np.testing.assert_allclose(T[:3, 2], [np.cos(theta), np.sin(theta), 0.0], atol=1e-15)


def test_half_circle_returns_to_the_base_plane():
    """phi = pi ends at height 0, a diameter 2 l/pi away, pointing down."""
    T = _tip(clarke_from_arc(np.pi / L, 0.0, D, L))
    np.testing.assert_allclose(T[:3, 3], [2 * L / np.pi, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-15)


@given(x=st.floats(-0.05, 0.05), y=st.floats(-0.05, 0.05), d=st.floats(1e-3, 0.05), l=st.floats(1e-2, 0.5))
def test_rotation_matrices_are_orthonormal_with_determinant_one(x, y, d, l):
    """Every rotation along the segment is orthonormal with det = +1."""
    T = segment_transforms([[x, y]], d, l, np.linspace(0, 1, 7))[0]
    R = T[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


@given(x=st.floats(-0.03, 0.03), y=st.floats(-0.03, 0.03))
def test_backbone_is_an_arc_of_length_l_with_tangent_the_rotation_z_axis(x, y):
    """Backbone points are spaced l/(m-1) along the arc and the rotation's z axis is the backbone tangent."""
    f = np.linspace(0, 1, 2001)
    T = segment_transforms([[x, y]], D, L, f)[0]
    p = T[:, :3, 3]
    assert np.linalg.norm(np.diff(p, axis=0), axis=1).sum() == pytest.approx(L, rel=1e-6)
    tangent = np.gradient(p, f * L, axis=0)
    np.testing.assert_allclose(tangent[1:-1], T[1:-1, :3, 2], atol=1e-5)


@pytest.mark.parametrize("psi_i", [0.0, 1.0, 2.5, -2.0])
def test_joint_path_length_shortens_by_the_decoded_displacement(psi_i):
    """A joint at (d cos psi, d sin psi) on the cross-section travels l - rho_i, with rho_i from eq. (2) and eq. (12)."""
    rho_bar = clarke_from_arc(1.3 / L, 0.7, D, L)      # phi = 1.3 rad in plane 0.7 rad
    f = np.linspace(0, 1, 4001)
    T = segment_transforms(np.atleast_2d(rho_bar), D, L, f)[0]
    offset = np.array([D * np.cos(psi_i), D * np.sin(psi_i), 0.0])
    path = T[:, :3, 3] + T[:, :3, :3] @ offset
    length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    rho_i = JointLayout([psi_i, psi_i + 2.0, psi_i + 4.0], D).joints_from_clarke(rho_bar)[0]
    assert L - length == pytest.approx(rho_i, rel=1e-5)


def test_positive_rho_re_bends_toward_positive_x():
    """rho_bar = (+, 0) bends toward +x: the joints with positive displacement are on the inside of the bend."""
    assert _tip([0.005, 0.0])[0, 3] > 0
    assert _tip([0.0, -0.005])[1, 3] < 0


def test_chain_of_segments_composes_tip_frames():
    """The tip of a chain is the product of each segment's tip transform, and segment i+1 starts at tip i."""
    rho_bar = np.array([[0.004, 0.0], [0.0, 0.006], [-0.003, 0.002]])
    d = np.array([0.01, 0.008, 0.012])
    l = np.array([0.07, 0.05, 0.06])
    points, tip = chain_backbone(rho_bar, d, l, points_per_segment=9)
    assert points.shape == (3, 9, 3)
    tips = segment_transforms(rho_bar, d, l, [1.0])[:, 0]
    np.testing.assert_allclose(tip, tips[0] @ tips[1] @ tips[2], atol=1e-15)
    np.testing.assert_allclose(points[0, 0], 0.0, atol=1e-18)
    np.testing.assert_allclose(points[1, 0], points[0, -1], atol=1e-17)
    np.testing.assert_allclose(points[2, 0], points[1, -1], atol=1e-17)
    np.testing.assert_allclose(points[2, -1], tip[:3, 3], atol=1e-17)


def test_straight_chain_stacks_segment_lengths():
    """A straight chain of lengths 0.07, 0.05 m has its tip at (0, 0, 0.12) and identity orientation."""
    points, tip = chain_backbone(np.zeros((2, 2)), 0.01, [0.07, 0.05])
    np.testing.assert_allclose(tip, np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.12], [0, 0, 0, 1]]),
                               atol=1e-17)
    assert points.shape == (2, 20, 3)


@pytest.mark.parametrize("call, fragments", [
    (lambda: segment_transforms([0.0, 0.0], D, L, [1.0]), ["rho_bar must have shape (S, 2)", "(2,)"]),
    (lambda: segment_transforms([[0.0, 0.0, 0.0]], D, L, [1.0]), ["rho_bar must have shape (..., 2)", "(1, 3)"]),
    (lambda: segment_transforms([[np.nan, 0.0]], D, L, [1.0]), ["rho_bar must be finite", "nan"]),
    (lambda: segment_transforms([[0.0, 0.0]], 0.0, L, [1.0]), ["distance_m and length_m must be > 0", "[0.0]"]),
    (lambda: segment_transforms([[0.0, 0.0]], D, -L, [1.0]), ["distance_m and length_m must be > 0", "-0.07"]),
    (lambda: segment_transforms([[0.0, 0.0]], D, L, [0.5, 1.5]), ["fractions must be a 1-D array in [0, 1]"]),
    (lambda: segment_transforms([[0.0, 0.0]], D, L, [[0.5]]), ["fractions must be a 1-D array in [0, 1]"]),
    (lambda: chain_backbone(np.zeros((1, 2)), D, L, points_per_segment=1), ["points_per_segment must be >= 2",
                                                                           "got 1"]),
], ids=lambda v: "|".join(v) if isinstance(v, list) else None)
def test_kinematics_rejects_bad_inputs_naming_them(call, fragments):
    """Wrong shapes, NaN, non-positive d or l, fractions outside [0, 1] raise ValidationError naming the parameter."""
    with pytest.raises(ValidationError) as info:
        call()
    for fragment in fragments:
        assert fragment in str(info.value)
