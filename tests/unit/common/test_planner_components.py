"""Exchangeable planners (common/planner_components.py): the built-ins, the checks of a planner's answer."""

from __future__ import annotations

import copy
import math
import sys

import numpy as np
import pytest

from common.errors import ComponentError, ConfigError
from common.planner_components import (Path, PlanRequest, Refusal, build_planner, plan_path)
from common.robot import paper_demo, robot_from_dict
from common.sampler import sample_clarke

ROBOT = paper_demo()
HERE = {s: (0.0, 0.0) for s in range(4)}


def _robot(planner=None):
    data = copy.deepcopy(ROBOT.to_dict())
    if planner is not None:
        data["framework"]["planner"] = planner
    return robot_from_dict(data)


def test_goto_returns_the_goals_as_one_waypoint_and_refuses_what_it_cannot_reach():
    hosted = build_planner(ROBOT)
    assert hosted.name == "goto"
    path = plan_path(hosted, PlanRequest({1: (0.002, -0.001)}, HERE))
    assert len(path.waypoints) == 1 and path.waypoints[0][1].tolist() == [0.002, -0.001]
    far = plan_path(hosted, PlanRequest({2: (0.05, 0.0)}, HERE))
    assert isinstance(far, Refusal) and far.reason == "unreachable" and "beyond phi_max" in far.detail
    assert plan_path(hosted, PlanRequest(None, HERE)).reason == "invalid"
    served = build_planner(ROBOT, segments=[0, 1])
    assert plan_path(served, PlanRequest({3: (0.001, 0.0)}, HERE)).reason == "invalid"


def test_the_sampler_draws_what_the_sampler_loop_drew_before_components():
    """planner_seed 5: the goals of three requests without goals are the Sec. III samples of that seed, in order."""
    hosted = build_planner(ROBOT, seed=5, sampling=True)
    assert hosted.name == "sampler"
    rng = np.random.default_rng(5)
    fw = ROBOT.framework
    for _ in range(3):
        want = {s: sample_clarke(rng, (), phi_max=fw.phi_max_rad, theta_max=fw.theta_max_rad,
                                 distance_m=ROBOT.segments[s].reference_distance_m) for s in range(4)}
        got = plan_path(hosted, PlanRequest(None, HERE)).waypoints[0]
        assert {s: v.tolist() for s, v in got.items()} == {s: v.tolist() for s, v in want.items()}
    given = plan_path(hosted, PlanRequest({0: (0.001, 0.0)}, HERE))
    assert given.waypoints[0][0].tolist() == [0.001, 0.0]


class _Answers:
    """A planner that returns what the test put in ``answer`` (or raises it)."""

    answer = None

    def __init__(self, context, margin_m: float = 0.001):
        self.context = context

    def plan(self, request):
        if isinstance(_Answers.answer, Exception):
            raise _Answers.answer
        return _Answers.answer


@pytest.fixture
def answers():
    mod = type(sys)("answers_mod")
    mod.Answers = _Answers
    sys.modules["answers_mod"] = mod
    yield build_planner(_robot({"component": "answers_mod:Answers", "margin_m": 0.002}))
    del sys.modules["answers_mod"]


def test_a_lab_planners_path_of_several_waypoints_is_checked_and_kept(answers):
    _Answers.answer = Path([{0: (0.001, 0.0), 1: [0.0, 0.001]}, {0: (0.002, 0.0), 1: (0.0, 0.002)}], clearance_m=0.004)
    path = plan_path(answers, PlanRequest({0: (0.002, 0.0), 1: (0.0, 0.002)}, HERE))
    assert [sorted(wp) for wp in path.waypoints] == [[0, 1], [0, 1]] and path.clearance_m == 0.004
    assert path.waypoints[0][1].tolist() == [0.0, 0.001]
    _Answers.answer = Refusal("in_collision", "goal inside obstacle 0\n(by 3 mm)")
    assert plan_path(answers, PlanRequest({0: (0.0, 0.0)}, HERE)) == Refusal("in_collision",
                                                                              "goal inside obstacle 0 (by 3 mm)")


@pytest.mark.parametrize("answer,kind,fragment", [
    (RuntimeError("no"), "raised", "plan raised RuntimeError: no"),
    ({0: (0.0, 0.0)}, "shape", "not a Path"),
    (Path([]), "shape", "not a Path"),
    (Refusal("busy"), "shape", "reason 'busy'"),
    (Path([{0: (0.0, 0.0)}, {1: (0.0, 0.0)}]), "shape", "waypoint 1 names segments"),
    (Path([{7: (0.0, 0.0)}]), "shape", "waypoint 0 names segments"),
    (Path([{0: (0.0, "x")}]), "shape", "is not (re, im)"),
    (Path([{0: (math.nan, 0.0)}]), "non_finite", "waypoint 0: segment 0"),
    (Path([{0: (0.0, 0.0)}], clearance_m=math.inf), "shape", "clearance_m"),
])
def test_a_malformed_answer_is_a_component_error_naming_the_planner(answers, answer, kind, fragment):
    _Answers.answer = answer
    with pytest.raises(ComponentError) as err:
        plan_path(answers, PlanRequest({0: (0.0, 0.0)}, HERE))
    assert err.value.kind == kind and fragment in str(err.value) and "planner 'answers_mod:Answers'" in str(err.value)


def test_bad_planner_names_and_parameters_are_one_line_config_errors():
    for table, fragment in (({"component": "astar"}, "planner 'astar' is not installed (installed: goto, "),
                            ({"component": "goto", "radius": 1}, "planner 'goto': unknown parameter(s) radius"),
                            ({"component": "sampler", "seed": 1.5}, "seed must be int | None")):
        with pytest.raises(ConfigError) as err:
            build_planner(_robot(table))
        assert fragment in str(err.value), str(err.value)
    assert build_planner(_robot({"component": "sampler", "seed": 3}), override="goto").name == "goto"
