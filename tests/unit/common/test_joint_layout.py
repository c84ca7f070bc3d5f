"""Joint layouts, the encoder/decoder matrices and the encoder-decoder architecture eq. (14)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from _unit_support import D_TABLE_I, joint_counts, random_layout, seeds
from common.clarke import arc_from_clarke
from common.errors import LayoutError, ValidationError
from common.layout import JointLayout, joints_between, symmetric_angles
from common.sampler import sample_clarke


def _clarke(seed, count, d):
    return sample_clarke(np.random.default_rng(seed), count, phi_max=2 * np.pi / 3, theta_max=np.pi,
                         distance_m=d)


# --- eq. (1), (7), (8) -----------------------------------------------------------------------------

@pytest.mark.parametrize("n", range(3, 13))
def test_symmetric_angles_are_eq1(n):
    """eq. (1): psi_i = 2 pi (i-1)/n, starting at 0 and equally spaced."""
    np.testing.assert_allclose(symmetric_angles(n), [2 * np.pi * i / n for i in range(n)], rtol=0, atol=1e-15)


@pytest.mark.parametrize("n", range(3, 13))
def test_symmetric_encoder_is_eq7_and_decoder_is_eq8(n):
    """For eq. (1) the encoder equals (2/n)[cos psi; sin psi] (eq. (7)) to machine precision, the decoder eq. (8)."""
    psi = 2 * np.pi * np.arange(n) / n
    layout = JointLayout.symmetric(n, distance_m=0.01)
    np.testing.assert_allclose(layout.decoder, np.column_stack([np.cos(psi), np.sin(psi)]), rtol=0, atol=1e-15)
    np.testing.assert_allclose(layout.encoder, (2.0 / n) * np.vstack([np.cos(psi), np.sin(psi)]),
                               rtol=0, atol=4e-16)
    assert layout.reference_distance_m == pytest.approx(0.01, rel=1e-15)


def test_symmetric_layout_reference_distance_is_exactly_the_given_distance():
    """JointLayout.symmetric(10, 0.01) has reference distance exactly 0.01 and decoder entries exactly cos/sin."""
    layout = JointLayout.symmetric(10, distance_m=0.01)
    assert layout.reference_distance_m == 0.01
    np.testing.assert_array_equal(layout.decoder[:, 0], np.cos(symmetric_angles(10)))


@pytest.mark.parametrize("n", range(3, 13))
def test_symmetric_encoder_transpose_is_two_over_n_decoder(n):
    """The property M_P^T = (2/n) M_P^{-1} behind eq. (13) holds for the symmetric layout."""
    layout = JointLayout.symmetric(n)
    np.testing.assert_allclose(layout.encoder.T, (2.0 / n) * layout.decoder, atol=4e-16)


@given(n=joint_counts, seed=seeds)
def test_per_joint_distance_layout_has_encoder_times_decoder_identity(n, seed):
    """With arbitrary psi_i and d_i the encoder is a left inverse of the decoder: E @ D = I_2."""
    layout = random_layout(np.random.default_rng(seed), n, per_joint_distance=True)
    np.testing.assert_allclose(layout.encoder @ layout.decoder, np.eye(2), rtol=0, atol=1e-12)


def test_decoder_rows_scale_with_distance_over_reference_distance():
    """Decoder row i is (d_i/d)[cos psi_i, sin psi_i], with d the mean distance unless given."""
    psi = [0.0, 1.0, 2.5, 4.0]
    dist = [0.01, 0.02, 0.015, 0.005]
    layout = JointLayout(psi, dist)
    assert layout.reference_distance_m == pytest.approx(0.0125)
    expected = (np.array(dist) / 0.0125)[:, None] * np.column_stack([np.cos(psi), np.sin(psi)])
    np.testing.assert_allclose(layout.decoder, expected, atol=1e-15)
    explicit = JointLayout(psi, dist, reference_distance_m=0.01)
    np.testing.assert_allclose(explicit.decoder, (np.array(dist) / 0.01)[:, None]
                               * np.column_stack([np.cos(psi), np.sin(psi)]), atol=1e-15)


def test_layout_matrices_are_read_only():
    """A layout's arrays cannot be modified in place (the symmetric layout is a shared cached object)."""
    layout = JointLayout.symmetric(5)
    for arr in (layout.psi, layout.distance_m, layout.decoder, layout.encoder):
        with pytest.raises(ValueError):
            arr[0] = 1.0


# --- rank < 2 -------------------------------------------------------------------------------------

@pytest.mark.parametrize("psi", [
    [0.3, 0.3, 0.3],
    [1.0, 1.0, 1.0, 1.0, 1.0],
    [0.0, np.pi, 0.0, np.pi],
    [np.pi / 2, -np.pi / 2, np.pi / 2],
], ids=["all-equal-3", "all-equal-5", "0-pi-0-pi", "one-vertical-line"])
def test_rank_deficient_layout_raises_layout_error_naming_psi(psi):
    """A layout whose joints lie on one line through the centre raises LayoutError naming psi and its values."""
    with pytest.raises(LayoutError) as info:
        JointLayout(psi)
    message = str(info.value)
    assert "rank < 2" in message
    assert "psi=" in message
    assert str(round(psi[0], 6)) in message


def test_layout_error_is_a_validation_error():
    """LayoutError is caught by handlers of ValidationError and ValueError."""
    assert issubclass(LayoutError, ValidationError)
    assert issubclass(LayoutError, ValueError)


def test_nearly_degenerate_but_rank_two_layout_is_accepted():
    """Three joints that span two directions, however unevenly, form a valid layout."""
    layout = JointLayout([0.0, np.pi, 0.1])
    np.testing.assert_allclose(layout.encoder @ layout.decoder, np.eye(2), atol=1e-12)


@pytest.mark.parametrize("kwargs, fragments", [
    (dict(psi=[0.0, 1.0]), ["n must be >= 3", "got 2"]),
    (dict(psi=[[0.0, 1.0, 2.0]]), ["psi must be a 1-D", "(1, 3)"]),
    (dict(psi=[0.0, np.nan, 2.0]), ["psi must be finite", "nan"]),
    (dict(psi=[0.0, 1.0, 2.0], distance_m=[0.01, 0.01]), ["distance_m", "(3,)", "(2,)"]),
    (dict(psi=[0.0, 1.0, 2.0], distance_m=[0.01, -0.02, 0.01]), ["distance_m must be > 0", "-0.02", "joint 1"]),
    (dict(psi=[0.0, 1.0, 2.0], distance_m=0.0), ["distance_m must be > 0", "0.0"]),
    (dict(psi=[0.0, 1.0, 2.0], distance_m=np.inf), ["distance_m must be finite", "inf"]),
    (dict(psi=[0.0, 1.0, 2.0], reference_distance_m=-1.0), ["reference_distance_m must be > 0", "-1.0"]),
    (dict(psi=[0.0, 1.0], where="segment 3: "), ["segment 3: ", "n must be >= 3"]),
], ids=lambda v: "|".join(v) if isinstance(v, list) else None)
def test_invalid_layout_parameters_raise_validation_error_naming_them(kwargs, fragments):
    """Bad psi, distance_m or reference_distance_m raise ValidationError naming the parameter and value."""
    with pytest.raises(ValidationError) as info:
        JointLayout(**kwargs)
    for fragment in fragments:
        assert fragment in str(info.value)


def test_symmetric_layout_rejects_fewer_than_three_joints():
    """JointLayout.symmetric(2) raises ValidationError naming n."""
    with pytest.raises(ValidationError, match="n must be >= 3 joints, got 2"):
        JointLayout.symmetric(2)


def test_transform_shape_errors_name_the_argument():
    """Encoding a vector of the wrong length names rho and its shape."""
    layout = JointLayout.symmetric(5)
    with pytest.raises(ValidationError, match=r"rho must have shape \(\.\.\., 5\), got \(4,\)"):
        layout.clarke_from_joints(np.zeros(4))
    with pytest.raises(ValidationError, match=r"rho_bar must have shape \(\.\.\., 2\), got \(\)"):
        layout.joints_from_clarke(1.0)


# --- eq. (14) -------------------------------------------------------------------------------------

def _design_pairs():
    rng = np.random.default_rng(14)
    return {
        "4-joint<->5-joint": (JointLayout.symmetric(4, 0.01), JointLayout.symmetric(5, 0.008)),
        "5-joint<->asymmetric": (JointLayout.symmetric(5, 0.01), random_layout(rng, 6, per_joint_distance=True)),
        "asymmetric<->3-joint": (random_layout(rng, 4), JointLayout.symmetric(3, 0.012)),
    }


@pytest.mark.parametrize("pair", list(_design_pairs()))
@pytest.mark.parametrize("match", ["clarke", "bending"])
def test_eq14_encoder_decoder_a_to_b_to_a_returns_on_manifold_values(pair, match):
    """joints_between A -> B -> A reproduces on-manifold joint values of A, for both match modes."""
    layout_a, layout_b = _design_pairs()[pair]
    rho_a = layout_a.joints_from_clarke(_clarke(5, 50, layout_a.reference_distance_m))
    rho_b = joints_between(rho_a, layout_a, layout_b, match=match)
    assert rho_b.shape == (50, layout_b.n)
    back = joints_between(rho_b, layout_b, layout_a, match=match)
    np.testing.assert_allclose(back, rho_a, rtol=0, atol=1e-14)


def test_eq14_clarke_match_gives_both_robots_the_same_clarke_coordinates():
    """match='clarke' is eq. (14) as written: rho_A = D_A E_B rho_B, the same rho_bar on both robots."""
    layout_a, layout_b = _design_pairs()["4-joint<->5-joint"]
    rho_bar = _clarke(6, 20, 0.01)
    rho_b = layout_b.joints_from_clarke(rho_bar)
    rho_a = joints_between(rho_b, layout_b, layout_a)
    np.testing.assert_allclose(rho_a, rho_b @ (layout_a.decoder @ layout_b.encoder).T, atol=1e-16)
    np.testing.assert_allclose(layout_a.clarke_from_joints(rho_a), rho_bar, atol=1e-15)


@pytest.mark.parametrize("pair", list(_design_pairs()))
def test_bending_match_preserves_bending_angle_between_robots_with_different_distances(pair):
    """match='bending' keeps phi = |rho_bar|/d (eq. (12)) and theta, although d differs between the robots."""
    layout_a, layout_b = _design_pairs()[pair]
    assert layout_a.reference_distance_m != layout_b.reference_distance_m
    rho_a = layout_a.joints_from_clarke(_clarke(7, 30, layout_a.reference_distance_m))
    rho_b = joints_between(rho_a, layout_a, layout_b, match="bending")
    _, theta_a, phi_a = arc_from_clarke(layout_a.clarke_from_joints(rho_a), layout_a.reference_distance_m, 0.07)
    _, theta_b, phi_b = arc_from_clarke(layout_b.clarke_from_joints(rho_b), layout_b.reference_distance_m, 0.07)
    np.testing.assert_allclose(phi_b, phi_a, rtol=1e-12)
    np.testing.assert_allclose(theta_b, theta_a, atol=1e-12)
    # whereas matching Clarke coordinates changes phi by the distance ratio
    rho_b_clarke = joints_between(rho_a, layout_a, layout_b, match="clarke")
    _, _, phi_c = arc_from_clarke(layout_b.clarke_from_joints(rho_b_clarke), layout_b.reference_distance_m, 0.07)
    ratio = layout_a.reference_distance_m / layout_b.reference_distance_m
    np.testing.assert_allclose(phi_c, phi_a * ratio, rtol=1e-12)


def test_joints_between_rejects_unknown_match():
    """An unknown match mode raises ValidationError naming match and the value."""
    layout = JointLayout.symmetric(4)
    with pytest.raises(ValidationError, match="match must be 'clarke' or 'bending', got 'angle'"):
        joints_between(np.zeros(4), layout, layout, match="angle")


@given(n_a=joint_counts, n_b=joint_counts, seed=seeds, match=st.sampled_from(["clarke", "bending"]))
def test_joints_between_round_trip_property(n_a, n_b, seed, match):
    """For any two random layouts, A -> B -> A is the identity on A's manifold."""
    rng = np.random.default_rng(seed)
    layout_a = random_layout(rng, n_a, per_joint_distance=True, distance_m=D_TABLE_I)
    layout_b = random_layout(rng, n_b, per_joint_distance=True, distance_m=0.006)
    rho_a = layout_a.joints_from_clarke(_clarke(seed, 10, layout_a.reference_distance_m))
    back = joints_between(joints_between(rho_a, layout_a, layout_b, match), layout_b, layout_a, match)
    np.testing.assert_allclose(back, rho_a, rtol=0, atol=1e-12 * np.abs(rho_a).max())
