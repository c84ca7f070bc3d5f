"""The controller's one-segment float path is the array path, step for step (issue 12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.control import ClarkeController, DelayCompensator
from common.errors import ValidationError


@pytest.mark.parametrize("precompensation", ["sampled", "continuous", "none"])
@pytest.mark.parametrize("k_p,k_d", [(10.0, 0.0), (10.0, 0.02), ([[8.0, 1.0], [-1.0, 9.0]], 0.01)])
def test_step_one_is_step_over_a_sequence_with_a_reset(precompensation, k_p, k_d):
    rng = np.random.default_rng(7)
    arrays = ClarkeController(k_p, 0.2, 0.01, k_d=k_d, precompensation=precompensation)
    floats = ClarkeController(k_p, 0.2, 0.01, k_d=k_d, precompensation=precompensation)
    for k in range(50):
        if k == 25:
            arrays.reset()
            floats.reset()
        d, v, a, m = (rng.normal(0, 0.005, 2) for _ in range(4))
        expected = arrays.step(d[None], v[None], a[None], m[None])[0]
        got = floats.step_one(tuple(d), tuple(v), tuple(a), tuple(m))
        assert isinstance(got, tuple) and len(got) == 2
        np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-18)


def test_step_one_refuses_an_overflow_as_step_does():
    c = ClarkeController(10.0, 0.2, 0.01)
    with pytest.raises(ValidationError, match="overflowed"):
        c.step_one((1e308, 0.0), (1e308, 0.0), (0.0, 0.0), (-1e308, 0.0))
    with pytest.raises(ValidationError, match="measured_position"):
        c.step_one((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (math.nan, 0.0))


def test_predict_one_is_predict():
    p = DelayCompensator(0.2)
    for i in range(10):
        p.record(1.0 + 0.01 * i, (0.001 * i, -0.0005 * i))
    for measured_s, now_s in ((0.99, 1.2), (1.03, 1.095), (1.05, 1.05), (1.2, 1.1)):
        assert p.predict_one((0.002, 0.001), measured_s, now_s) == tuple(p.predict((0.002, 0.001), measured_s, now_s))


@pytest.mark.parametrize("noise", [0.0, 1e-4])
def test_pt1_joints_are_pt1_actuators_value_for_value(noise):
    from common.actuator import PT1Actuators, PT1Joints
    bank = PT1Actuators(np.zeros(5), 0.2, 0.001, noise, np.random.default_rng(11))
    joints = PT1Joints(5, 0.2, 0.001, noise, np.random.default_rng(11), block=7)   # several blocks
    rng = np.random.default_rng(0)
    for k in range(100):
        assert joints.measure() == bank.measure().tolist()
        u = rng.normal(0, 0.01, 5)
        bank.step(u)
        joints.step(list(u))
        np.testing.assert_allclose(joints.position_m, bank.position_m, rtol=1e-15, atol=1e-18)
