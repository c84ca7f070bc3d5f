"""The rejection-free Clarke-coordinate sampler (Sec. III)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from common.errors import ValidationError
from common.sampler import sample_clarke

TABLE_I = dict(phi_max=2 * np.pi / 3, theta_max=np.pi, distance_m=0.01)


class _FixedUniforms:
    """Stands in for a Generator whose ``random`` returns given uniforms (radius, angle)."""

    def __init__(self, radius_u, angle_u):
        self.values = np.array([[radius_u, angle_u]])

    def random(self, shape):
        return np.broadcast_to(self.values, shape).copy()


@pytest.mark.parametrize("count, shape", [(1, (1, 2)), (7, (7, 2)), ((3, 4), (3, 4, 2)), ((2, 1, 5), (2, 1, 5, 2)),
                                          (np.int64(3), (3, 2))])
def test_sample_shape_is_count_plus_two(count, shape):
    """sample_clarke returns an array of shape count + (2,)."""
    out = sample_clarke(np.random.default_rng(0), count, **TABLE_I)
    assert out.shape == shape
    assert out.dtype == np.float64


@given(seed=st.integers(0, 2**32 - 1), phi_max=st.floats(1e-3, 2 * np.pi), theta_max=st.floats(0.0, np.pi),
       d=st.floats(1e-4, 0.1), area=st.booleans())
def test_samples_lie_within_phi_max_d_and_theta_max(seed, phi_max, theta_max, d, area):
    """Every sample has |rho_bar| <= phi_max d and its argument within [-theta_max, theta_max]."""
    out = sample_clarke(np.random.default_rng(seed), 500, phi_max=phi_max, theta_max=theta_max,
                        distance_m=d, area_uniform=area)
    modulus = np.hypot(out[:, 0], out[:, 1])
    assert np.all(modulus <= phi_max * d * (1 + 1e-15))
    arg = np.arctan2(out[:, 1], out[:, 0])
    inside = np.abs(arg) <= theta_max + 1e-12
    assert np.all(inside | (modulus == 0.0))


def test_argument_covers_the_whole_range_minus_theta_max_to_theta_max():
    """The argument is spread over [-theta_max, theta_max), not a narrower interval, and is uniform there."""
    out = sample_clarke(np.random.default_rng(1), 20000, phi_max=1.0, theta_max=0.5, distance_m=1.0)
    arg = np.arctan2(out[:, 1], out[:, 0])
    assert arg.min() < -0.499 and arg.max() > 0.499
    assert abs(np.mean(arg > 0) - 0.5) < 0.02
    assert abs(np.mean(np.abs(arg) < 0.25) - 0.5) < 0.02


def test_angle_map_is_theta_max_times_u_minus_one_to_one():
    """U = 0 maps to the angle -theta_max and U = 1/2 to 0, with the radius phi_max d U_r (paper law)."""
    low = sample_clarke(_FixedUniforms(1.0, 0.0), 1, phi_max=2.0, theta_max=1.2, distance_m=0.01)
    np.testing.assert_allclose(low[0], 0.02 * np.array([np.cos(-1.2), np.sin(-1.2)]), rtol=1e-15)
    mid = sample_clarke(_FixedUniforms(0.25, 0.5), 1, phi_max=2.0, theta_max=1.2, distance_m=0.01)
    np.testing.assert_allclose(mid[0], [0.005, 0.0], rtol=1e-15, atol=1e-20)
    area = sample_clarke(_FixedUniforms(0.25, 0.5), 1, phi_max=2.0, theta_max=1.2, distance_m=0.01,
                         area_uniform=True)
    np.testing.assert_allclose(area[0], [0.01, 0.0], rtol=1e-15, atol=1e-20)


def test_sampler_is_deterministic_for_a_seed_and_differs_between_seeds():
    """The same seed gives identical samples; another seed gives different ones."""
    a = sample_clarke(np.random.default_rng(42), 100, **TABLE_I)
    b = sample_clarke(np.random.default_rng(42), 100, **TABLE_I)
    c = sample_clarke(np.random.default_rng(43), 100, **TABLE_I)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_area_uniform_takes_square_root_of_the_same_uniform():
    """With one seed, area_uniform keeps the angles and maps the radius fraction u to sqrt(u)."""
    paper = sample_clarke(np.random.default_rng(5), 1000, **TABLE_I)
    area = sample_clarke(np.random.default_rng(5), 1000, **TABLE_I, area_uniform=True)
    r_max = TABLE_I["phi_max"] * TABLE_I["distance_m"]
    np.testing.assert_allclose(np.arctan2(area[:, 1], area[:, 0]), np.arctan2(paper[:, 1], paper[:, 0]),
                               atol=1e-12)
    np.testing.assert_allclose(np.hypot(*area.T) / r_max, np.sqrt(np.hypot(*paper.T) / r_max), rtol=1e-12)


@pytest.mark.parametrize("area_uniform, expected", [(False, 0.5), (True, 0.25)])
def test_radius_law_fraction_inside_half_radius(area_uniform, expected):
    """Inside half the radius: ~1/2 of the samples for the paper's uniform modulus, ~1/4 for area-uniform (N = 1e5)."""
    out = sample_clarke(np.random.default_rng(2024), 100_000, **TABLE_I, area_uniform=area_uniform)
    r_max = TABLE_I["phi_max"] * TABLE_I["distance_m"]
    fraction = np.mean(np.hypot(out[:, 0], out[:, 1]) < 0.5 * r_max)
    # standard deviation of the fraction is <= 0.0016 at N = 1e5; the bound is > 6 sigma
    assert abs(fraction - expected) < 0.01


def test_area_uniform_samples_are_uniform_over_the_disc():
    """Area-uniform samples put equal counts into the four quadrants and into rings of equal area."""
    out = sample_clarke(np.random.default_rng(77), 100_000, **TABLE_I, area_uniform=True)
    r2 = (np.hypot(out[:, 0], out[:, 1]) / (TABLE_I["phi_max"] * TABLE_I["distance_m"])) ** 2
    counts, _ = np.histogram(r2, bins=4, range=(0.0, 1.0))
    np.testing.assert_allclose(counts / 100_000, 0.25, atol=0.01)
    quadrants = np.histogram(np.arctan2(out[:, 1], out[:, 0]), bins=4, range=(-np.pi, np.pi))[0]
    np.testing.assert_allclose(quadrants / 100_000, 0.25, atol=0.01)


def test_theta_max_zero_gives_samples_on_the_positive_real_axis():
    """theta_max = 0 is allowed and puts every sample at angle 0 (rho_Im = 0, rho_Re >= 0)."""
    out = sample_clarke(np.random.default_rng(3), 100, phi_max=1.0, theta_max=0.0, distance_m=0.01)
    assert np.all(out[:, 1] == 0.0) and np.all(out[:, 0] >= 0.0)


@pytest.mark.parametrize("kwargs, fragments", [
    (dict(phi_max=0.0), ["phi_max must be > 0", "0.0"]),
    (dict(phi_max=-1.0), ["phi_max must be > 0", "-1.0"]),
    (dict(phi_max=np.nan), ["phi_max must be finite", "nan"]),
    (dict(theta_max=-0.1), ["theta_max must be >= 0", "-0.1"]),
    (dict(theta_max=np.inf), ["theta_max must be finite", "inf"]),
    (dict(distance_m=0.0), ["distance_m must be > 0", "0.0"]),
    (dict(distance_m="1cm"), ["distance_m must be a number", "'1cm'"]),
], ids=lambda v: "|".join(v) if isinstance(v, list) else None)
def test_sampler_rejects_bad_bounds_naming_them(kwargs, fragments):
    """Non-positive phi_max or d, negative theta_max, NaN/Inf raise ValidationError naming the parameter."""
    args = dict(TABLE_I)
    args.update(kwargs)
    with pytest.raises(ValidationError) as info:
        sample_clarke(np.random.default_rng(0), 3, **args)
    for fragment in fragments:
        assert fragment in str(info.value)
