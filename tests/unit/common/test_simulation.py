"""The offline closed-loop simulation of the paper's demonstration (common/simulation.py, Sec. VI)."""

import numpy as np
import pytest

from common.errors import ValidationError
from common.robot import paper_demo, robot_from_dict
from common.simulation import plan_demo_motion, simulate


@pytest.fixture(scope="module")
def demo():
    robot = paper_demo()
    motion = plan_demo_motion(robot, seed=1)
    return robot, motion, simulate(robot, motion, seed=1)


def test_plan_demo_motion_is_deterministic_and_within_table_i_bounds(demo):
    """The planned motion depends only on the seed; starts and goals satisfy phi <= phi_max."""
    robot, motion, _ = demo
    again = plan_demo_motion(robot, seed=1)
    np.testing.assert_array_equal(again.starts, motion.starts)
    np.testing.assert_array_equal(again.goals, motion.goals)
    assert again.trajectory.duration_s == motion.trajectory.duration_s
    other = plan_demo_motion(robot, seed=2)
    assert not np.allclose(other.goals, motion.goals)
    for pts in (motion.starts, motion.goals):
        assert np.all(np.hypot(pts[:, 0], pts[:, 1]) <= robot.framework.phi_max_rad * 0.01 * (1 + 1e-12))
    assert motion.trajectory.duration_s == motion.durations_s.max()
    assert motion.starts.shape == motion.goals.shape == (4, 2)


def test_simulate_is_deterministic_for_a_seed(demo):
    """Two runs with the same robot, motion and seed produce identical arrays; another seed changes the noise."""
    robot, motion, first = demo
    second = simulate(robot, motion, seed=1)
    for name in ("time_s", "desired_position", "command", "measured_position"):
        np.testing.assert_array_equal(getattr(second, name), getattr(first, name))
    for a, b in zip(second.measured_joints + second.true_joints, first.measured_joints + first.true_joints):
        np.testing.assert_array_equal(a, b)
    third = simulate(robot, motion, seed=2)
    assert not np.array_equal(third.measured_joints[0], first.measured_joints[0])
    np.testing.assert_array_equal(third.desired_position, first.desired_position)


def test_result_shapes_and_timing(demo):
    """Arrays are (K, S, 2) or S x (K, n); the run covers the motion plus 2 s of settling at Ts = 10 ms."""
    robot, motion, res = demo
    K = res.time_s.shape[0]
    assert K == int(np.ceil((motion.trajectory.end_time_s + 2.0) / 0.01)) + 1
    np.testing.assert_allclose(np.diff(res.time_s), 0.01, rtol=1e-12)
    for name in ("desired_position", "desired_velocity", "desired_acceleration", "command", "measured_position"):
        assert getattr(res, name).shape == (K, 4, 2)
    assert [j.shape for j in res.true_joints] == [(K, 5)] * 4
    assert res.closed_loop is True


def test_closed_loop_final_error_is_below_a_tenth_of_a_millimetre(demo):
    """For the paper demo the true joints settle within 0.1 mm (mean over the last 0.5 s) of the goal joints."""
    robot, motion, res = demo
    last = res.time_s >= res.time_s[-1] - 0.5
    for i, seg in enumerate(robot.segments):
        goal_joints = seg.layout.joints_from_clarke(motion.goals[i])
        error = np.abs(res.true_joints[i][last] - goal_joints).mean()
        assert error < 1e-4
    # the measured joints are the true joints plus noise bounded by the amplitude
    noise = np.concatenate([m - t for m, t in zip(res.measured_joints, res.true_joints)])
    assert np.abs(noise).max() <= robot.plant.noise_amplitude_m
    assert np.abs(noise).max() > 0.9 * robot.plant.noise_amplitude_m


def test_true_joints_obey_the_displacement_constraint(demo):
    """Decoded commands of the symmetric demo layout keep sum_i rho_i = 0 in the plant at every sample."""
    _, _, res = demo
    for joints in res.true_joints:
        np.testing.assert_allclose(joints.sum(axis=1), 0.0, atol=1e-15)


def test_closed_loop_tracks_better_than_open_loop_during_the_motion(demo):
    """During the motion the closed loop stays far closer to the desired path than the open loop."""
    robot, motion, closed = demo
    opened = simulate(robot, motion, seed=1, closed_loop=False)
    assert opened.closed_loop is False
    np.testing.assert_array_equal(opened.command, opened.desired_position)
    moving = closed.time_s <= motion.trajectory.end_time_s

    def tracking_error(res):
        return np.abs(np.stack([res.true_joints[i] - robot.segments[i].layout.joints_from_clarke(
            res.desired_position[:, i]) for i in range(4)])[:, moving]).max()

    assert tracking_error(closed) < 0.1 * tracking_error(opened)


def test_noise_free_closed_loop_reaches_the_goal_exactly():
    """Without measurement noise the closed loop of the demo ends at the goal joints to ~1e-12 m."""
    data = paper_demo(2).to_dict()
    data["plant"]["noise_amplitude_m"] = 0.0
    robot = robot_from_dict(data)
    motion = plan_demo_motion(robot, seed=4, mode="exact")
    res = simulate(robot, motion, seed=4, settle_s=1.0)
    for i, seg in enumerate(robot.segments):
        np.testing.assert_allclose(res.true_joints[i][-1], seg.layout.joints_from_clarke(motion.goals[i]),
                                   rtol=0, atol=1e-12)


def test_plan_demo_motion_rejects_an_unknown_mode():
    """An unknown trajectory mode raises ValidationError naming mode and the value."""
    with pytest.raises(ValidationError, match="mode must be one of .*got 'fastest'"):
        plan_demo_motion(paper_demo(1), seed=0, mode="fastest")
