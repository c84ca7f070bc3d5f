"""The trajectory service's use of the replan API (services.trajectory.SegmentMotion): OK runs, INFEASIBLE waits, INVALID is refused."""

import numpy as np
import pytest

from common.errors import SchemaError
from common.replan import PolyTrajectory, ReplanResult, replan_coefficients
from common.robot import paper_demo
from common.trajectory_components import build_trajectories
from services.trajectory import SegmentMotion

ROBOT = paper_demo()
SEGMENT = ROBOT.segments[0]


def _motion() -> SegmentMotion:
    return SegmentMotion(SEGMENT, ROBOT, 0, build_trajectories(ROBOT, [0], override="exact")[0])


def test_no_state_yet_raises_no_state():
    """Before any measured position the goal is refused with SchemaError no_state (unchanged)."""
    with pytest.raises(SchemaError, match="no_state"):
        _motion().start(np.array([0.001, 0.0]), 0.0, 0.0)


def test_a_goal_from_rest_starts_a_motion():
    """From the held position the replan is OK: the motion runs for the returned duration."""
    m = _motion()
    m.hold = np.zeros(2)
    result, duration, detail = m.start(np.array([0.001, 0.0]), 1.0, 0.0)
    assert result is ReplanResult.OK and detail == "" and duration > 0
    assert m.motion is not None and m.hold is None and m.motion.duration_s == duration


def _running_with_no_feasible_replan(m: SegmentMotion, t0: float) -> PolyTrajectory:
    """A running motion whose state at t0 (acceleration near a_max, jerk pushing out) admits no replan."""
    fw = ROBOT.framework
    a0 = np.array([0.99 * fw.a_max_m_s2 / np.abs(SEGMENT.layout.decoder[:, 0]).max(), 0.0])
    j0 = np.array([50 * fw.a_max_m_s2, 0.0])
    T = 1.0
    goal = np.array([0.0005, 0.0])
    traj = PolyTrajectory(t0, T, replan_coefficients(np.zeros(2), np.zeros(2), a0, j0, goal, T), goal)
    m.motion = traj
    return traj


def test_an_infeasible_replan_keeps_the_running_motion():
    """INFEASIBLE: no trajectory, the detail says why, the running motion is untouched (the service retries)."""
    m = _motion()
    running = _running_with_no_feasible_replan(m, 0.0)
    result, duration, detail = m.start(np.array([0.01, 0.0]), 0.0, 0.0)
    assert result is ReplanResult.INFEASIBLE and duration is None
    assert detail.startswith(f"segment {SEGMENT.index}: no feasible duration")
    assert m.motion is running


def test_an_invalid_goal_is_refused_and_keeps_the_state():
    """INVALID (a non-finite goal, or a negative least duration): no trajectory, the hold is kept; retrying cannot help."""
    m = _motion()
    m.hold = np.array([0.001, 0.0])
    result, duration, detail = m.start(np.array([np.nan, 0.0]), 0.0, 0.0)
    assert result is ReplanResult.INVALID and duration is None and "goal must be finite" in detail
    result, _, detail = m.start(np.array([0.002, 0.0]), 0.0, -1.0)
    assert result is ReplanResult.INVALID and "min_duration_s" in detail
    assert m.motion is None and m.hold.tolist() == [0.001, 0.0]
