"""A constant joint bias in the offline plant (common.simulation.simulate(joint_bias_m=...), common.actuator).

The joints are at the PT1 state plus b (tendon slack, friction); the sensors measure that and
``true_joints`` is that. Only :math:`E b` (eq. (5)) reaches the Clarke coordinates; the rest,
:math:`(I - DE) b`, stays in the joints whatever the controller does.
"""

from __future__ import annotations

import numpy as np
import pytest

from common.actuator import MAX_JOINT_BIAS_M, PT1Actuators, joint_bias_from_spec
from common.errors import ValidationError
from common.robot import load_robot
from common.simulation import plan_demo_motion, simulate

BIAS_M = 0.0005


@pytest.fixture(scope="module")
def robot():
    return load_robot(None)


def test_one_number_is_joint_0_of_every_segment_and_a_list_is_every_joint():
    """0.0005 -> +0.5 mm on joints 0, 5, 10, 15 of a 4 x 5 robot; 20 numbers are taken as they are; None and "" are none."""
    b = joint_bias_from_spec([5, 5, 5, 5], BIAS_M)
    assert b.shape == (20,) and np.flatnonzero(b).tolist() == [0, 5, 10, 15] and set(b[[0, 5, 10, 15]]) == {BIAS_M}
    assert np.array_equal(joint_bias_from_spec([3, 4], "0.001"), [0.001, 0, 0, 0.001, 0, 0, 0])
    values = np.linspace(-0.002, 0.002, 20)
    assert np.array_equal(joint_bias_from_spec([5] * 4, values), values)
    assert joint_bias_from_spec([5] * 4, None) is None and joint_bias_from_spec([5] * 4, "") is None
    assert MAX_JOINT_BIAS_M == 0.01
    for bad in (float("nan"), 0.0101, -0.02, [0.001, 0.002], "0.001,x", True):
        with pytest.raises(ValidationError, match="my_flag"):
            joint_bias_from_spec([5] * 4, bad, "my_flag")


def test_the_bank_holds_its_state_and_reports_the_state_plus_the_bias():
    """PT1Actuators(bias_m=b): position_m is the PT1 state, joint_position_m and measure() (noise-free) are state + b."""
    bank = PT1Actuators(np.zeros(3), 0.2, 0.01, bias_m=[0.001, 0.0, -0.002])
    bank.step(np.ones(3) * 0.01)
    a = np.exp(-0.05)
    np.testing.assert_allclose(bank.position_m, (1 - a) * 0.01, rtol=1e-12)
    np.testing.assert_allclose(bank.joint_position_m, bank.position_m + [0.001, 0.0, -0.002], rtol=0, atol=1e-18)
    assert np.array_equal(bank.measure(), bank.joint_position_m)
    with pytest.raises(ValidationError, match="bias_m"):
        PT1Actuators(np.zeros(3), 0.2, 0.01, bias_m=[0.001, 0.0])


def test_open_loop_the_bias_shifts_measured_and_true_joints_by_exactly_the_bias(robot):
    """Open loop (commands do not see the measurement), same seed: measured and true joints with a bias are those without
    it plus b at every sample, and the measured Clarke coordinates move by E b."""
    motion = plan_demo_motion(robot, 2)
    bias = joint_bias_from_spec([seg.n for seg in robot.segments], BIAS_M)
    base = simulate(robot, motion, 2, closed_loop=False, settle_s=0.2)
    biased = simulate(robot, motion, 2, closed_loop=False, settle_s=0.2, joint_bias_m=bias)
    for s, seg in enumerate(robot.segments):
        b = bias[5 * s:5 * s + 5]
        np.testing.assert_allclose(biased.true_joints[s] - base.true_joints[s], np.broadcast_to(b, (len(base.time_s), 5)),
                                   rtol=0, atol=1e-15)
        np.testing.assert_allclose(biased.measured_joints[s] - base.measured_joints[s],
                                   np.broadcast_to(b, (len(base.time_s), 5)), rtol=0, atol=1e-15)
        shift = biased.measured_position[:, s] - base.measured_position[:, s]
        np.testing.assert_allclose(shift, np.broadcast_to(seg.layout.clarke_from_joints(b), shift.shape), atol=1e-15)
    with pytest.raises(ValidationError, match="joint_bias_m"):
        simulate(robot, motion, 2, closed_loop=False, settle_s=0.2, joint_bias_m=bias[:19])
    with pytest.raises(ValidationError, match="joint_bias_m"):
        simulate(robot, motion, 2, closed_loop=False, settle_s=0.2, joint_bias_m=np.full(20, 0.011))


def test_no_bias_is_the_run_without_one_bit_for_bit(robot):
    """joint_bias_m None and all zeros give the same run as before the bias existed (the noise stream is untouched)."""
    motion = plan_demo_motion(robot, 1)
    base = simulate(robot, motion, 1, settle_s=0.3)
    zero = simulate(robot, motion, 1, settle_s=0.3, joint_bias_m=np.zeros(20))
    assert np.array_equal(base.command, zero.command) and np.array_equal(base.measured_position, zero.measured_position)


def test_noise_free_p_keeps_e_b_over_one_plus_k_p_and_the_rest_of_the_bias_stays_in_the_joints(robot):
    """Noise-free paper robot, P (k_p = 10), +0.5 mm on joint 0: the final Clarke error is E b / 11 (E b = (0.2, 0) mm for
    n = 5, eq. (5)) and the final joint error is (I - DE) b + D E b / 11: 0.318 mm on joint 0."""
    from dataclasses import replace

    quiet = replace(robot, plant=replace(robot.plant, noise_amplitude_m=0.0))
    motion = plan_demo_motion(quiet, 0)
    bias = joint_bias_from_spec([seg.n for seg in quiet.segments], BIAS_M)
    res = simulate(quiet, motion, 0, settle_s=3.0, controller="p", joint_bias_m=bias)
    for s, seg in enumerate(quiet.segments):
        b = bias[5 * s:5 * s + 5]
        eb = seg.layout.clarke_from_joints(b)
        np.testing.assert_allclose(eb, [0.0002, 0.0], atol=1e-15)
        np.testing.assert_allclose(res.measured_position[-1, s] - motion.goals[s], eb / 11.0, rtol=0, atol=1e-9)
        expected = b - seg.layout.joints_from_clarke(eb) + seg.layout.joints_from_clarke(eb / 11.0)
        np.testing.assert_allclose(res.true_joints[s][-1] - seg.layout.joints_from_clarke(motion.goals[s]), expected,
                                   rtol=0, atol=1e-9)
