"""The C3 path primitive, the duration eq. (17) and the manifold limits eqs. (20)-(21) (Sec. IV)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from common.errors import ValidationError
from common.trajectory import (S1_MAX, S2_MAX, TAU_A_PEAK, TAU_V_PEAK, duration, manifold_limits,
                               path_primitive)

TAU = np.linspace(0.0, 1.0, 20001)


def test_path_primitive_matches_the_paper_polynomials():
    """s, s', s'' equal the Sec. IV-A polynomials and s''' their derivative, on a dense grid of [0, 1]."""
    t = TAU
    s, ds, dds, ddds = path_primitive(t)
    np.testing.assert_allclose(s, -20 * t**7 + 70 * t**6 - 84 * t**5 + 35 * t**4, atol=1e-13)
    np.testing.assert_allclose(ds, -140 * t**6 + 420 * t**5 - 420 * t**4 + 140 * t**3, atol=1e-12)
    np.testing.assert_allclose(dds, -840 * t**5 + 2100 * t**4 - 1680 * t**3 + 420 * t**2, atol=1e-11)
    np.testing.assert_allclose(ddds, -4200 * t**4 + 8400 * t**3 - 5040 * t**2 + 840 * t, atol=1e-10)


def test_path_primitive_boundary_values():
    """s(0) = 0, s(1) = 1 and s', s'', s''' vanish at both ends."""
    s0 = path_primitive(0.0)
    s1 = path_primitive(1.0)
    assert [float(x) for x in s0] == [0.0, 0.0, 0.0, 0.0]
    assert [float(x) for x in s1] == [1.0, 0.0, 0.0, 0.0]


@pytest.mark.parametrize("tau, s_expected", [(-1e9, 0.0), (-0.5, 0.0), (-1e-12, 0.0), (1 + 1e-12, 1.0),
                                             (1.5, 1.0), (1e9, 1.0)])
def test_path_primitive_is_clipped_outside_unit_interval(tau, s_expected):
    """Outside [0, 1] s is 0 before and 1 after, and every derivative is 0."""
    s, ds, dds, ddds = path_primitive(tau)
    assert float(s) == s_expected
    assert float(ds) == float(dds) == float(ddds) == 0.0


def test_path_primitive_maxima_are_35_16_and_84_over_5_sqrt5():
    """max s' = 35/16 at tau = 1/2; max |s''| = 84/(5 sqrt 5) at tau = (5 -+ sqrt 5)/10."""
    assert S1_MAX == pytest.approx(35 / 16, rel=1e-15)
    assert S2_MAX == pytest.approx(84 / (5 * np.sqrt(5)), rel=1e-15)
    _, ds, dds, _ = path_primitive(TAU)
    assert ds.max() == pytest.approx(35 / 16, rel=1e-8)
    assert np.abs(dds).max() == pytest.approx(84 / (5 * np.sqrt(5)), rel=1e-8)
    assert TAU[np.argmax(ds)] == pytest.approx(TAU_V_PEAK, abs=1e-4)
    assert TAU[np.argmax(dds)] == pytest.approx(TAU_A_PEAK, abs=1e-4)
    assert TAU[np.argmin(dds)] == pytest.approx(1 - TAU_A_PEAK, abs=1e-4)
    _, ds_peak, _, _ = path_primitive(TAU_V_PEAK)
    _, _, dds_peak, ddds_peak = path_primitive(TAU_A_PEAK)
    _, _, dds_low, _ = path_primitive(1 - TAU_A_PEAK)
    assert float(ds_peak) == pytest.approx(35 / 16, rel=1e-15)
    assert float(dds_peak) == pytest.approx(S2_MAX, rel=1e-14)
    assert float(dds_low) == pytest.approx(-S2_MAX, rel=1e-13)
    assert abs(float(ddds_peak)) < 1e-12           # s'' is stationary at its peak


def test_path_primitive_derivatives_agree_with_finite_differences():
    """s', s'', s''' equal central differences of s, s', s'' (h = 1e-5)."""
    h = 1e-5
    # the grid avoids tau = 0 and 1, where a central difference of s'' straddles the clip
    t = np.linspace(-0.2, 1.2, 1401) + 3.7e-4
    plus, minus = path_primitive(t + h), path_primitive(t - h)
    _, ds, dds, ddds = path_primitive(t)
    for k, analytic in ((0, ds), (1, dds), (2, ddds)):
        numeric = (plus[k] - minus[k]) / (2 * h)
        np.testing.assert_allclose(analytic, numeric, rtol=0, atol=2e-6 * (1 + np.abs(analytic).max()))


def test_path_primitive_is_monotonic_and_within_unit_interval():
    """s is non-decreasing, s' >= 0, and 0 <= s <= 1 for all tau."""
    s, ds, _, _ = path_primitive(np.linspace(-0.5, 1.5, 40001))
    assert np.all(np.diff(s) >= 0.0)
    assert np.all(ds >= 0.0)
    assert s.min() == 0.0 and s.max() == 1.0


def test_path_primitive_keeps_the_input_shape_and_rejects_nan():
    """path_primitive maps an array of shape (2, 3) to four (2, 3) arrays; NaN raises ValidationError."""
    out = path_primitive(np.zeros((2, 3)))
    assert all(x.shape == (2, 3) for x in out)
    with pytest.raises(ValidationError, match="tau must be finite"):
        path_primitive([0.1, np.nan])


# --- eq. (17) -------------------------------------------------------------------------------------

@given(delta=st.one_of(st.just(0.0), st.floats(1e-12, 1.0)), v=st.floats(1e-4, 10.0),
       a=st.floats(1e-4, 10.0), t_user=st.floats(0.0, 100.0))
def test_eq17_duration_matches_formula(delta, v, a, t_user):
    """duration() equals max{35 D/(16 v), sqrt(84 D/(5 sqrt5 a)), T_user}."""
    expected = max(35 * delta / (16 * v), np.sqrt(84 * delta / (5 * np.sqrt(5) * a)), t_user)
    assert duration(delta, v, a, t_user) == pytest.approx(expected, rel=1e-14, abs=0)


@given(delta=st.floats(1e-6, 1.0), v=st.floats(1e-4, 10.0), a=st.floats(1e-4, 10.0))
def test_eq17_duration_reaches_velocity_or_acceleration_limit_exactly(delta, v, a):
    """With T_user = 0 the peak velocity or acceleration of the motion equals its limit, and neither exceeds it."""
    T = duration(delta, v, a)
    v_peak = delta * S1_MAX / T
    a_peak = delta * S2_MAX / T**2
    assert v_peak <= v * (1 + 1e-12) and a_peak <= a * (1 + 1e-12)
    assert max(v_peak / v, a_peak / a) == pytest.approx(1.0, rel=1e-12)


def test_eq17_t_user_is_a_lower_bound():
    """T_user lengthens a short motion but never shortens a long one."""
    short = duration(1e-3, 0.01, 0.01)
    assert duration(1e-3, 0.01, 0.01, t_user=short + 3.0) == short + 3.0
    assert duration(1e-3, 0.01, 0.01, t_user=short / 2) == short
    assert duration(0.0, 0.01, 0.01) == 0.0
    assert duration(0.0, 0.01, 0.01, t_user=1.5) == 1.5


def test_eq17_duration_table_i_example():
    """For Delta = 10 mm, v_max = 10 mm/s, a_max = 10 mm/s^2 the acceleration term dominates (T = 1.5 s)."""
    T = duration(0.01, 0.01, 0.01)
    assert T == pytest.approx(np.sqrt(84 / (5 * np.sqrt(5))), rel=1e-15)
    assert T > 35 / 16


def test_duration_broadcasts_arrays_and_returns_float_for_scalars():
    """Array inputs give an array of the broadcast shape, scalars a Python float."""
    assert isinstance(duration(0.01, 0.01, 0.01), float)
    T = duration(np.array([0.0, 0.01, 0.02]), 0.01, np.array([[0.01], [1.0]]))
    assert T.shape == (2, 3)
    assert T[1, 1] == pytest.approx(35 * 0.01 / (16 * 0.01))


@pytest.mark.parametrize("args, fragments", [
    ((-0.01, 0.01, 0.01), ["delta must be >= 0", "-0.01"]),
    ((np.nan, 0.01, 0.01), ["delta must be finite", "nan"]),
    ((0.01, 0.0, 0.01), ["v_max must be > 0", "0.0"]),
    ((0.01, -1.0, 0.01), ["v_max must be > 0", "-1.0"]),
    ((0.01, np.inf, 0.01), ["v_max must be finite", "inf"]),
    ((0.01, 0.01, 0.0), ["a_max must be > 0", "0.0"]),
    ((0.01, 0.01, np.nan), ["a_max must be finite", "nan"]),
    ((0.01, 0.01, 0.01, -1.0), ["t_user must be >= 0", "-1.0"]),
    ((0.01, 0.01, 0.01, np.inf), ["t_user must be finite", "inf"]),
], ids=lambda v: "|".join(v) if isinstance(v, list) else None)
def test_duration_rejects_bad_inputs_naming_parameter_and_value(args, fragments):
    """duration() raises ValidationError naming the bad parameter and its value."""
    with pytest.raises(ValidationError) as info:
        duration(*args)
    for fragment in fragments:
        assert fragment in str(info.value)


# --- eqs. (20)-(21) -------------------------------------------------------------------------------

def test_eq20_21_manifold_limits_formula():
    """v_bar = sqrt(2/n) ||d||_inf/||d||_2 v_max and likewise a_bar; a zero motion uses ratio 1."""
    v_bar, a_bar = manifold_limits(np.array([[3.0, -4.0], [0.0, 0.0], [1.0, 0.0]]), 0.01, 0.02, 5)
    scale = np.sqrt(2 / 5)
    np.testing.assert_allclose(v_bar, [scale * 0.8 * 0.01, scale * 0.01, scale * 0.01], rtol=1e-15)
    np.testing.assert_allclose(a_bar, [scale * 0.8 * 0.02, scale * 0.02, scale * 0.02], rtol=1e-15)


@given(x=st.floats(-1.0, 1.0), y=st.floats(-1.0, 1.0), n=st.integers(3, 12))
def test_eq20_manifold_limit_lies_between_sqrt2_over_n_and_sqrt2_over_n_vmax(x, y, n):
    """The paper's bounds: sqrt(2)/n v_max <= v_bar <= sqrt(2/n) v_max."""
    v_bar, _ = manifold_limits([x, y], 1.0, 1.0, n)
    assert np.sqrt(2) / n * (1 - 1e-12) <= v_bar <= np.sqrt(2 / n) * (1 + 1e-12)
