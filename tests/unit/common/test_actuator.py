"""Simulated PT1 actuators with uniform measurement noise (common/actuator.py, Sec. VI)."""

import numpy as np
import pytest

from common.actuator import PT1Actuators
from common.errors import ValidationError


def test_step_response_is_exact_discretization_of_pt1():
    """A unit step from rest gives y_k = 1 - exp(-k Ts/T1) exactly at the sample points."""
    bank = PT1Actuators(np.zeros((2, 5)), time_constant_s=0.2, sample_time_s=0.01)
    k = np.arange(1, 301)
    response = np.array([bank.step(np.ones((2, 5)))[0, 0] for _ in k])
    np.testing.assert_allclose(response, 1 - np.exp(-k * 0.01 / 0.2), rtol=1e-12, atol=1e-15)
    assert bank.pole == pytest.approx(np.exp(-0.05), rel=1e-15)


def test_response_from_nonzero_start_to_arbitrary_command():
    """From y0 toward a held command u, y_k = u + (y0 - u) exp(-k Ts/T1), independently per joint."""
    y0 = np.array([0.003, -0.002, 0.001])
    u = np.array([-0.004, 0.0, 0.005])
    bank = PT1Actuators(y0, 0.15, 0.02)
    for _ in range(7):
        y = bank.step(u)
    np.testing.assert_allclose(y, u + (y0 - u) * np.exp(-7 * 0.02 / 0.15), rtol=1e-12)


def test_noise_free_measurement_is_the_true_position():
    """With amplitude 0 measure() returns a copy of the position, not the internal array."""
    bank = PT1Actuators([0.001, 0.002, 0.003], 0.2, 0.01)
    m = bank.measure()
    np.testing.assert_array_equal(m, [0.001, 0.002, 0.003])
    m[0] = 99.0
    np.testing.assert_array_equal(bank.position_m, [0.001, 0.002, 0.003])


def test_noise_is_bounded_by_amplitude_and_roughly_uniform():
    """Measurement noise stays within [-A, A], fills that interval and has variance ~A^2/3; position is unchanged."""
    amp = 1e-4
    bank = PT1Actuators(np.full((4, 5), 0.002), 0.2, 0.01, noise_amplitude_m=amp, rng=np.random.default_rng(9))
    noise = np.stack([bank.measure() - 0.002 for _ in range(2000)])
    assert np.abs(noise).max() <= amp
    assert noise.max() > 0.99 * amp and noise.min() < -0.99 * amp
    assert np.var(noise) == pytest.approx(amp**2 / 3, rel=0.05)
    np.testing.assert_array_equal(bank.position_m, 0.002)


def test_noise_is_deterministic_for_a_seed():
    """Two banks with generators of the same seed report identical noisy measurements; another seed differs."""
    def run(seed):
        bank = PT1Actuators(np.zeros(5), 0.2, 0.01, 1e-4, np.random.default_rng(seed))
        out = []
        for _ in range(20):
            bank.step(np.ones(5) * 0.01)
            out.append(bank.measure())
        return np.array(out)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_noise_does_not_enter_the_plant_state():
    """The true position of a noisy bank equals that of a noise-free bank under the same commands."""
    noisy = PT1Actuators(np.zeros(3), 0.2, 0.01, 1e-4, np.random.default_rng(1))
    clean = PT1Actuators(np.zeros(3), 0.2, 0.01)
    for k in range(50):
        u = np.array([0.01, -0.005, 0.0]) * np.sin(0.1 * k)
        noisy.measure()
        noisy.step(u)
        clean.step(u)
    np.testing.assert_array_equal(noisy.position_m, clean.position_m)


@pytest.mark.parametrize("command, fragments", [
    (np.zeros(4), ["command_m must have shape (5,)", "(4,)"]),
    (np.zeros((1, 5)), ["command_m must have shape (5,)", "(1, 5)"]),
    (0.0, ["command_m must have shape (5,)", "()"]),
    (np.array([0.0, np.nan, 0.0, 0.0, 0.0]), ["command_m must be finite", "nan", "(1,)"]),
    (np.array([0.0, 0.0, 0.0, 0.0, -np.inf]), ["command_m must be finite", "-inf", "(4,)"]),
], ids=lambda v: "|".join(v) if isinstance(v, list) else None)
def test_bad_commands_are_rejected_and_leave_the_state_unchanged(command, fragments):
    """A command of the wrong shape or with NaN/Inf raises ValidationError and does not move the actuators."""
    bank = PT1Actuators(np.full(5, 0.001), 0.2, 0.01)
    with pytest.raises(ValidationError) as info:
        bank.step(command)
    for fragment in fragments:
        assert fragment in str(info.value)
    np.testing.assert_array_equal(bank.position_m, 0.001)


@pytest.mark.parametrize("kwargs, fragments", [
    (dict(initial_position_m=[0.0, np.nan, 0.0]), ["initial_position_m must be finite", "nan"]),
    (dict(time_constant_s=0.0), ["time_constant_s must be > 0", "0.0"]),
    (dict(time_constant_s=-0.2), ["time_constant_s must be > 0", "-0.2"]),
    (dict(sample_time_s=np.inf), ["sample_time_s must be finite", "inf"]),
    (dict(noise_amplitude_m=-1e-4), ["noise_amplitude_m must be >= 0", "-0.0001"]),
    (dict(noise_amplitude_m=1e-4), ["rng is required", "noise_amplitude_m > 0"]),
], ids=lambda v: "|".join(v) if isinstance(v, list) else None)
def test_bad_actuator_parameters_raise_naming_them(kwargs, fragments):
    """Non-finite initial positions, non-positive time constants, negative noise or a missing rng raise ValidationError."""
    args = dict(initial_position_m=np.zeros(3), time_constant_s=0.2, sample_time_s=0.01)
    args.update(kwargs)
    with pytest.raises(ValidationError) as info:
        PT1Actuators(**args)
    for fragment in fragments:
        assert fragment in str(info.value)


def test_initial_position_is_copied():
    """The bank keeps its own copy of the initial position array."""
    y0 = np.zeros(3)
    bank = PT1Actuators(y0, 0.2, 0.01)
    bank.step(np.ones(3))
    np.testing.assert_array_equal(y0, 0.0)


@pytest.mark.parametrize("steps", [0, 1, 2, 17, 350, 5000])
def test_m_steps_at_once_equal_m_single_steps(steps):
    """step(u, steps=m) gives y <- a^m y + (1 - a^m) u: the same as m single steps, and m = 0 leaves y alone."""
    rng = np.random.default_rng(11)
    y0, u = rng.uniform(-0.01, 0.01, (2, 5)), rng.uniform(-0.01, 0.01, (2, 5))
    once = PT1Actuators(y0, 0.2, 0.001)
    stepwise = PT1Actuators(y0, 0.2, 0.001)
    once.step(u, steps=steps)
    for _ in range(steps):
        stepwise.step(u)
    np.testing.assert_allclose(once.position_m, stepwise.position_m, rtol=1e-11, atol=1e-17)
    a_m = np.exp(-steps * 0.001 / 0.2)
    np.testing.assert_allclose(once.position_m, a_m * y0 + (1 - a_m) * u, rtol=1e-11, atol=1e-17)


def test_one_step_is_unchanged_by_the_steps_argument():
    """step(u) and step(u, steps=1) are bit for bit the old single step y <- a y + (1 - a) u."""
    y0, u = np.array([0.003, -0.001, 0.0]), np.array([-0.002, 0.004, 0.001])
    default, explicit = PT1Actuators(y0, 0.2, 0.01), PT1Actuators(y0, 0.2, 0.01)
    default.step(u)
    explicit.step(u, 1)
    expected = y0 * default.pole + (1.0 - default.pole) * u
    np.testing.assert_array_equal(default.position_m, expected)
    np.testing.assert_array_equal(explicit.position_m, expected)


@pytest.mark.parametrize("steps", [-1, 1.5, True, "2", None])
def test_a_bad_step_count_raises_and_leaves_the_state_unchanged(steps):
    """steps must be an integer >= 0; anything else raises ValidationError naming it, before the state changes."""
    bank = PT1Actuators(np.full(3, 0.001), 0.2, 0.01)
    with pytest.raises(ValidationError, match="steps must be an integer >= 0"):
        bank.step(np.zeros(3), steps=steps)
    np.testing.assert_array_equal(bank.position_m, 0.001)
