"""Joint-space limits of eq. (18) trajectories, both duration modes, and synchronized plans (Sec. IV)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from _unit_support import D_TABLE_I, layouts, seeds
from common.errors import ValidationError
from common.layout import JointLayout
from common.sampler import sample_clarke
from common.trajectory import (TAU_A_PEAK, TAU_V_PEAK, Trajectory, clarke_duration, duration,
                               manifold_limits, plan_synchronized)

REL_TOL = 1e-9          # floating-point slack allowed on top of a limit
REACH_TOL = 5e-3        # "exact" must come within 0.5 % of a limit on the dense grid

limits = st.tuples(st.floats(1e-3, 1.0), st.floats(1e-3, 1.0))   # v_max [m/s], a_max [m/s^2]
modes = st.sampled_from(["paper", "exact"])


def _start_goal(seed, layout, theta_max=np.pi):
    rng = np.random.default_rng(seed)
    pts = sample_clarke(rng, 2, phi_max=2 * np.pi / 3, theta_max=theta_max,
                        distance_m=layout.reference_distance_m)
    return pts[0], pts[1]


def _times(traj):
    """A dense grid over the motion and beyond, followed by the analytic peak times."""
    T, t0 = traj.duration_s, traj.start_time_s
    dense = t0 + np.linspace(-0.1 * T, 1.1 * T, 2401)
    peaks = t0 + T * np.array([TAU_V_PEAK, TAU_A_PEAK, 1.0 - TAU_A_PEAK])
    return dense, peaks


def _joint_peaks(traj, layout, t):
    """Largest |joint velocity| and |joint acceleration| of the decoded trajectory at times t."""
    _, vel, acc, _ = traj.evaluate(t)
    return (np.abs(layout.joints_from_clarke(vel)).max(),
            np.abs(layout.joints_from_clarke(acc)).max())


@settings(max_examples=300)
@given(layout=layouts(), seed=seeds, lim=limits, mode=modes)
def test_sampled_trajectory_never_exceeds_joint_velocity_or_acceleration_limit(layout, seed, lim, mode):
    """In both modes, no joint of a decoded eq. (18) trajectory exceeds v_max or a_max, densely or at the peaks."""
    v_max, a_max = lim
    start, goal = _start_goal(seed, layout)
    traj = Trajectory(start, goal, clarke_duration(start, goal, layout, v_max, a_max, mode))
    for t in _times(traj):
        v_peak, a_peak = _joint_peaks(traj, layout, t)
        assert v_peak <= v_max * (1 + REL_TOL)
        assert a_peak <= a_max * (1 + REL_TOL)


@settings(max_examples=200)
@given(layout=layouts(), seed=seeds, lim=limits)
def test_exact_mode_busiest_joint_reaches_a_limit(layout, seed, lim):
    """In "exact" mode the busiest joint meets v_max or a_max: within 0.5 % on a dense grid, to 1e-9 at the peaks."""
    v_max, a_max = lim
    start, goal = _start_goal(seed, layout)
    traj = Trajectory(start, goal, clarke_duration(start, goal, layout, v_max, a_max, "exact"))
    dense, peaks = _times(traj)
    v_d, a_d = _joint_peaks(traj, layout, dense)
    assert max(v_d / v_max, a_d / a_max) >= 1 - REACH_TOL
    v_p, a_p = _joint_peaks(traj, layout, peaks)
    assert max(v_p / v_max, a_p / a_max) == pytest.approx(1.0, abs=REL_TOL)


@settings(max_examples=200)
@given(layout=layouts(), seed=seeds, lim=limits, t_user=st.floats(0.0, 20.0))
def test_paper_mode_is_never_shorter_than_exact_mode(layout, seed, lim, t_user):
    """The conservative "paper" duration (eqs. (19)-(21)) is >= the "exact" duration for the same motion."""
    start, goal = _start_goal(seed, layout)
    t_paper = clarke_duration(start, goal, layout, *lim, "paper", t_user)
    t_exact = clarke_duration(start, goal, layout, *lim, "exact", t_user)
    assert t_paper >= t_exact * (1 - 1e-12)
    assert t_exact >= t_user


@given(n=st.integers(3, 12), seed=seeds, lim=limits)
def test_paper_mode_is_eq17_with_eq19_and_manifold_limits_for_symmetric_layout(n, seed, lim):
    """For eq. (1), "paper" is eq. (17) over ||delta rho_bar||_inf (eq. (19)) with v_bar, a_bar of eqs. (20)-(21)."""
    layout = JointLayout.symmetric(n, D_TABLE_I)
    start, goal = _start_goal(seed, layout)
    v_bar, a_bar = manifold_limits(goal - start, *lim, n)
    expected = duration(np.abs(goal - start).max(), v_bar, a_bar)
    assert clarke_duration(start, goal, layout, *lim, "paper") == pytest.approx(expected, rel=1e-12)


@given(layout=layouts(), seed=seeds, lim=limits)
def test_exact_mode_is_eq17_over_joint_space_extent(layout, seed, lim):
    """"exact" is eq. (17) with Delta rho = ||D (goal - start)||_inf, the decoded joint-space extent (eq. (16))."""
    start, goal = _start_goal(seed, layout)
    delta = np.abs(layout.joints_from_clarke(goal) - layout.joints_from_clarke(start)).max()
    assert clarke_duration(start, goal, layout, *lim, "exact") == pytest.approx(duration(delta, *lim), rel=1e-9)


def test_clarke_duration_of_a_batch_matches_each_motion():
    """Start/goal of shape (S, 2) give S durations, each equal to the single-motion duration."""
    layout = JointLayout.symmetric(5, D_TABLE_I)
    pts = sample_clarke(np.random.default_rng(11), (6, 2), phi_max=2.0, theta_max=np.pi, distance_m=D_TABLE_I)
    for mode in ("paper", "exact"):
        batch = clarke_duration(pts[:, 0], pts[:, 1], layout, 0.01, 0.01, mode)
        assert batch.shape == (6,)
        single = [clarke_duration(pts[i, 0], pts[i, 1], layout, 0.01, 0.01, mode) for i in range(6)]
        np.testing.assert_allclose(batch, single, rtol=1e-15)


def test_zero_motion_has_duration_t_user_and_stays_at_goal():
    """start == goal gives T = T_user (0 by default); the trajectory then sits at the goal with zero velocity."""
    layout = JointLayout.symmetric(4, D_TABLE_I)
    p = np.array([0.002, -0.001])
    for mode in ("paper", "exact"):
        assert clarke_duration(p, p, layout, 0.01, 0.01, mode) == 0.0
        assert clarke_duration(p, p, layout, 0.01, 0.01, mode, t_user=2.0) == 2.0
    pos, vel, acc, jerk = Trajectory(p, p, 0.0).evaluate(np.array([-1.0, 0.0, 1.0]))
    np.testing.assert_array_equal(pos, np.tile(p, (3, 1)))
    assert not vel.any() and not acc.any() and not jerk.any()


# --- synchronized plans -------------------------------------------------------------------------

@settings(max_examples=150)
@given(seed=seeds, lim=limits, mode=modes, segments=st.integers(1, 5), t_user=st.floats(0.0, 3.0))
def test_plan_synchronized_uses_longest_duration_and_no_segment_exceeds_limits(seed, lim, mode, segments, t_user):
    """plan_synchronized gives every segment the longest duration; no segment's joints exceed v_max or a_max."""
    v_max, a_max = lim
    rng = np.random.default_rng(seed)
    seg_layouts = [JointLayout.symmetric(int(rng.integers(3, 13)), float(rng.uniform(0.005, 0.015)))
                   if rng.random() < 0.5 else
                   JointLayout(rng.uniform(0, 2 * np.pi, 3).tolist() + [0.0, 2.0, 4.0],
                               rng.uniform(0.005, 0.015, 6))
                   for _ in range(segments)]
    pts = np.stack([sample_clarke(rng, 2, phi_max=2 * np.pi / 3, theta_max=np.pi,
                                  distance_m=lay.reference_distance_m) for lay in seg_layouts])
    starts, goals = pts[:, 0], pts[:, 1]
    traj, durations = plan_synchronized(starts, goals, seg_layouts, v_max, a_max, mode, t_user, start_time_s=5.0)
    own = [clarke_duration(starts[i], goals[i], seg_layouts[i], v_max, a_max, mode, t_user) for i in range(segments)]
    np.testing.assert_allclose(durations, own, rtol=1e-15)
    assert traj.duration_s == max(own)
    assert traj.start_time_s == 5.0
    np.testing.assert_array_equal(traj.start, starts)
    np.testing.assert_array_equal(traj.goal, goals)
    dense, peaks = _times(traj)
    for t in (dense, peaks):
        _, vel, acc, _ = traj.evaluate(t)           # (m, S, 2)
        for i, lay in enumerate(seg_layouts):
            assert np.abs(lay.joints_from_clarke(vel[:, i])).max() <= v_max * (1 + REL_TOL)
            assert np.abs(lay.joints_from_clarke(acc[:, i])).max() <= a_max * (1 + REL_TOL)
    if mode == "exact" and t_user == 0.0:
        busiest = int(np.argmax(durations))
        _, vel, acc, _ = traj.evaluate(peaks)
        v_p = np.abs(seg_layouts[busiest].joints_from_clarke(vel[:, busiest])).max()
        a_p = np.abs(seg_layouts[busiest].joints_from_clarke(acc[:, busiest])).max()
        assert max(v_p / v_max, a_p / a_max) == pytest.approx(1.0, abs=REL_TOL)


def test_synchronized_segments_start_and_end_together():
    """All segments leave their start at t0 and arrive at their goal at t0 + T, at rest."""
    seg_layouts = [JointLayout.symmetric(5, D_TABLE_I)] * 3
    starts = np.array([[0.0, 0.0], [0.01, 0.0], [0.0, -0.005]])
    goals = np.array([[0.001, 0.0], [-0.01, 0.01], [0.0, 0.005]])
    traj, durations = plan_synchronized(starts, goals, seg_layouts, 0.01, 0.01, "exact", start_time_s=1.0)
    assert durations[0] < traj.duration_s
    pos, vel, acc, _ = traj.evaluate(np.array([1.0, traj.end_time_s]))
    np.testing.assert_allclose(pos[0], starts, atol=1e-18)
    np.testing.assert_allclose(pos[1], goals, atol=1e-18)
    assert not vel.any() and not acc.any()


# --- Trajectory -------------------------------------------------------------------------------------

def test_trajectory_is_eq15_in_time_with_derivatives_scaled_by_duration():
    """Trajectory.evaluate returns start + delta*s(tau), delta*s'/T, delta*s''/T^2, delta*s'''/T^3."""
    start, goal = np.array([1.0, -2.0, 1.0]), np.array([0.0, 2.0, -2.0])
    traj = Trajectory(start, goal, 4.0, start_time_s=2.0)
    t = np.array([1.0, 2.0, 3.0, 4.0, 6.0, 9.0])
    pos, vel, acc, jerk = traj.evaluate(t)
    assert pos.shape == (6, 3)
    tau = np.clip((t - 2.0) / 4.0, 0, 1)
    s = 35 * tau**4 - 84 * tau**5 + 70 * tau**6 - 20 * tau**7
    np.testing.assert_allclose(pos, start + np.outer(s, goal - start), atol=1e-15)
    np.testing.assert_allclose(vel[3], (goal - start) * 35 / 16 / 4.0, rtol=1e-14)
    np.testing.assert_allclose(jerk[0], 0.0)
    assert traj.end_time_s == 6.0


@pytest.mark.parametrize("kwargs, fragments", [
    (dict(start=[0.0, 0.0], goal=[0.0, 0.0, 0.0], duration_s=1.0), ["one shape", "(2,)", "(3,)"]),
    (dict(start=1.0, goal=2.0, duration_s=1.0), ["start and goal", "()"]),
    (dict(start=[0.0, np.nan], goal=[0.0, 0.0], duration_s=1.0), ["start must be finite", "nan"]),
    (dict(start=[0.0, 0.0], goal=[np.inf, 0.0], duration_s=1.0), ["goal must be finite", "inf"]),
    (dict(start=[0.0, 0.0], goal=[0.0, 0.0], duration_s=-1.0), ["duration_s must be >= 0", "-1.0"]),
    (dict(start=[0.0, 0.0], goal=[0.0, 0.0], duration_s=np.nan), ["duration_s must be finite", "nan"]),
    (dict(start=[0.0, 0.0], goal=[0.0, 0.0], duration_s=1.0, start_time_s=np.inf),
     ["start_time_s must be finite", "inf"]),
], ids=lambda v: "|".join(v) if isinstance(v, list) else None)
def test_trajectory_rejects_bad_fields(kwargs, fragments):
    """A Trajectory with mismatched shapes, non-finite values or negative duration raises ValidationError."""
    with pytest.raises(ValidationError) as info:
        Trajectory(**kwargs)
    for fragment in fragments:
        assert fragment in str(info.value)


@pytest.mark.parametrize("kwargs, fragments", [
    (dict(mode="fast"), ["mode must be one of", "'fast'"]),
    (dict(v_max=0.0), ["v_max must be > 0", "0.0"]),
    (dict(a_max=-0.01), ["a_max must be > 0", "-0.01"]),
    (dict(start=[0.0, np.nan]), ["start must be finite", "nan"]),
    (dict(goal=[0.0, 0.0, 0.0]), ["goal must have shape (..., 2)", "(3,)"]),
    (dict(t_user=-1.0), ["t_user must be >= 0", "-1.0"]),
    (dict(where="segment 2: ", v_max=-1.0), ["segment 2: v_max must be > 0", "-1.0"]),
], ids=lambda v: "|".join(v) if isinstance(v, list) else None)
def test_clarke_duration_rejects_bad_inputs_naming_parameter_and_value(kwargs, fragments):
    """clarke_duration raises ValidationError naming the bad parameter (and segment) and the value."""
    args = dict(start=[0.0, 0.0], goal=[0.001, 0.0], layout=JointLayout.symmetric(5, D_TABLE_I),
                v_max=0.01, a_max=0.01)
    args.update(kwargs)
    with pytest.raises(ValidationError) as info:
        clarke_duration(**args)
    for fragment in fragments:
        assert fragment in str(info.value)


def test_plan_synchronized_rejects_mismatched_segments_and_names_the_segment():
    """plan_synchronized rejects a layout count that differs from S and names the segment of a bad mode."""
    lay = JointLayout.symmetric(5, D_TABLE_I)
    z = np.zeros((2, 2))
    with pytest.raises(ValidationError, match=r"S = len\(layouts\) = 1.*\(2, 2\)"):
        plan_synchronized(z, z, [lay], 0.01, 0.01)
    with pytest.raises(ValidationError, match=r"segment 0: mode must be one of .*'slow'"):
        plan_synchronized(z, z, [lay, lay], 0.01, 0.01, mode="slow")
    with pytest.raises(ValidationError, match="starts must have shape"):
        plan_synchronized(np.zeros((2, 3)), z, [lay, lay], 0.01, 0.01)


@given(seed=seeds, m=st.integers(1, 40), shape=st.sampled_from([(2,), (3, 2), (1, 5)]))
def test_trajectory_evaluate_is_the_same_for_short_and_long_time_arrays(seed, m, shape):
    """Evaluating many times at once equals evaluating each time alone (both code paths of evaluate agree)."""
    rng = np.random.default_rng(seed)
    traj = Trajectory(rng.normal(size=shape), rng.normal(size=shape), float(rng.uniform(0.1, 5.0)),
                      start_time_s=float(rng.uniform(-1, 1)))
    t = rng.uniform(-2.0, 7.0, m)
    together = traj.evaluate(t)
    for k in range(m):
        alone = traj.evaluate(t[k])
        for a, b in zip(together, alone):
            assert b.shape == shape
            np.testing.assert_allclose(a[k], b, rtol=1e-14, atol=1e-15)


def test_trajectory_evaluate_of_a_scalar_time_has_the_end_point_shape():
    """A scalar time returns arrays of the start's shape, equal to the start before t0 and the goal after."""
    traj = Trajectory(np.array([[0.0, 1.0]]), np.array([[2.0, -1.0]]), 2.0)
    before = traj.evaluate(-1.0)
    after = traj.evaluate(3.0)
    assert before[0].shape == (1, 2)
    np.testing.assert_array_equal(before[0], [[0.0, 1.0]])
    np.testing.assert_allclose(after[0], [[2.0, -1.0]], atol=1e-15)
    assert not after[1].any() and not after[2].any()
