"""The trajectory service's goal state machine (common.goal_schedule.GoalSchedule), with explicit times."""

import numpy as np

from common.goal_schedule import GoalSchedule, SegmentMotion
from common.replan import PolyTrajectory, replan_coefficients
from common.robot import paper_demo
from common.trajectory_components import build_trajectories

ROBOT = paper_demo()
SEGMENT = ROBOT.segments[0]
P = 10_000_000                    # the period [ns]: 10 ms


def _schedule(retry_s: float = 0.05, hold=(0.0, 0.0)) -> GoalSchedule:
    exact = build_trajectories(ROBOT, [0], override="exact")[0]
    goals = GoalSchedule({0: SegmentMotion(SEGMENT, ROBOT, 0, exact)}, P, retry_s)
    if hold is not None:
        goals.seed(0, hold)
    return goals


def test_before_any_goal_the_seeded_position_is_held_and_a_second_seed_is_ignored():
    goals = _schedule(hold=(0.001, 0.0))
    goals.seed(0, (0.005, 0.0))
    tick = goals.tick(0)
    assert tick.events == [] and tick.desired[0][0].tolist() == [0.001, 0.0]
    assert tick.desired[0][1].tolist() == [0.0, 0.0] and goals.moving() == []


def test_without_a_state_nothing_is_published():
    assert _schedule(hold=None).tick(0).desired == {}


def test_a_goal_starts_at_the_first_tick_at_or_after_its_start_stamp():
    goals = _schedule()
    goals.submit(0, {"goal": np.array([0.001, 0.0]), "start_stamp": P + P // 2})
    assert goals.tick(0).events == [] and goals.tick(P).events == []
    tick = goals.tick(2 * P)
    assert tick.events == ["goals_started"] and goals.moving() == [0]
    assert goals.motions[0].motion.start_time_s == goals.motions[0].t(2 * P)
    assert tick.log[0][0] == "info" and "motion to [0.001, 0.0]" in tick.log[0][1]


def test_a_goal_exactly_on_a_tick_starts_there():
    goals = _schedule()
    goals.submit(0, {"goal": np.array([0.001, 0.0]), "start_stamp": 3 * P})
    assert goals.tick(2 * P).events == []
    assert goals.tick(3 * P).events == ["goals_started"]


def test_a_goal_starting_more_than_one_period_after_its_stamp_counts_started_late():
    goals = _schedule()
    goals.submit(0, {"goal": np.array([0.001, 0.0]), "start_stamp": 0})
    assert goals.tick(P).events == ["goals_started"]                       # one period: in time
    goals.submit(0, {"goal": np.array([0.0, 0.0]), "start_stamp": 2 * P})
    assert goals.tick(4 * P).events == ["goal_started_late", "goals_started"]


def test_a_goal_longer_than_its_duration_counts_longer_than_planned():
    goals = _schedule()
    goals.submit(0, {"goal": np.array([0.01, 0.0]), "duration": 1e-3})
    tick = goals.tick(0)
    assert tick.events == ["longer_than_planned", "goals_started"]
    goals.submit(0, {"goal": np.array([0.0, 0.0]), "duration": 30.0})
    assert goals.tick(P).events == ["goals_started"]
    assert goals.motions[0].motion.duration_s >= 30.0


def test_the_newest_waiting_goal_wins():
    goals = _schedule()
    goals.submit(0, {"goal": np.array([0.001, 0.0])})
    goals.submit(0, {"goal": np.array([0.002, 0.0])})
    assert goals.tick(0).events == ["goals_started"]
    assert goals.motions[0].motion.goal.tolist() == [0.002, 0.0]


def test_a_replan_mid_motion_is_continuous_in_position_and_velocity():
    goals = _schedule(retry_s=P * 1e-9)
    goals.submit(0, {"goal": np.array([0.01, 0.0])})
    goals.tick(0)
    old = goals.motions[0].motion
    k = max(2, int(old.duration_s * 1e9 / P) // 3)
    before = goals.tick(k * P).desired[0]
    assert np.abs(before[1]).max() > 0                                     # really moving
    goals.submit(0, {"goal": np.array([-0.005, 0.004])})
    for k in range(k + 1, k + 200):                                        # retried while INFEASIBLE
        expected = old.state_at(goals.motions[0].t(k * P))
        tick = goals.tick(k * P)
        if "goals_started" in tick.events:
            break
    else:
        raise AssertionError("the replan never started")
    assert goals.motions[0].motion is not old
    np.testing.assert_allclose(tick.desired[0][0], expected[0], atol=1e-12)
    np.testing.assert_allclose(tick.desired[0][1], expected[1], atol=1e-12)
    np.testing.assert_allclose(tick.desired[0][2], expected[2], atol=1e-9)
    step = np.asarray(goals.tick((k + 1) * P).desired[0][0]) - np.asarray(tick.desired[0][0])
    assert np.abs(step).max() <= np.abs(np.asarray(tick.desired[0][1])).max() * 2 * P * 1e-9 + 1e-9


def _running_with_no_feasible_replan(goals: GoalSchedule) -> PolyTrajectory:
    """A running motion whose state at t = 0 (acceleration near a_max, jerk pushing out) admits no replan."""
    fw = ROBOT.framework
    a0 = np.array([0.99 * fw.a_max_m_s2 / np.abs(SEGMENT.layout.decoder[:, 0]).max(), 0.0])
    j0 = np.array([50 * fw.a_max_m_s2, 0.0])
    goal = np.array([0.0005, 0.0])
    traj = PolyTrajectory(0.0, 1.0, replan_coefficients(np.zeros(2), np.zeros(2), a0, j0, goal, 1.0), goal)
    goals.motions[0].motion = traj
    return traj


def test_an_infeasible_replan_is_retried_at_the_next_tick_and_deferred_once():
    goals = _schedule(retry_s=P * 1e-9)
    running = _running_with_no_feasible_replan(goals)
    goals.submit(0, {"goal": np.array([0.01, 0.0])})
    tick = goals.tick(0)
    assert tick.events == ["replan_infeasible", "replan_deferred"]
    assert goals.motions[0].motion is running and 0 in goals.waiting
    assert tick.log[0][0] == "info" and "replan deferred" in tick.log[0][1]
    assert goals.tick(P).events == ["replan_infeasible"]                   # retried, not deferred again


def test_an_infeasible_replan_waits_retry_s_before_the_next_attempt():
    goals = _schedule(retry_s=0.05)
    _running_with_no_feasible_replan(goals)
    goals.submit(0, {"goal": np.array([0.01, 0.0])})
    assert goals.tick(0).events == ["replan_infeasible", "replan_deferred"]
    assert all(goals.tick(k * P).events == [] for k in range(1, 5))
    assert goals.tick(5 * P).events[:1] == ["replan_infeasible"]


def test_an_invalid_goal_is_refused_once_and_the_hold_is_kept():
    goals = _schedule(hold=(0.001, 0.0))
    goals.submit(0, {"goal": np.array([np.nan, 0.0])})
    tick = goals.tick(0)
    assert tick.events == ["goal_refused_invalid"] and tick.log[0][0] == "warning"
    assert goals.waiting == {} and goals.tick(P).events == []
    assert goals.tick(2 * P).desired[0][0].tolist() == [0.001, 0.0]


def test_a_goal_without_a_state_is_refused_no_state_once():
    goals = _schedule(hold=None)
    goals.submit(0, {"goal": np.array([0.001, 0.0])})
    tick = goals.tick(0)
    assert tick.events == ["goal_refused_no_state"] and "no measured position" in tick.log[0][1]
    assert goals.waiting == {} and goals.tick(P).events == [] and goals.tick(P).desired == {}


def test_the_motion_names_the_goal_it_follows_from_its_start_until_the_next_goal_starts():
    """goal_seq (issue 21): None while the seeded position is held; the started goal's seq during the
    motion and in the hold at its end; a waiting goal does not change it before it starts."""
    goals = _schedule()
    goals.tick(0)
    assert goals.motions[0].goal_seq is None
    goals.submit(0, {"goal": np.array([0.001, 0.0]), "seq": 7})
    goals.tick(P)
    assert goals.motions[0].goal_seq == 7
    goals.tick(1000 * P)                                   # long after the motion: holding its goal
    assert goals.motions[0].motion is None and goals.motions[0].goal_seq == 7
    goals.submit(0, {"goal": np.array([0.0, 0.0]), "seq": 8, "start_stamp": 1002 * P})
    goals.tick(1001 * P)
    assert goals.motions[0].goal_seq == 7                  # waiting, not started
    goals.tick(1002 * P)
    assert goals.motions[0].goal_seq == 8
