"""Replanning from a moving state (common.replan): continuity, joint limits, minimal duration, eq. (18) at rest."""

from dataclasses import FrozenInstanceError
from math import factorial

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from _unit_support import D_TABLE_I, layouts, random_layout, seeds
from common.errors import ValidationError
from common.layout import JointLayout
from common.replan import (MIN_SEARCH_S, PolyTrajectory, ReplanInput, ReplanResult, joint_peaks, plan_from_state,
                           replan, replan_coefficients, replan_duration, stopping_lower_bound)
from common.sampler import sample_clarke
from common.trajectory import Trajectory, clarke_duration

V_MAX = A_MAX = 0.01          # Table I [m/s], [m/s^2]
REL_TOL = 1e-9                # floating-point slack on a limit
S_COEFFICIENTS = np.array([0.0, 0.0, 0.0, 0.0, 35.0, -84.0, 70.0, -20.0])   # s(tau), Sec. IV-A
ZERO = np.zeros(2)

limits = st.tuples(st.floats(1e-3, 0.1), st.floats(1e-3, 0.1))   # v_max [m/s], a_max [m/s^2]


def _points(rng, count, layout):
    """Clarke coordinates of the Sec. III sampler with Table I bounds (|rho_bar| <= 2 pi d / 3)."""
    return sample_clarke(rng, count, phi_max=2 * np.pi / 3, theta_max=np.pi,
                         distance_m=layout.reference_distance_m)


def _mid_motion(rng, layout, v_max=V_MAX, a_max=A_MAX):
    """The state (p, v, a, j) of an "exact" eq. (18) motion at a random time, that time, and a new goal."""
    start, goal, new_goal = _points(rng, 3, layout)
    traj = Trajectory(start, goal, clarke_duration(start, goal, layout, v_max, a_max), start_time_s=2.0)
    t = traj.start_time_s + rng.uniform(0.0, 1.0) * traj.duration_s
    return tuple(x.copy() for x in traj.evaluate(t)), t, new_goal


def _feasible_mid_motion(rng, layout, v_max=V_MAX, a_max=A_MAX):
    """The first (state, t0, goal, plan) of :func:`_mid_motion` draws that admits a replan."""
    while True:
        state, t0, goal = _mid_motion(rng, layout, v_max, a_max)
        plan = _plan_or_none(state, goal, layout, v_max, a_max, t0)
        if plan is not None:
            return state, t0, goal, plan


def _plan_or_none(state, goal, layout, v_max, a_max, t0, **kwargs):
    """plan_from_state, or None when it reports (as it must, by ValidationError) that no duration is feasible."""
    try:
        return plan_from_state(*state, goal, layout, v_max, a_max, t0, **kwargs)
    except ValidationError as exc:
        assert "no feasible duration" in str(exc)
        return None


def feasible(p0, v0, a0, j0, goal, layout, v_max, a_max, duration_s):
    """Whether the replanning trajectory of duration T keeps every joint within the limits (test reference).

    True iff the exact peaks of joint_peaks are <= v_max (1 + 1e-9) and <= a_max (1 + 1e-9),
    the acceptance rule of the duration search (formerly common.replan.feasible).
    """
    v_peak, a_peak = joint_peaks(p0, v0, a0, j0, goal, layout, duration_s)
    return v_peak <= v_max * (1 + REL_TOL) and a_peak <= a_max * (1 + REL_TOL)


def _dense_joint_peaks(traj, layout, points=10_000):
    """Largest |joint velocity| and |joint acceleration| over ``points`` times spanning the trajectory."""
    t = np.linspace(traj.start_time_s, traj.end_time_s, points)
    _, vel, acc, _ = traj.evaluate(t)
    return np.abs(layout.joints_from_clarke(vel)).max(), np.abs(layout.joints_from_clarke(acc)).max()


def _assert_within_limits(traj, state, goal, layout, v_max, a_max):
    v_exact, a_exact = joint_peaks(*state, goal, layout, traj.duration_s)
    v_dense, a_dense = _dense_joint_peaks(traj, layout)
    assert v_exact <= v_max * (1 + REL_TOL) and a_exact <= a_max * (1 + REL_TOL)
    assert v_dense <= v_max * (1 + REL_TOL) and a_dense <= a_max * (1 + REL_TOL)
    # The exact extrema are extrema: never below what sampling sees.
    assert v_dense <= v_exact * (1 + 1e-12) and a_dense <= a_exact * (1 + 1e-12)


def _hermite_solve(p0, v0, a0, j0, goal, T):
    """The eight boundary conditions of the replanning polynomial, solved as a linear system (reference)."""
    m = np.zeros((8, 8))
    rhs = np.zeros((8, 2))
    for d in range(4):
        m[d, d] = factorial(d)                                           # d-th derivative at tau = 0
        m[4 + d] = [factorial(k) / factorial(k - d) if k >= d else 0.0 for k in range(8)]   # at tau = 1
    rhs[:4] = [p0, v0 * T, a0 * T**2, j0 * T**3]
    rhs[4] = goal
    return np.linalg.solve(m, rhs).T


# --- the polynomial ---------------------------------------------------------------------------------

vectors = st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)).map(np.array)


@given(p0=vectors, v0=vectors, a0=vectors, j0=vectors, goal=vectors, T=st.floats(0.01, 100.0))
def test_closed_form_coefficients_solve_the_eight_boundary_conditions(p0, v0, a0, j0, goal, T):
    """The Hermite closed form equals the solution of p0, v0 T, a0 T^2, j0 T^3 at tau=0 and goal, 0, 0, 0 at tau=1."""
    c = replan_coefficients(p0, v0, a0, j0, goal, T)
    reference = _hermite_solve(p0, v0, a0, j0, goal, T)
    assert c.shape == (2, 8)
    np.testing.assert_allclose(c, reference, rtol=0, atol=1e-12 * max(np.abs(reference).max(), 1e-3))


@given(p0=vectors, goal=vectors, T=st.floats(0.01, 100.0))
def test_coefficients_from_rest_are_exactly_eq_18(p0, goal, T):
    """With v0 = a0 = j0 = 0 the coefficients are exactly p0 e_0 + (goal - p0) s, the polynomial of eq. (18)."""
    expected = np.outer(goal - p0, S_COEFFICIENTS)
    expected[:, 0] += p0
    np.testing.assert_array_equal(replan_coefficients(p0, ZERO, ZERO, ZERO, goal, T), expected)


# --- at rest: eq. (18) and eq. (17) ----------------------------------------------------------------

@given(layout=layouts(), seed=seeds, lim=limits, mode=st.sampled_from(["paper", "exact"]),
       t_user=st.sampled_from([0.0, 3.0, 50.0]))
def test_rest_start_is_eq_18_with_the_clarke_duration(layout, seed, lim, mode, t_user):
    """From rest, T is clarke_duration's eq. (17) exactly and the trajectory equals eq. (18) bit for bit before its end."""
    rng = np.random.default_rng(seed)
    start, goal = _points(rng, 2, layout)
    plan = plan_from_state(start, ZERO, ZERO, ZERO, goal, layout, *lim, 1.5, min_duration_s=t_user, mode=mode)
    T = clarke_duration(start, goal, layout, *lim, mode, t_user)
    assert plan.duration_s == T
    reference = Trajectory(start, goal, T, start_time_s=1.5)
    t = np.linspace(0.5, plan.end_time_s, 1001)[:-1]
    for ours, theirs in zip(plan.evaluate(t), reference.evaluate(t)):
        np.testing.assert_array_equal(ours, theirs)
    # After the end: ours is the goal exactly, Trajectory start + (goal - start), to rounding.
    after = plan.end_time_s + np.array([0.5, 1.0])
    for ours, theirs in zip(plan.evaluate(after), reference.evaluate(after)):
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-15)


@given(layout=layouts(), seed=seeds, lim=limits)
def test_rest_start_exact_duration_is_the_shortest_feasible_one(layout, seed, lim):
    """From rest in "exact" mode, feasible() accepts T of eq. (17) and rejects T (1 - 1e-3)."""
    start, goal = _points(np.random.default_rng(seed), 2, layout)
    plan = plan_from_state(start, ZERO, ZERO, ZERO, goal, layout, *lim, 0.0)
    assert feasible(start, ZERO, ZERO, ZERO, goal, layout, *lim, plan.duration_s)
    assert not feasible(start, ZERO, ZERO, ZERO, goal, layout, *lim, plan.duration_s * (1 - 1e-3))


def test_rest_start_at_the_goal_sits_there():
    """From rest at the goal, T = 0 (or min_duration_s) and the trajectory holds the goal with zero derivatives."""
    layout = JointLayout.symmetric(5, D_TABLE_I)
    p = np.array([0.003, -0.004])
    plan = plan_from_state(p, ZERO, ZERO, ZERO, p, layout, V_MAX, A_MAX, 1.0)
    assert plan.duration_s == 0.0 and plan.end_time_s == 1.0
    pos, vel, acc, jerk = plan.evaluate(np.array([0.0, 1.0, 2.0]))
    np.testing.assert_array_equal(pos, np.tile(p, (3, 1)))
    assert not vel.any() and not acc.any() and not jerk.any()
    assert plan_from_state(p, ZERO, ZERO, ZERO, p, layout, V_MAX, A_MAX, 1.0, min_duration_s=2.0).duration_s == 2.0


# --- continuity and end state ----------------------------------------------------------------------

@given(layout=layouts(), seed=seeds)
def test_replan_starts_at_the_given_state_without_a_jump(layout, seed):
    """At t0 the new trajectory's position, velocity, acceleration and jerk equal the given state (1e-12)."""
    state, t0, goal = _mid_motion(np.random.default_rng(seed), layout)
    plan = _plan_or_none(state, goal, layout, V_MAX, A_MAX, t0)
    assume(plan is not None)
    for ours, given_value in zip(plan.evaluate(t0), state):
        np.testing.assert_allclose(ours, given_value, rtol=1e-12, atol=1e-12 * np.abs(given_value).max())
    # Continuous from the right as well: a nanosecond later each quantity has moved by its
    # derivative times the step, nothing has jumped.
    h = (t0 + 1e-9) - t0
    later = plan.evaluate(t0 + h)
    for k in range(3):
        np.testing.assert_allclose(later[k], state[k] + h * state[k + 1], rtol=0, atol=1e-15)


@given(layout=layouts(), seed=seeds)
def test_replan_ends_at_the_goal_at_rest(layout, seed):
    """At and after t0 + T the trajectory is exactly the goal at rest, and the polynomial arrives there continuously."""
    state, t0, goal = _mid_motion(np.random.default_rng(seed), layout)
    plan = _plan_or_none(state, goal, layout, V_MAX, A_MAX, t0)
    assume(plan is not None)
    pos, vel, acc, jerk = plan.evaluate(plan.end_time_s + np.array([0.0, 1.0, 100.0]))
    np.testing.assert_array_equal(pos, np.tile(goal, (3, 1)))
    assert not vel.any() and not acc.any() and not jerk.any()
    c = plan.coefficients       # tau -> 1 from the left: the polynomial's value and derivatives
    np.testing.assert_allclose(c.sum(axis=1), goal, rtol=0, atol=1e-14)
    for k in (1, 2, 3):
        derivative = np.polynomial.polynomial.polyder(c, k, axis=1).sum(axis=1)
        assert np.abs(derivative).max() <= 1e-12 * np.abs(c).max()


def test_evaluate_follows_the_convention_of_trajectory_evaluate():
    """evaluate takes a scalar or an (m,) array and returns t.shape + (2,), like Trajectory.evaluate; before t0 it gives the tau = 0 state."""
    layout = JointLayout.symmetric(5, D_TABLE_I)
    state, t0, goal, plan = _feasible_mid_motion(np.random.default_rng(3), layout)
    reference = Trajectory(goal, goal, 1.0)
    for t in (1.0, np.array([0.0, 1.0, 2.0, 3.0, 4.0]), np.linspace(0.0, 10.0, 20)):
        ours, theirs = plan.evaluate(t), reference.evaluate(t)
        assert [x.shape for x in ours] == [x.shape for x in theirs] == [np.shape(t) + (2,)] * 4
    for before, at_start in zip(plan.evaluate(t0 - 5.0), plan.evaluate(t0)):
        np.testing.assert_array_equal(before, at_start)
    # evaluate (Hermite form on s of Sec. IV-A) and the stored coefficients describe one polynomial.
    t = np.linspace(t0, plan.end_time_s, 257)
    tau = (t - t0) / plan.duration_s
    direct = np.polynomial.polynomial.polyval(tau, plan.coefficients.T).T
    np.testing.assert_allclose(plan.evaluate(t)[0], direct, rtol=0, atol=1e-15)


def test_poly_trajectory_is_immutable_and_checks_its_fields():
    """PolyTrajectory is frozen with read-only arrays, and rejects coefficients that do not end at the goal at rest."""
    c = replan_coefficients(ZERO, [0.001, 0.0], ZERO, ZERO, [0.01, 0.0], 2.0)
    traj = PolyTrajectory(0.0, 2.0, c, np.array([0.01, 0.0]))
    with pytest.raises(FrozenInstanceError):
        traj.duration_s = 1.0
    with pytest.raises(ValueError):
        traj.coefficients[0, 0] = 1.0
    with pytest.raises(ValidationError, match="coefficients must end at goal"):
        PolyTrajectory(0.0, 2.0, c, np.array([0.02, 0.0]))
    with pytest.raises(ValidationError, match=r"coefficients must have shape \(2, 8\)"):
        PolyTrajectory(0.0, 2.0, c[:, :7], np.array([0.01, 0.0]))
    with pytest.raises(ValidationError, match="duration_s must be >= 0"):
        PolyTrajectory(0.0, -2.0, c, np.array([0.01, 0.0]))


# --- joint limits -----------------------------------------------------------------------------------

MID_MOTION_LAYOUTS = ([pytest.param(JointLayout.symmetric(n, D_TABLE_I), id=f"symmetric-{n}") for n in range(3, 9)]
                      + [pytest.param(random_layout(np.random.default_rng(100 + n), n, per_joint_distance=True),
                                      id=f"asymmetric-{n}") for n in (3, 5, 7)])


@pytest.mark.parametrize("layout", MID_MOTION_LAYOUTS)
def test_replan_in_the_middle_of_an_eq_18_motion_never_exceeds_joint_limits(layout):
    """Replanning mid-motion to a new random goal keeps every joint within v_max and a_max: exact extrema and 1e4 samples."""
    rng = np.random.default_rng(layout.n)
    planned = 0
    for _ in range(40):
        state, t0, goal = _mid_motion(rng, layout)
        plan = _plan_or_none(state, goal, layout, V_MAX, A_MAX, t0)
        if plan is None:
            continue
        planned += 1
        _assert_within_limits(plan, state, goal, layout, V_MAX, A_MAX)
    # Some mid-motion states admit no degree-7 replan at all (about one in five with Table I
    # limits); the test must still have checked a clear majority.
    assert planned >= 24


@settings(max_examples=100)
@given(layout=layouts(), seed=seeds, lim=limits)
def test_replan_never_exceeds_joint_limits_for_any_layout_and_limits(layout, seed, lim):
    """For random layouts, limits and mid-motion states, a returned replan never exceeds v_max or a_max."""
    state, t0, goal = _mid_motion(np.random.default_rng(seed), layout, *lim)
    plan = _plan_or_none(state, goal, layout, *lim, t0)
    assume(plan is not None)
    _assert_within_limits(plan, state, goal, layout, *lim)


@settings(max_examples=100)
@given(layout=layouts(), seed=seeds, lim=limits, t_user=st.sampled_from([0.0, 0.0, 2.0, 8.0]))
def test_replan_duration_is_near_minimal(layout, seed, lim, t_user):
    """T is feasible and T (1 - 1e-3) is not, unless T is the lower bound (min_duration_s or the 1 ms floor) itself."""
    state, t0, goal = _mid_motion(np.random.default_rng(seed), layout, *lim)
    plan = _plan_or_none(state, goal, layout, *lim, t0, min_duration_s=t_user)
    assume(plan is not None)
    T = plan.duration_s
    assert T >= t_user
    assert feasible(*state, goal, layout, *lim, T)
    if T not in (t_user, MIN_SEARCH_S):
        assert not feasible(*state, goal, layout, *lim, T * (1 - 1e-3))


def test_min_duration_is_returned_when_it_is_feasible():
    """A feasible min_duration_s above the shortest duration is returned exactly; the result is never below it."""
    layout = JointLayout.symmetric(6, D_TABLE_I)
    rng = np.random.default_rng(21)
    returned_exactly = 0
    for _ in range(20):
        state, t0, goal = _mid_motion(rng, layout)
        shortest = _plan_or_none(state, goal, layout, V_MAX, A_MAX, t0)
        if shortest is None:
            continue
        t_user = 1.05 * shortest.duration_s
        plan = _plan_or_none(state, goal, layout, V_MAX, A_MAX, t0, min_duration_s=t_user)
        if plan is None:        # t_user lies beyond the window of feasible durations
            continue
        assert plan.duration_s >= t_user
        if feasible(*state, goal, layout, V_MAX, A_MAX, t_user):
            assert plan.duration_s == t_user
            returned_exactly += 1
    assert returned_exactly >= 10


@given(layout=layouts(), seed=seeds)
def test_vanishing_velocity_gives_the_rest_duration(layout, seed):
    """A state with a tiny velocity (1e-12 m/s) gets the "exact" eq. (17) duration to within the 1e-4 bisection."""
    start, goal = _points(np.random.default_rng(seed), 2, layout)
    assume(np.abs(layout.joints_from_clarke(goal - start)).max() > 1e-4)
    rest = clarke_duration(start, goal, layout, V_MAX, A_MAX, "exact")
    plan = plan_from_state(start, np.array([1e-12, 0.0]), ZERO, ZERO, goal, layout, V_MAX, A_MAX, 0.0)
    assert rest * (1 - 1e-6) <= plan.duration_s <= rest * (1 + 1.01e-4)


def test_feasibility_is_not_monotone_in_duration_when_the_state_has_jerk():
    """With jerk at t0 the feasible durations form a bounded window: too short and too long both break a limit."""
    layout = JointLayout.symmetric(3, D_TABLE_I)
    state = (ZERO, ZERO, ZERO, np.array([0.001, 0.0]))
    goal = np.array([0.002, 0.0])
    plan = plan_from_state(*state, goal, layout, V_MAX, A_MAX, 0.0)
    T = plan.duration_s
    assert feasible(*state, goal, layout, V_MAX, A_MAX, T)
    assert feasible(*state, goal, layout, V_MAX, A_MAX, 10 * T)
    assert not feasible(*state, goal, layout, V_MAX, A_MAX, T * (1 - 1e-3))
    assert not feasible(*state, goal, layout, V_MAX, A_MAX, 100 * T)


# --- exact extrema and the lower bound --------------------------------------------------------------

@settings(max_examples=100)
@given(layout=layouts(), seed=seeds, T=st.floats(0.05, 50.0))
def test_exact_joint_peaks_agree_with_dense_sampling(layout, seed, T):
    """joint_peaks (end points and roots of the next derivative) is >= and within 1e-6 of 1e5-point sampling."""
    rng = np.random.default_rng(seed)
    state = tuple(x * s for x, s in zip(_points(rng, 4, layout), (1.0, 0.3, 0.3, 0.3)))
    goal = _points(rng, 1, layout)[0]
    plan = PolyTrajectory(0.0, T, replan_coefficients(*state, goal, T), goal)
    v_dense, a_dense = _dense_joint_peaks(plan, layout, points=100_000)
    v_exact, a_exact = joint_peaks(*state, goal, layout, T)
    assert v_dense <= v_exact * (1 + 1e-12) and v_exact <= v_dense * (1 + 1e-6)
    assert a_dense <= a_exact * (1 + 1e-12) and a_exact <= a_dense * (1 + 1e-6)


def test_joints_orthogonal_to_the_whole_motion_are_handled():
    """When a joint does not move at all (zero polynomials) or barely (1e-16), peaks and plans are still exact and within limits."""
    layout = JointLayout.symmetric(4, D_TABLE_I)          # joints 0 and 2 lie on the real axis
    state = (np.array([0.0, 0.004]), np.array([0.0, 0.003]), np.array([0.0, -0.002]), np.array([0.0, 0.001]))
    goal = np.array([0.0, -0.01])
    joints = layout.joints_from_clarke(np.stack(state + (goal,)))
    assert not joints[:, 0].any() and 0 < np.abs(joints[:, 2]).max() < 1e-17
    plan = plan_from_state(*state, goal, layout, V_MAX, A_MAX, 0.0)
    _assert_within_limits(plan, state, goal, layout, V_MAX, A_MAX)
    v_dense, a_dense = _dense_joint_peaks(plan, layout, points=100_000)
    v_exact, a_exact = joint_peaks(*state, goal, layout, plan.duration_s)
    assert v_exact == pytest.approx(v_dense, rel=1e-6) and a_exact == pytest.approx(a_dense, rel=1e-6)


def test_stopping_lower_bound_matches_the_double_integrator():
    """The bound is |delta|/v_max or the bang-bang time: 2 sqrt(delta/a) from rest, (1 + sqrt 2) nu/a to come back."""
    a = 0.01
    assert stopping_lower_bound(np.array([[0.004, 0.0]]), 1.0, a) == pytest.approx(2 * np.sqrt(0.004 / a))
    assert stopping_lower_bound(np.array([[0.0, 0.003]]), 1.0, a) == pytest.approx((1 + np.sqrt(2)) * 0.003 / a)
    assert stopping_lower_bound(np.array([[-0.004, 0.0]]), 1.0, a) == pytest.approx(2 * np.sqrt(0.004 / a))
    assert stopping_lower_bound(np.array([[0.004, 0.0]]), 1e-4, a) == pytest.approx(40.0)


@settings(max_examples=40)
@given(layout=layouts(), seed=seeds)
def test_no_duration_below_the_stopping_lower_bound_is_feasible(layout, seed):
    """No duration below stopping_lower_bound is feasible (checked exactly on 300 durations), so the search loses nothing there."""
    state, _, goal = _mid_motion(np.random.default_rng(seed), layout)
    weights = layout.decoder @ np.stack([goal - state[0], state[1]], axis=1)
    bound = stopping_lower_bound(weights, V_MAX, A_MAX)
    for T in np.geomspace(1e-3, bound * (1 - 1e-6), 300):
        assert not feasible(*state, goal, layout, V_MAX, A_MAX, T)


# --- errors -----------------------------------------------------------------------------------------

GOOD = dict(p0=[0.001, 0.0], v0=[0.001, 0.0], a0=[0.0, 0.001], j0=[0.0, 0.0], goal=[0.01, 0.0],
            layout=JointLayout.symmetric(5, D_TABLE_I), v_max=V_MAX, a_max=A_MAX, start_time_s=0.0)


BAD_INPUTS = [
    (dict(p0=[0.0, 0.0, 0.0]), ["p0 must have shape (2,)", "(3,)"]),
    (dict(v0=[np.nan, 0.0]), ["v0 must be finite", "nan"]),
    (dict(a0=[[0.0, 0.0]]), ["a0 must have shape (2,)", "(1, 2)"]),
    (dict(j0="fast"), ["j0 must be numeric"]),
    (dict(goal=[0.0, np.inf]), ["goal must be finite", "inf"]),
    (dict(v_max=0.0), ["v_max must be > 0", "0.0"]),
    (dict(a_max=-0.01), ["a_max must be > 0", "-0.01"]),
    (dict(start_time_s=np.nan), ["start_time_s must be finite"]),
    (dict(start_time_s=[0.0, 1.0]), ["start_time_s must be a scalar"]),
    (dict(min_duration_s=-1.0), ["min_duration_s must be >= 0", "-1.0"]),
    (dict(mode="fast"), ["mode must be one of", "'fast'"]),
    (dict(layout="symmetric"), ["layout must be a JointLayout", "str"]),
]


@pytest.mark.parametrize("override, fragments", BAD_INPUTS, ids=lambda v: next(iter(v)) if isinstance(v, dict) else None)
def test_plan_from_state_rejects_bad_inputs_naming_the_parameter(override, fragments):
    """Each bad input raises ValidationError whose message names the parameter and its bad value."""
    with pytest.raises(ValidationError) as info:
        plan_from_state(**{**GOOD, **override})
    for fragment in fragments:
        assert fragment in str(info.value)


def test_errors_carry_the_segment_prefix():
    """With where="segment 2: " the message starts with the segment."""
    with pytest.raises(ValidationError, match=r"^segment 2: v_max must be > 0"):
        plan_from_state(**{**GOOD, "v_max": -1.0}, where="segment 2: ")


@pytest.mark.parametrize("name, value, limit_name", [
    ("v0", [0.0101, 0.0], "v_max"),       # joint 0 of eq. (1) moves at 1.01 v_max
    ("a0", [-0.0102, 0.0], "a_max"),
])
def test_state_beyond_the_joint_limits_raises_naming_the_value(name, value, limit_name):
    """A state whose decoded velocity or acceleration already exceeds its limit is rejected, naming v0 or a0."""
    with pytest.raises(ValidationError) as info:
        plan_from_state(**{**GOOD, "v0": [0.0, 0.0], "a0": [0.0, 0.0], name: value})
    message = str(info.value)
    assert f"{name} exceeds the joint limit" in message and limit_name in message


def test_state_at_the_limit_within_tolerance_is_accepted():
    """A state exactly at v_max (to 1e-9 relative) is not rejected as beyond the limit."""
    plan = plan_from_state(**{**GOOD, "p0": [0.0, 0.0], "v0": [V_MAX * (1 + 1e-10), 0.0], "a0": [0.0, 0.0],
                              "layout": JointLayout.symmetric(4, D_TABLE_I), "goal": [0.02, 0.0]})
    assert plan.duration_s > 0


def test_a_state_with_no_feasible_duration_raises():
    """Acceleration at 0.99 a_max with jerk pushing it further out admits no duration up to 1e4 s."""
    with pytest.raises(ValidationError, match="no feasible duration"):
        plan_from_state([0.0, 0.0], [0.0, 0.0], [0.0099, 0.0], [0.05, 0.0], [0.02, 0.0],
                        JointLayout.symmetric(3, D_TABLE_I), V_MAX, A_MAX, 0.0)


@pytest.mark.parametrize("func, args, fragment", [
    (replan_coefficients, (ZERO, ZERO, ZERO, ZERO, ZERO, 0.0), "duration_s must be > 0"),
    (joint_peaks, (ZERO, ZERO, ZERO, ZERO, ZERO, GOOD["layout"], -1.0), "duration_s must be > 0"),
    (feasible, (ZERO, ZERO, ZERO, [1.0], ZERO, GOOD["layout"], V_MAX, A_MAX, 1.0), "j0 must have shape (2,)"),
], ids=["replan_coefficients", "joint_peaks", "feasible"])
def test_helpers_validate_their_inputs(func, args, fragment):
    """replan_coefficients, joint_peaks and feasible reject bad inputs naming the parameter."""
    with pytest.raises(ValidationError) as info:
        func(*args)
    assert fragment in str(info.value)


# --- the replan API: OK / INFEASIBLE / INVALID -------------------------------------------------------

def _input(**override):
    return ReplanInput(**{**GOOD, **override})


@pytest.mark.parametrize("override, fragments", BAD_INPUTS, ids=lambda v: next(iter(v)) if isinstance(v, dict) else None)
def test_replan_reports_bad_inputs_as_invalid_naming_the_parameter(override, fragments):
    """Each bad input is INVALID (no trajectory, no exception) with the message plan_from_state raises; replan_duration agrees."""
    result, traj, detail = replan(_input(**override))
    assert result is ReplanResult.INVALID and traj is None
    for fragment in fragments:
        assert fragment in detail
    assert replan_duration(_input(**override)) == (ReplanResult.INVALID, None, detail)


def test_replan_rejects_a_goal_beyond_the_workspace_as_invalid():
    """With phi_max_rad, a goal bending more than phi_max (|g| / d_ref) is INVALID; on the edge it is planned."""
    layout = GOOD["layout"]
    edge = np.array([layout.reference_distance_m * 2 * np.pi / 3, 0.0])
    result, traj, detail = replan(_input(goal=edge * 1.01, phi_max_rad=2 * np.pi / 3, where="segment 1: "))
    assert result is ReplanResult.INVALID and traj is None
    assert detail.startswith("segment 1: goal bends") and "beyond phi_max = 2.094 rad" in detail
    result, traj, _ = replan(_input(p0=ZERO, v0=ZERO, a0=ZERO, goal=edge, phi_max_rad=2 * np.pi / 3))
    assert result is ReplanResult.OK and traj.duration_s > 0
    assert replan(_input(phi_max_rad=0.0))[0] is ReplanResult.INVALID


def test_replan_reports_a_state_without_a_feasible_duration_as_infeasible():
    """No duration up to 1e4 s, or a state already beyond a limit: INFEASIBLE (retry later), not INVALID."""
    layout = JointLayout.symmetric(3, D_TABLE_I)
    inp = ReplanInput([0.0, 0.0], [0.0, 0.0], [0.0099, 0.0], [0.05, 0.0], [0.02, 0.0], layout, V_MAX, A_MAX)
    result, traj, detail = replan(inp)
    assert result is ReplanResult.INFEASIBLE and traj is None and "no feasible duration" in detail
    assert replan_duration(inp) == (ReplanResult.INFEASIBLE, None, detail)
    result, traj, detail = replan(_input(v0=[0.0101, 0.0], a0=[0.0, 0.0]))
    assert result is ReplanResult.INFEASIBLE and traj is None and "v0 exceeds the joint limit" in detail
    result, _, detail = replan(_input(min_duration_s=2e4))
    assert result is ReplanResult.INFEASIBLE and "no feasible duration" in detail


@settings(max_examples=50)
@given(layout=layouts(), seed=seeds, lim=limits, rest=st.booleans(), mode=st.sampled_from(["paper", "exact"]))
def test_replan_plan_from_state_and_replan_duration_agree_bit_for_bit(layout, seed, lim, rest, mode):
    """replan's trajectory equals plan_from_state's (the checked constructor) exactly, and replan_duration is its duration."""
    state, t0, goal = _mid_motion(np.random.default_rng(seed), layout, *lim)
    if rest:
        state = (state[0], ZERO, ZERO, ZERO)
    inp = ReplanInput(*state, goal, layout, *lim, t0, mode=mode)
    result, traj, detail = replan(inp)
    duration = replan_duration(inp)
    if result is not ReplanResult.OK:
        assert not rest and result is ReplanResult.INFEASIBLE and duration == (result, None, detail)
        return
    assert detail == "" and duration == (ReplanResult.OK, traj.duration_s, "")
    reference = plan_from_state(*state, goal, layout, *lim, t0, mode=mode)
    checked = PolyTrajectory(traj.start_time_s, traj.duration_s, traj.coefficients, traj.goal)
    assert traj.duration_s == reference.duration_s and traj.start_time_s == reference.start_time_s
    np.testing.assert_array_equal(traj.coefficients, reference.coefficients)
    t = np.linspace(t0 - 1.0, traj.end_time_s + 1.0, 101)
    for ours, theirs, again in zip(traj.evaluate(t), reference.evaluate(t), checked.evaluate(t)):
        np.testing.assert_array_equal(ours, theirs)
        np.testing.assert_array_equal(ours, again)
    assert traj.state_at(t0 + 0.5 * traj.duration_s) == checked.state_at(t0 + 0.5 * traj.duration_s)


def test_replan_leaves_the_callers_arrays_alone():
    """The trajectory owns read-only copies: the caller's goal and state arrays stay writable and unchanged."""
    goal = np.array([0.01, 0.0])
    p0 = np.array([0.001, 0.0])
    result, traj, _ = replan(_input(p0=p0, goal=goal))
    assert result is ReplanResult.OK
    assert goal.flags.writeable and p0.flags.writeable
    goal[0] = 0.5
    assert traj.goal[0] == 0.01
    with pytest.raises(ValueError):
        traj.goal[0] = 1.0
    with pytest.raises(FrozenInstanceError):
        _input().goal = goal
