"""lab_components' obstacle-avoiding planner (examples/lab_components, issue 21 section 6) and examples/robots/obstacle.toml.

The package is not part of the project: it is imported here from its folder on sys.path, as a
lab's checkout would be, never by the project's code. Every leg of a returned path is checked
here independently of the planner: on a uniform grid of the straight line in Clarke coordinates
at which no backbone point moves more than 0.5 mm, the backbone sampled at 0.5 mm.
"""

from __future__ import annotations

import dataclasses
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from common.errors import ConfigError
from common.obstacles import clearances, displacement_bound_m
from common.planner_components import Path as PlannerPath
from common.planner_components import PlannerContext, PlanRequest, Refusal, build_planner, plan_path
from common.robot import Obstacle, load_robot
from common.simulation import plan_demo_motion

ROOT = Path(__file__).resolve().parents[2]
LAB = ROOT / "examples" / "lab_components"
ROBOT_FILE = ROOT / "examples" / "robots" / "obstacle.toml"
COMPONENT = "lab_components.obstacle_planner:ObstaclePlanner"


pytestmark = pytest.mark.usefixtures("lab_on_path")     # examples/lab_components importable (tests/conftest.py)


@pytest.fixture(scope="module")
def shipped():
    return load_robot(ROBOT_FILE)


@pytest.fixture(scope="module")
def motion(shipped):
    """The demo's seed-0 start and goal, (4, 2) each [m]."""
    m = plan_demo_motion(shipped, 0)
    return m.starts, m.goals


def _planner(robot, segments=(0, 1, 2, 3), **params):
    from lab_components.obstacle_planner import ObstaclePlanner

    return ObstaclePlanner(PlannerContext(robot, tuple(segments), robot.framework.sample_time_s), **params)


def _request(starts, goals, segments=(0, 1, 2, 3)):
    return PlanRequest({s: tuple(float(x) for x in goals[s]) for s in segments},
                       {s: tuple(float(x) for x in starts[s]) for s in range(len(starts))})


def _nodes(starts, path, segments=(0, 1, 2, 3)):
    """The whole chain's configurations (4, 2) [m]: the start, then each waypoint."""
    out = [np.asarray(starts, dtype=float)]
    for wp in path.waypoints:
        q = out[-1].copy()
        for s in segments:
            q[s] = wp[s]
        out.append(q)
    return out


def _dense_leg_clearance(robot, qa, qb, step_m=0.0005) -> np.ndarray:
    """Per obstacle, the smallest clearance [m] along qa -> qb on a uniform sigma grid at which no backbone point
    moves more than step_m (the bound of common.obstacles), at least 201 values; the backbone sampled at step_m."""
    n = max(201, int(np.ceil(displacement_bound_m(robot, qa, qb) / step_m)) + 1)
    sigma = np.linspace(0.0, 1.0, n)
    return clearances(robot, qa[None] + sigma[:, None, None] * (qb - qa)[None], step_m).min(axis=0)


def test_nothing_in_the_way_gives_the_goal_as_the_one_waypoint(shipped, motion):
    """Without obstacles the path is Path([goals]) (no clearance to state); with a sphere far off, the same with
    the straight leg's clearance."""
    starts, goals = motion
    free = dataclasses.replace(shipped, obstacles=())
    path = _planner(free).plan(_request(starts, goals))
    assert isinstance(path, PlannerPath) and path.clearance_m is None
    assert path.waypoints == [{s: tuple(goals[s]) for s in range(4)}]
    far = dataclasses.replace(shipped, obstacles=(Obstacle((0.0, 0.0, -0.5), 0.05),))
    path = _planner(far).plan(_request(starts, goals))
    assert len(path.waypoints) == 1
    np.testing.assert_allclose([path.waypoints[0][s] for s in range(4)], goals, rtol=0, atol=0)
    dense = _dense_leg_clearance(far, starts, goals).min()
    assert dense <= path.clearance_m <= dense + 0.0005


@pytest.mark.parametrize("clearance_m", [0.003, 0.005])
def test_an_obstacle_on_the_straight_line_gives_a_detour_of_free_legs(shipped, motion, clearance_m):
    """The shipped file's obstacles, the planner's default clearance_m (3 mm) and the file's (5 mm): more than
    one waypoint, the last the goal, every leg keeping clearance_m when checked densely; the stated clearance is
    what the dense check finds, to half a step."""
    starts, goals = motion
    planner = _planner(shipped, clearance_m=clearance_m)
    path = planner.plan(_request(starts, goals))
    assert isinstance(path, PlannerPath), path
    assert len(path.waypoints) > 1
    np.testing.assert_allclose([path.waypoints[-1][s] for s in range(4)], goals, rtol=0, atol=0)
    nodes = _nodes(starts, path)
    worst = min(_dense_leg_clearance(shipped, a, b).min() for a, b in zip(nodes, nodes[1:]))
    assert worst >= planner.clearance_m
    assert abs(worst - path.clearance_m) <= planner.step_m / 2


def test_the_shipped_file_blocks_the_straight_line_and_frees_start_and_goal(shipped, motion):
    """examples/robots/obstacle.toml: the straight leg enters an obstacle (clearance < 0), start and goal keep >= 5 mm,
    the planner is lab_components' and plans the detour in well under the 2 s planner budget."""
    starts, goals = motion
    assert len(shipped.obstacles) in (1, 2)
    assert shipped.planner["component"] == COMPONENT
    along = _dense_leg_clearance(shipped, starts, goals)
    assert along.min() < 0.0
    for q in (starts, goals):
        assert clearances(shipped, q).min() >= 0.005
    hosted = build_planner(shipped)
    t0 = time.perf_counter()
    path = plan_path(hosted, _request(starts, goals))
    took = time.perf_counter() - t0
    assert hosted.component.clearance_m == 0.005
    assert isinstance(path, PlannerPath) and len(path.waypoints) > 1 and path.clearance_m >= 0.005
    assert took < 1.0


def test_a_goal_in_collision_is_refused_naming_the_obstacle_and_by_how_much(shipped, motion):
    """A goal whose backbone passes within clearance_m of obstacle 0 (here: through it) is in_collision; so is a start."""
    starts, goals = motion
    sigma = np.linspace(0.0, 1.0, 401)
    line = starts[None] + sigma[:, None, None] * (goals - starts)[None]
    inside = line[int(np.argmin(clearances(shipped, line)[:, 0]))]
    answer = _planner(shipped).plan(_request(starts, inside))
    assert isinstance(answer, Refusal) and answer.reason == "in_collision"
    assert "goal" in answer.detail and "obstacle 0" in answer.detail and "mm short" in answer.detail
    answer = _planner(shipped).plan(_request(inside, goals))
    assert answer.reason == "in_collision" and "start" in answer.detail
    # just outside the sphere but within the margin: refused too
    near = dataclasses.replace(shipped, obstacles=(Obstacle((0.0, 0.0, 0.282), 0.001),))
    answer = _planner(near, clearance_m=0.003).plan(_request(starts, np.zeros((4, 2))))
    assert answer.reason == "in_collision" and "clearance 1.00 mm" in answer.detail


def test_a_goal_beyond_phi_max_is_unreachable(shipped, motion):
    """|rho| / d > phi_max (eq. (9)) for one segment: unreachable, naming the segment."""
    starts, goals = motion
    far = goals.copy()
    far[2] = (0.0, 1.01 * shipped.framework.phi_max_rad * 0.01)
    answer = _planner(shipped).plan(_request(starts, far))
    assert isinstance(answer, Refusal) and answer.reason == "unreachable" and "segment 2" in answer.detail


def _ring(robot):
    """16 overlapping spheres (r = 20 mm) on a circle of 60 mm around the straight robot at z = 150 mm."""
    a = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
    return dataclasses.replace(robot, obstacles=tuple(Obstacle((0.06 * np.cos(t), 0.06 * np.sin(t), 0.15), 0.02)
                                                      for t in a))


def test_no_path_within_max_iterations_is_unreachable(shipped):
    """The straight robot threaded through a ring; the goal bends segment 0 below it (segments 1-3 straight): with
    only segment 0 served the free set has two components, so no path exists: unreachable after max_iterations."""
    ring = _ring(shipped)
    starts, goal = np.zeros((4, 2)), np.zeros((4, 2))
    goal[0] = (0.018, 0.0)
    assert clearances(ring, starts).min() > 0.003 and clearances(ring, goal).min() > 0.003
    answer = _planner(ring, segments=(0,), max_iterations=50).plan(_request(starts, goal, segments=(0,)))
    assert isinstance(answer, Refusal) and answer.reason == "unreachable" and "50 iterations" in answer.detail


def test_the_same_seed_gives_the_same_path_and_each_request_starts_afresh(shipped, motion):
    """Two planners of one seed, and one planner asked twice, return identical waypoints; the seeds differ."""
    starts, goals = motion
    request = _request(starts, goals)
    a = _planner(shipped, seed=3)
    first, again, other = a.plan(request), a.plan(request), _planner(shipped, seed=3).plan(request)
    assert first == again == other
    paths = [_planner(shipped, seed=s).plan(request) for s in range(4)]
    assert len({tuple(tuple(sorted(wp.items())) for wp in p.waypoints) for p in paths}) > 1


def test_segments_not_served_stay_where_they_are(shipped, motion):
    """Serving segments 2 and 3 only: the waypoints name them alone; segments 0 and 1 are the request's positions,
    and the legs are free with them there."""
    starts, goals = motion
    served = (2, 3)
    request = _request(starts, goals, served)
    planner = _planner(shipped, segments=served)
    path = planner.plan(request)
    assert isinstance(path, PlannerPath)
    assert all(set(wp) == set(served) for wp in path.waypoints)
    nodes = _nodes(starts, path, served)
    for a, b in zip(nodes, nodes[1:]):
        assert _dense_leg_clearance(shipped, a, b).min() >= planner.clearance_m
        np.testing.assert_array_equal(a[:2], starts[:2])


def test_malformed_requests_are_invalid(shipped, motion):
    """No goals, a goal of a segment not served, a missing or non-finite position: invalid, naming the problem."""
    starts, goals = motion
    planner = _planner(shipped, segments=(2, 3))
    assert planner.plan(PlanRequest(None, _request(starts, goals).positions)).reason == "invalid"
    assert "not served" in planner.plan(_request(starts, goals)).detail
    positions = dict(_request(starts, goals).positions)
    del positions[1]
    answer = planner.plan(PlanRequest({3: (0.0, 0.0)}, positions))
    assert answer.reason == "invalid" and "segment 1" in answer.detail
    positions[1] = (float("nan"), 0.0)
    assert planner.plan(PlanRequest({3: (0.0, 0.0)}, positions)).reason == "invalid"


@pytest.mark.parametrize("params, name", [({"clearance_m": -0.001}, "clearance_m"), ({"step_m": 0.0}, "step_m"),
                                          ({"max_iterations": 0}, "max_iterations"), ({"seed": -1}, "seed"),
                                          ({"clearance_m": float("nan")}, "clearance_m")])
def test_bad_parameters_are_refused_at_start_up_naming_them(shipped, params, name):
    """A bad value is a ConfigError from build_planner naming the parameter (exit 2 from the CLI)."""
    robot = dataclasses.replace(shipped, planner={"component": COMPONENT, **params})
    with pytest.raises(ConfigError, match=name):
        build_planner(robot)


def test_the_robot_file_loads_it_through_build_planner(shipped):
    """[framework.planner] component = "lab_components.obstacle_planner:ObstaclePlanner" with its parameters."""
    from lab_components.obstacle_planner import ObstaclePlanner

    hosted = build_planner(shipped)
    assert hosted.name == COMPONENT and isinstance(hosted.component, ObstaclePlanner)
    assert hosted.component.clearance_m == 0.005 and hosted.component.step_m == 0.001
    assert hosted.context.segments == (0, 1, 2, 3)


def test_the_package_declares_the_entry_point_and_not_the_project():
    """pyproject: clarke.planners obstacle = the class; the project itself is no dependency."""
    project = tomllib.loads((LAB / "pyproject.toml").read_text())["project"]
    assert project["entry-points"]["clarke.planners"] == {"obstacle": COMPONENT}
    assert not any("clarke" in d for d in project["dependencies"])
