"""Exchangeable trajectory generators (common/trajectory_components.py) and their host, the goal schedule."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from common.errors import ComponentError, ConfigError
from common.goal_schedule import GoalSchedule, SegmentMotion
from common.replan import ReplanInput, ReplanResult, replan
from common.robot import paper_demo, robot_from_dict
from common.trajectory_components import (ExactTrajectory, PaperTrajectory, TrajectoryPlan, TrajectoryRequest,
                                          build_trajectories, plan_duration, plan_motion, state_of)

ROBOT = paper_demo()
P = 10_000_000
ZERO = (0.0, 0.0)


def _robot(framework=None, segments=None):
    data = copy.deepcopy(ROBOT.to_dict())
    data["framework"].update(framework or {})
    for i, table in (segments or {}).items():
        data["segments"][i].update(table)
    return robot_from_dict(data)


def test_the_default_is_the_robot_files_mode_and_a_segment_may_name_its_own():
    robot = _robot({"trajectory_mode": "exact"}, {2: {"trajectory": {"component": "paper"}}})
    built = build_trajectories(robot)
    assert [h.name for h in built.values()] == ["exact", "exact", "paper", "exact"]
    assert isinstance(built[0].component, ExactTrajectory) and isinstance(built[2].component, PaperTrajectory)
    assert [h.name for h in build_trajectories(robot, override="paper").values()] == ["paper"] * 4
    wide = _robot({"trajectory": {"component": "component_helpers:LineTrajectory", "speed_m_s": 0.002}})
    assert [h.component.speed for h in build_trajectories(wide).values()] == [0.002] * 4


@pytest.mark.parametrize("mode", ["paper", "exact"])
def test_the_builtins_are_the_replan_of_their_mode_bit_for_bit(mode):
    """From rest and from a moving state: plan() is replan() with the mode, duration() its duration."""
    hosted = build_trajectories(ROBOT, [1], override=mode)[1]
    layout, fw = ROBOT.segments[1].layout, ROBOT.framework
    for p, v in (((0.001, -0.002), ZERO), ((0.001, -0.002), (0.001, 0.0005))):
        request = TrajectoryRequest(p, v, ZERO, ZERO, (-0.003, 0.004), 1.5, 0.2)
        result, motion, detail = plan_motion(hosted, request)
        ref = replan(ReplanInput(p, v, ZERO, ZERO, (-0.003, 0.004), layout, fw.v_max_m_s, fw.a_max_m_s2, 1.5, 0.2,
                                 mode))[1]
        assert result is ReplanResult.OK and detail == ""
        assert motion.duration_s == ref.duration_s and np.array_equal(motion.coefficients, ref.coefficients)
        assert plan_duration(hosted, request) == (ReplanResult.OK, ref.duration_s, "")
        for t in np.linspace(1.4, 1.5 + ref.duration_s + 0.1, 17):
            assert state_of(hosted, motion, float(t)) == ref.state_at(float(t))


def test_a_generator_without_duration_is_asked_plan():
    robot = _robot({"trajectory": {"component": "component_helpers:LineTrajectory"}})
    hosted = build_trajectories(robot, [0])[0]
    result, duration, _ = plan_duration(hosted, TrajectoryRequest((0.0, 0.0), ZERO, ZERO, ZERO, (0.003, 0.004), 2.0))
    assert result is ReplanResult.OK and duration == pytest.approx(0.005 / 0.001)


@pytest.mark.parametrize("answer,kind", [
    (RuntimeError("boom"), "raised"),
    ("not a plan", "shape"),
    (("ok", None, ""), "shape"),
    ((ReplanResult.OK, object(), ""), "shape"),
    ((ReplanResult.OK, type("M", (), {"state_at": lambda self, t: None, "end_time_s": math.nan})(), ""), "non_finite"),
])
def test_a_bad_answer_of_plan_is_a_component_error_naming_segment_and_generator(answer, kind):
    class Bad:
        def __init__(self, context):
            pass

        def plan(self, request):
            if isinstance(answer, Exception):
                raise answer
            return answer

    import sys
    mod = type(sys)("bad_traj")
    mod.Bad = Bad
    sys.modules["bad_traj"] = mod
    try:
        hosted = build_trajectories(ROBOT, [3], override="bad_traj:Bad")[3]
        with pytest.raises(ComponentError) as err:
            plan_motion(hosted, TrajectoryRequest(ZERO, ZERO, ZERO, ZERO, (0.001, 0.0)))
        assert err.value.kind == kind and "segment 3: trajectory generator 'bad_traj:Bad'" in str(err.value)
    finally:
        del sys.modules["bad_traj"]


def test_refusals_pass_through_and_a_bad_state_is_named():
    hosted = build_trajectories(ROBOT, [0])[0]
    plan = plan_motion(hosted, TrajectoryRequest(ZERO, ZERO, ZERO, ZERO, (math.nan, 0.0)))
    assert plan == TrajectoryPlan(ReplanResult.INVALID, None, plan.detail) and "finite" in plan.detail
    for state, kind in (((ZERO, ZERO, ZERO), "shape"), (((math.inf, 0.0), ZERO, ZERO, ZERO), "non_finite"),
                        ((("a", 0.0), ZERO, ZERO, ZERO), "shape")):
        motion = type("M", (), {"state_at": lambda self, t, s=state: s, "end_time_s": 1.0})()
        with pytest.raises(ComponentError) as err:
            state_of(hosted, motion, 0.5)
        assert err.value.kind == kind


def test_bad_names_and_parameters_are_one_line_config_errors():
    for table, fragment in (({"component": "nope"}, "trajectory generator 'nope' is not installed"),
                            ({"component": "component_helpers:Raiser"}, "lacks plan()"),
                            ({"component": "exact", "speed": 1}, "unknown parameter(s) speed"),
                            ({"component": "component_helpers:LineTrajectory", "speed_m_s": "fast"},
                             "speed_m_s must be float")):
        with pytest.raises(ConfigError) as err:
            build_trajectories(_robot({"trajectory": table}))
        assert fragment in str(err.value) and "\n" not in str(err.value), str(err.value)


def _schedule(generator: str):
    robot = _robot({"trajectory": {"component": generator}})
    motion = SegmentMotion(robot.segments[0], robot, 0)
    goals = GoalSchedule({0: motion}, P)
    goals.seed(0, (0.001, 0.0))
    return goals


def test_the_schedule_runs_a_lab_generator_and_times_its_plans():
    goals = _schedule("component_helpers:LineTrajectory")
    goals.submit(0, {"goal": np.array([0.003, 0.0]), "seq": 4})
    tick = goals.tick(P)
    assert tick.events == ["goals_started"] and tick.plan_times[0][0] == "component_helpers:LineTrajectory"
    halfway = goals.tick(P + 1_000_000_000).desired[0]           # 1 s at 1 mm/s from 1 mm
    assert halfway[0] == pytest.approx((0.002, 0.0)) and halfway[1] == pytest.approx((0.001, 0.0))
    assert goals.tick(10 * 10**9).desired[0][0].tolist() == [0.003, 0.0]


def test_a_generator_that_fails_is_contained_by_the_schedule():
    """plan raising: the goal is refused; state_at failing mid-motion: the last good position is held at rest."""
    goals = _schedule("component_helpers:FlakyTrajectory")
    goals.submit(0, {"goal": np.array([-0.003, 0.0]), "seq": 1})     # negative goal: plan raises
    tick = goals.tick(P)
    assert tick.events == ["component_error", "component_error:raised"] and 0 in goals.failed
    assert "goal refused" in tick.log[0][1] and "segment 0: trajectory generator" in tick.log[0][1]
    goals.submit(0, {"goal": np.array([0.003, 0.0]), "seq": 2})      # state_at returns NaN after 0.5 s
    tick = goals.tick(2 * P)
    assert "goals_started" in tick.events and goals.failed == {}
    good = goals.tick(2 * P + 400_000_000).desired[0][0]
    tick = goals.tick(2 * P + 600_000_000)
    assert tick.events == ["component_error", "component_error:non_finite"]
    assert tick.desired[0][0].tolist() == list(good) and tick.desired[0][1].tolist() == [0.0, 0.0]
    assert goals.moving() == [] and goals.failed == {0: "component_helpers:FlakyTrajectory"}
