"""A planner's path as one motion offline (common/path_motion.py), through plan_demo_motion and simulate."""

from __future__ import annotations

import numpy as np

from common.path_motion import plan_path_motion
from common.robot import paper_demo
from common.simulation import plan_demo_motion, sample_demo_goals, simulate
from common.trajectory import plan_synchronized
from common.trajectory_components import build_trajectories

ROBOT = paper_demo()
FW = ROBOT.framework


def test_one_leg_of_the_builtins_is_eq18_bit_for_bit_before_its_end():
    for seed in (0, 3):
        for mode in ("paper", "exact"):
            starts, goals = sample_demo_goals(ROBOT, seed)
            gens = build_trajectories(ROBOT, override=mode)
            path, own = plan_path_motion(starts, [{s: goals[s] for s in range(4)}], [gens[s] for s in range(4)])
            batch, durations = plan_synchronized(starts, goals, ROBOT.layouts, FW.v_max_m_s, FW.a_max_m_s2, mode)
            assert path.duration_s == batch.duration_s and np.array_equal(own, durations)
            t = np.arange(0.0, batch.end_time_s + 1.0, 0.01)
            before = t < batch.end_time_s
            for a, b in zip(path.evaluate(t), batch.evaluate(t)):
                assert np.array_equal(a[before], b[before])
                np.testing.assert_allclose(a[~before], b[~before], rtol=0, atol=1e-17)


def test_a_lab_planners_via_point_is_passed_at_rest_offline_and_the_run_reaches_the_goal():
    motion = plan_demo_motion(ROBOT, 1, planner="component_helpers:ViaPlanner")
    legs = motion.trajectory.legs
    assert motion.planner == "component_helpers:ViaPlanner" and len(legs) == 2
    starts, goals = sample_demo_goals(ROBOT, 1)
    via = (starts + goals) / 2 + np.array([0.0, 0.002])
    assert legs[1].start_time_s == legs[0].end_time_s
    pos, vel, acc, _ = motion.trajectory.evaluate(np.array([legs[0].end_time_s, motion.trajectory.end_time_s + 1]))
    np.testing.assert_allclose(pos[0], via, rtol=0, atol=1e-15)
    assert np.abs(vel[0]).max() < 1e-15 and np.abs(acc[0]).max() < 1e-12
    np.testing.assert_allclose(pos[1], goals, rtol=0, atol=1e-15)
    # Each leg is synchronized and within the joint limits (eq. (17)): every segment's joint speeds.
    t = np.arange(0.0, motion.trajectory.end_time_s, 0.005)
    _, vel, _, _ = motion.trajectory.evaluate(t)
    for s, seg in enumerate(ROBOT.segments):
        assert np.abs(seg.layout.joints_from_clarke(vel[:, s])).max() <= FW.v_max_m_s * (1 + 1e-9)
    result = simulate(ROBOT, motion, 1, settle_s=1.0)
    final = np.abs(result.measured_position[-50:].mean(axis=0) - goals).max()
    assert final < 1e-4, final
