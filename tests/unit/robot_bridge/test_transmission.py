"""robot_bridge.transmission: the pure Clarke <-> joints map the limiter and the bridge use."""

import numpy as np
import pytest

from _unit_support import random_layout
from common import clarke
from common.layout import JointLayout
from common.robot import paper_demo
from robot_bridge.limits import SegmentLimiter
from robot_bridge.transmission import Transmission

ROBOT = paper_demo()


@pytest.mark.parametrize("n", [3, 4, 5, 6, 8])
def test_symmetric_round_trip_and_common_clarke(n):
    tr = Transmission(JointLayout.symmetric(n))
    rng = np.random.default_rng(n)
    for _ in range(20):
        rho_bar = rng.normal(scale=0.01, size=2)
        joints = tr.joints(rho_bar)
        np.testing.assert_allclose(joints, clarke.joints_from_clarke(rho_bar, n), atol=1e-15)
        np.testing.assert_allclose(tr.clarke(joints), rho_bar, atol=1e-15)
        np.testing.assert_allclose(tr.clarke(joints), clarke.clarke_from_joints(joints), atol=1e-15)
        assert abs(joints.sum()) < 1e-15                   # eq. (3)


@pytest.mark.parametrize("seed", range(5))
def test_any_layout_round_trip_equals_the_layout(seed):
    rng = np.random.default_rng(seed)
    layout = random_layout(rng, 4 + seed % 3, per_joint_distance=True)
    tr = Transmission(layout)
    rho_bar = rng.normal(scale=0.01, size=2)
    np.testing.assert_array_equal(tr.joints(rho_bar), layout.joints_from_clarke(rho_bar))
    joints = tr.joints(rho_bar)
    np.testing.assert_array_equal(tr.clarke(joints), layout.clarke_from_joints(joints))
    np.testing.assert_allclose(tr.clarke(joints), rho_bar, atol=1e-12)


def test_for_segment_and_the_limiter_decode_with_it():
    for seg in ROBOT.segments:
        tr = Transmission.for_segment(seg)
        assert tr.layout is seg.layout and tr.n == seg.n
        limiter = SegmentLimiter(seg, ROBOT, transmission=tr)
        assert limiter.transmission is tr
        target, joints, hits = limiter.apply([0.001, -0.0005], 0.0)
        assert not hits
        np.testing.assert_array_equal(joints, seg.layout.joints_from_clarke(target))
        np.testing.assert_array_equal(joints, tr.joints(target))
