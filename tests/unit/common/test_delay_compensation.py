"""The controller's delay compensation (common/control.py DelayCompensator): the PT1 prediction
and what it does for a sampled loop whose measurements arrive late."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.control import ClarkeController, DelayCompensator
from common.errors import ValidationError

T1 = 0.2


def test_without_commands_or_delay_the_measurement_is_returned():
    dc = DelayCompensator(T1)
    assert dc.predict([0.001, -0.002], 1.0, 1.01).tolist() == [0.001, -0.002]
    dc.record(1.0, [0.01, 0.0])
    assert dc.predict([0.001, -0.002], 1.0, 1.0).tolist() == [0.001, -0.002]        # no delay
    assert dc.predict([0.001, -0.002], 1.01, 1.0).tolist() == [0.001, -0.002]       # stamped ahead
    dc.reset()
    assert dc.predict([0.001, -0.002], 1.0, 1.02).tolist() == [0.001, -0.002]


def test_a_held_command_moves_the_measurement_as_the_pt1_does():
    dc = DelayCompensator(T1)
    dc.record(0.0, [0.01, -0.004])
    y = dc.predict([0.002, 0.001], 0.05, 0.065)
    k = math.exp(-0.015 / T1)
    assert y == pytest.approx([0.01 + (0.002 - 0.01) * k, -0.004 + (0.001 + 0.004) * k], abs=1e-15)


def test_commands_sent_during_the_delay_take_over_when_sent():
    dc = DelayCompensator(T1)
    dc.record(0.00, [0.01, 0.0])
    dc.record(0.02, [0.0, 0.02])
    y0, t0 = np.array([0.003, 0.001]), 0.01
    y = dc.predict(y0, t0, 0.03)
    u1, u2 = np.array([0.01, 0.0]), np.array([0.0, 0.02])
    mid = u1 + (y0 - u1) * math.exp(-0.01 / T1)
    assert y == pytest.approx(u2 + (mid - u2) * math.exp(-0.01 / T1), abs=1e-15)


def test_nothing_is_predicted_before_the_first_command_and_the_horizon_is_capped():
    dc = DelayCompensator(T1, max_horizon_s=0.05)
    dc.record(1.00, [0.01, 0.0])
    y = dc.predict([0.0, 0.0], 0.90, 1.01)             # from the first command only: 10 ms
    assert y[0] == pytest.approx(0.01 * (1 - math.exp(-0.01 / T1)))
    y = DelayCompensator(T1, max_horizon_s=0.05)
    y.record(0.0, [0.01, 0.0])
    assert y.predict([0.0, 0.0], 0.0, 1.0)[0] == pytest.approx(0.01 * (1 - math.exp(-0.05 / T1)))
    with pytest.raises(ValidationError, match="time_constant_s"):
        DelayCompensator(0.0)


def _step_response(delay_s: float, period_s: float, compensate: bool, seconds: float = 3.0):
    """A step to a fixed goal: a PT1 plant at 1 ms, the Table I controller every ``period_s`` on a
    measurement ``delay_s`` + 0..10 ms old with +-20 um noise. Returns (RMS error, max error after 1.5 s) [m]."""
    rng = np.random.default_rng(0)
    ctl, dc = ClarkeController(10.0, T1, 0.01), DelayCompensator(T1)
    goal, y, u = np.array([0.01, -0.005]), np.zeros(2), np.zeros(2)
    step, history, errors = 1e-3, [], []
    every, base = round(period_s / step), round(delay_s / step)
    for k in range(round(seconds / step)):
        t = k * step
        if k % every == 0 and k >= base:
            d = min(base + int(rng.integers(0, 11)), k)
            measured = history[k - d] + rng.uniform(-2e-5, 2e-5, 2)
            if compensate:
                measured = dc.predict(measured, (k - d) * step, t)
            u = ctl.step(goal[None], np.zeros((1, 2)), np.zeros((1, 2)), measured[None])[0]
            dc.record(t, u)
        y = u + (y - u) * math.exp(-step / T1)
        history.append(y.copy())
        errors.append(np.linalg.norm(y - goal))
    errors = np.array(errors)
    return float(np.sqrt(np.mean(errors ** 2))), float(errors[1500:].max())


@pytest.mark.parametrize("delay_ms", [2, 10, 15, 25])
def test_the_prediction_keeps_the_loop_damped_whatever_the_delay(delay_ms):
    """Figures (20 ms feedback, as the embedded bus): RMS none 1.09/1.39/2.06/236 mm, predicted 1.04-1.38 mm."""
    rms_none, late_none = _step_response(delay_ms * 1e-3, 0.02, compensate=False)
    rms, late = _step_response(delay_ms * 1e-3, 0.02, compensate=True)
    assert rms < 1.45e-3 and late < 5e-5, (rms, late)          # about the undelayed loop's figures
    assert rms <= rms_none * 1.001 and late < late_none       # never worse than closing on the raw value
    if delay_ms >= 15:
        assert rms_none > 1.4 * rms                            # where the raw loop rings, it matters
