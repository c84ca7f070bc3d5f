"""services.goto.goals_from_args: --joints must sum to zero, or be projected on request, and said so (issue 13)."""

import numpy as np
import pytest

from common.errors import ClarkeError
from common.robot import paper_demo
from services.goto import JOINTS_TOLERANCE_M, goals_from_args

ROBOT = paper_demo()          # five joints per segment, equally spaced (eq. (1))


def _goal(joints, project=False):
    said = []
    goals = goals_from_args(ROBOT, [], [], [], [joints], project=project, say=said.append)
    return goals, said


def test_joints_of_a_clarke_goal_are_accepted_without_a_word():
    """The decoded joints of a Clarke goal give that goal back, and nothing is said."""
    rho = ROBOT.segments[1].layout.joints_from_clarke(np.array([0.004, -0.002]))
    goals, said = _goal(["1", *(repr(float(x)) for x in rho)])
    np.testing.assert_allclose(goals[1], [0.004, -0.002], atol=1e-15)
    assert said == []


def test_joints_that_do_not_sum_to_zero_are_refused_naming_the_sum():
    """0.001 0 0 0 0 sums to 0.001 m: a ClarkeError (exit 2 in the CLI) names the sum and --project; nothing is sent."""
    with pytest.raises(ClarkeError) as info:
        _goal(["0", "0.001", "0", "0", "0", "0"])
    text = str(info.value)
    assert "segment 0" in text and "sum to 0.001 m, not 0" in text and "--project" in text


def test_with_project_they_are_projected_and_said_so():
    """--project: the goal is the least-squares Clarke coordinates (eq. (5)) and one line names sum and result."""
    vals = [0.001, 0.0, 0.0, 0.0, 0.0]
    goals, said = _goal(["0", *map(str, vals)], project=True)
    np.testing.assert_allclose(goals[0], ROBOT.segments[0].layout.clarke_from_joints(np.array(vals)))
    assert len(said) == 1 and "sum to 0.001 m, not 0: projected to" in said[0]


def test_a_rounding_error_within_the_tolerance_is_no_sum():
    """Printed values rounded to well under 1 um sum to nearly zero: accepted."""
    rho = ROBOT.segments[2].layout.joints_from_clarke(np.array([0.003, 0.001]))
    rounded = [f"{x:.7f}" for x in rho]                      # 0.1 um steps
    assert abs(sum(map(float, rounded))) < JOINTS_TOLERANCE_M
    goals, _ = _goal(["2", *rounded])
    np.testing.assert_allclose(goals[2], [0.003, 0.001], atol=1e-6)


def test_zero_sum_values_out_of_reach_are_encoded_and_said():
    """Five joints, two degrees of freedom: 0.002 0.001 -0.001 -0.002 0 (docs/services.md) sum to zero but are
    not reachable exactly: accepted as the nearest reachable values, with a line saying so."""
    goals, said = _goal(["3", "0.002", "0.001", "-0.001", "-0.002", "0"])
    assert 3 in goals and len(said) == 1 and "not reachable exactly" in said[0]
