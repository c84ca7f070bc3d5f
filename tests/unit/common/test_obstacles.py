"""common/obstacles.py: backbone samples of the chain, clearance to spheres, the backbone-motion bound of a leg."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.errors import ValidationError
from common.kinematics import chain_backbone
from common.obstacles import backbone_points, clearances, displacement_bound_m, points_per_segment
from common.robot import Obstacle, load_robot, make_segment


@pytest.fixture(scope="module")
def demo():
    """The paper's robot: four segments of l = 70 mm, d = 10 mm."""
    return load_robot(None)


def _with(robot, *obstacles):
    return dataclasses.replace(robot, obstacles=tuple(Obstacle(tuple(c), r) for c, r in obstacles))


@pytest.fixture(scope="module")
def uneven():
    """Two segments of different lengths and reference distances (70 mm / 10 mm, 45 mm / 8 mm)."""
    robot = load_robot(None)
    return dataclasses.replace(robot, segments=(make_segment(0, 5, 0.07, 0.01), make_segment(1, 4, 0.045, 0.008)))


def _random_configurations(rng, robot, k):
    """k configurations drawn in every segment's workspace disk |rho| <= phi_max d [m], shape (k, S, 2)."""
    radius = np.array([robot.framework.phi_max_rad * s.reference_distance_m for s in robot.segments])
    r = radius * np.sqrt(rng.random((k, len(radius))))
    a = rng.uniform(-np.pi, np.pi, (k, len(radius)))
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)


def test_a_straight_robot_beside_a_sphere_has_the_exact_clearance(demo):
    """Straight along z (0..280 mm): a sphere 50 mm beside z = 100 mm with r = 20 mm is 30 mm away; one past the tip,
    10 mm; one the backbone crosses 5 mm off its centre, -5 mm (penetration)."""
    robot = _with(demo, ((0.05, 0.0, 0.1), 0.02), ((0.0, 0.0, 0.3), 0.01), ((0.005, 0.0, 0.2), 0.01))
    c = clearances(robot, np.zeros((4, 2)))
    assert c.shape == (3,)
    np.testing.assert_allclose(c, [0.03, 0.01, -0.005], rtol=0, atol=1e-12)
    pts = backbone_points(robot, np.zeros((4, 2)))
    np.testing.assert_allclose(pts[:, :2], 0.0, atol=1e-15)
    assert pts[0, 2] == 0.0 and pts[-1, 2] == pytest.approx(0.28, abs=1e-12)


@pytest.mark.parametrize("step_m", [0.001, 0.0005, 0.003])
def test_the_samples_are_step_m_or_finer_along_every_segment_ends_included(uneven, step_m):
    """Consecutive samples of one segment are at most step_m apart (a chord <= its arc); each segment's first
    and last samples are its base and tip, the chain's points of common.kinematics."""
    rng = np.random.default_rng(21)
    q = _random_configurations(rng, uneven, 1)[0]
    pts = backbone_points(uneven, q, step_m)
    m = points_per_segment(uneven, step_m)
    assert pts.shape == (2 * m, 3)
    per_segment = pts.reshape(2, m, 3)
    gaps = np.linalg.norm(np.diff(per_segment, axis=1), axis=-1)
    assert gaps.max() <= step_m * (1 + 1e-9)
    assert m - 1 >= 0.07 / step_m - 1e-9
    ref, tip = chain_backbone(q, [0.01, 0.008], [0.07, 0.045], points_per_segment=m)
    np.testing.assert_allclose(per_segment, ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(per_segment[-1, -1], tip[:3, 3], rtol=0, atol=1e-14)
    np.testing.assert_allclose(per_segment[0, -1], per_segment[1, 0], rtol=0, atol=1e-15)


def test_a_batch_of_configurations_equals_one_at_a_time(demo):
    """(K, S, 2) -> (K, n_obstacles), row for row the (S, 2) result, also across the internal blocks."""
    robot = _with(demo, ((0.05, 0.0, 0.15), 0.02), ((-0.03, 0.04, 0.2), 0.015))
    rng = np.random.default_rng(7)
    q = _random_configurations(rng, robot, 1200)          # more than one block of _BLOCK_POINTS
    batch = clearances(robot, q)
    assert batch.shape == (1200, 2)
    one = np.array([clearances(robot, x) for x in q[::37]])
    np.testing.assert_allclose(batch[::37], one, rtol=0, atol=1e-15)
    pts = backbone_points(robot, q[:5])
    assert pts.shape == (5, 4 * points_per_segment(robot), 3)
    np.testing.assert_array_equal(pts[3], backbone_points(robot, q[3]))


def test_the_clearance_is_the_brute_force_minimum_over_the_samples(demo):
    """Per obstacle: the smallest distance of any sample to the centre, minus the radius."""
    robot = _with(demo, ((0.08, -0.05, 0.12), 0.025), ((0.0, 0.1, 0.05), 0.01))
    rng = np.random.default_rng(3)
    q = _random_configurations(rng, robot, 20)
    c = clearances(robot, q)
    for k in range(20):
        pts = backbone_points(robot, q[k])
        for j, o in enumerate(robot.obstacles):
            ref = np.linalg.norm(pts - np.array(o.center_m), axis=-1).min() - o.radius_m
            assert c[k, j] == pytest.approx(ref, abs=1e-12)


def test_without_obstacles_the_result_is_empty(demo):
    """No [[obstacles]]: shape (0,) for one configuration, (K, 0) for K."""
    assert clearances(demo, np.zeros((4, 2))).shape == (0,)
    assert clearances(demo, np.zeros((3, 4, 2))).shape == (3, 0)


def test_no_backbone_sample_moves_more_than_the_bound_along_a_leg(uneven):
    """Along q_a + sigma (q_b - q_a) every sample moves at most B |delta sigma| (displacement_bound_m)."""
    rng = np.random.default_rng(11)
    qa, qb = _random_configurations(rng, uneven, 50), _random_configurations(rng, uneven, 50)
    bound = displacement_bound_m(uneven, qa, qb)
    assert bound.shape == (50,)
    sigma = np.linspace(0.0, 1.0, 201)
    for k in range(50):
        pts = backbone_points(uneven, qa[k][None] + sigma[:, None, None] * (qb[k] - qa[k])[None])
        moved = np.linalg.norm(np.diff(pts, axis=0), axis=-1).max()
        assert moved <= bound[k] * (sigma[1] - sigma[0]) * (1 + 1e-9)
        assert moved >= 0.2 * bound[k] * (sigma[1] - sigma[0])         # and the bound is not vacuous


@pytest.mark.parametrize("clarke", [np.zeros((3, 2)), np.zeros((4, 3)), np.zeros((2, 4, 2, 1)), np.zeros(8),
                                    [[0.0, 0.0]] * 4 + [[1.0]], "zeros"])
def test_a_wrong_shape_is_refused_naming_clarke(demo, clarke):
    """Anything but (S, 2) or (K, S, 2) with the robot's S is a ValidationError naming clarke."""
    for f in (clearances, backbone_points):
        with pytest.raises(ValidationError, match="clarke"):
            f(demo, clarke)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_configuration_is_refused_naming_clarke(demo, bad):
    """NaN or Inf anywhere, one configuration or a batch: ValidationError naming clarke."""
    q = np.zeros((5, 4, 2))
    q[2, 1, 0] = bad
    for arr in (q, q[2]):
        with pytest.raises(ValidationError, match="clarke must be finite"):
            clearances(demo, arr)
        with pytest.raises(ValidationError, match="clarke must be finite"):
            backbone_points(demo, arr)


@pytest.mark.parametrize("step_m", [0.0, -0.001, np.nan, np.inf, True, "1mm", None])
def test_a_bad_step_is_refused_naming_step_m(demo, step_m):
    """step_m must be a finite number of metres > 0."""
    for f in (clearances, backbone_points):
        with pytest.raises(ValidationError, match="step_m"):
            f(demo, np.zeros((4, 2)), step_m)


def test_the_bound_refuses_bad_configurations_naming_them(demo):
    """displacement_bound_m names clarke_a or clarke_b."""
    with pytest.raises(ValidationError, match="clarke_b"):
        displacement_bound_m(demo, np.zeros((4, 2)), np.zeros((3, 2)))
    with pytest.raises(ValidationError, match="clarke_a"):
        displacement_bound_m(demo, np.full((4, 2), np.nan), np.zeros((4, 2)))
