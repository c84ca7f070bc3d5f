"""The Clarke-coordinate controller with pre-compensation (common/control.py, Sec. V) on the exact PT1 plant."""

import numpy as np
import pytest

from common.actuator import PT1Actuators
from common.control import ClarkeController, closed_loop_matrix
from common.errors import ValidationError
from common.layout import JointLayout
from common.trajectory import Trajectory, clarke_duration

T1 = 0.2      # PT1 time constant [s] (Sec. VI)
TS = 0.01     # sample time [s]
A = np.exp(-TS / T1)
LAYOUT = JointLayout.symmetric(5, 0.01)


def _run(controller, start, desired, closed_loop=True, layout=LAYOUT):
    """Simulate the exact PT1 bank (noise 0) for the desired (pos, vel, acc) sequences of shape (K, S, 2).

    Returns the measured Clarke coordinates (K, S, 2) at each sample, before the step's command acts.
    """
    pos, vel, acc = desired
    plant = PT1Actuators(layout.joints_from_clarke(start), T1, TS)
    measured = np.empty_like(pos)
    for k in range(pos.shape[0]):
        m = layout.clarke_from_joints(plant.measure())
        measured[k] = m
        u = controller.step(pos[k], vel[k], acc[k], m) if closed_loop else pos[k]
        plant.step(layout.joints_from_clarke(u))
    return measured


def _constant(goal, steps):
    pos = np.broadcast_to(goal, (steps,) + goal.shape).copy()
    return pos, np.zeros_like(pos), np.zeros_like(pos)


def _motion(steps_after=100):
    start = np.array([[0.005, -0.010], [0.0, 0.0]])
    goal = np.array([[-0.012, 0.004], [0.008, 0.008]])
    T = max(clarke_duration(start[i], goal[i], LAYOUT, 0.01, 0.01, "exact") for i in range(2))
    t = np.arange(int(T / TS) + steps_after) * TS
    pos, vel, acc, _ = Trajectory(start, goal, T).evaluate(t)
    return start, (pos, vel, acc)


# --- convergence and tracking -------------------------------------------------------------------

@pytest.mark.parametrize("precompensation", ["sampled", "continuous"])
def test_closed_loop_converges_to_a_constant_goal(precompensation):
    """With pre-compensation and k_p = 10 the exact PT1 loop reaches a constant goal to machine precision."""
    start = np.array([[0.004, -0.003], [0.0, 0.01]])
    goal = np.array([[-0.01, 0.006], [0.002, -0.002]])
    ctrl = ClarkeController(10.0, T1, TS, segments=2, precompensation=precompensation)
    measured = _run(ctrl, start, _constant(goal, 150))
    np.testing.assert_allclose(measured[-1], goal, rtol=0, atol=1e-15)
    # the error decays with the pole a - (1-a) k_p = 0.4635 of the sampled loop
    err = np.abs(measured - goal).max(axis=(1, 2))
    assert err[10] < 0.47 ** 9 * err[1]


def test_sampled_precompensation_tracks_a_trajectory_far_better_than_open_loop():
    """Closed loop (sampled pre-compensation) tracks eq. (18) with error < 1e-4 times the open-loop error."""
    start, desired = _motion()
    ctrl = ClarkeController(10.0, T1, TS, segments=2)
    closed = np.abs(_run(ctrl, start, desired) - desired[0]).max()
    open_ = np.abs(_run(None, start, desired, closed_loop=False) - desired[0]).max()
    assert open_ > 1e-3                  # the PT1 lag is about T1 * v ~ 1.5 mm here
    assert closed < 1e-4 * open_
    assert closed < 1e-8                 # a few nanometres: the O(Ts^3 jerk) residual


def test_continuous_precompensation_tracks_better_than_open_loop_and_worse_than_sampled():
    """The continuous feed-forward rho_d + T1 rho_d' tracks far better than open loop but not as well as sampled."""
    start, desired = _motion()
    errors = {}
    for pre in ("sampled", "continuous"):
        errors[pre] = np.abs(_run(ClarkeController(10.0, T1, TS, segments=2, precompensation=pre),
                                  start, desired) - desired[0]).max()
    open_ = np.abs(_run(None, start, desired, closed_loop=False) - desired[0]).max()
    assert errors["continuous"] < 0.01 * open_
    assert errors["sampled"] < errors["continuous"]


def test_precompensation_coefficients_are_the_sampled_plant_inverse():
    """c1 = Ts/(1-a) ~ T1 + Ts/2 and c2 = Ts^2/(2(1-a)) for "sampled"; (T1, 0) continuous; (0, 0) none."""
    sampled = ClarkeController(10.0, T1, TS)
    assert sampled.c1 == pytest.approx(TS / (1 - A), rel=1e-15)
    assert sampled.c1 == pytest.approx(T1 + TS / 2, rel=1e-3)
    assert sampled.c2 == pytest.approx(TS**2 / (2 * (1 - A)), rel=1e-15)
    assert (ClarkeController(10.0, T1, TS, precompensation="continuous").c1,
            ClarkeController(10.0, T1, TS, precompensation="continuous").c2) == (T1, 0.0)
    assert (ClarkeController(10.0, T1, TS, precompensation="none").c1,
            ClarkeController(10.0, T1, TS, precompensation="none").c2) == (0.0, 0.0)


@pytest.mark.parametrize("k_p", [10.0, 3.0])
def test_plain_p_controller_without_precompensation_has_static_error(k_p):
    """precompensation='none' is the plain P law: rho_bar -> K/(1+K) rho_d, a static error rho_d/(1+K)."""
    goal = np.array([[0.01, -0.005]])
    ctrl = ClarkeController(k_p, T1, TS, precompensation="none")
    measured = _run(ctrl, np.zeros((1, 2)), _constant(goal, 400))
    np.testing.assert_allclose(measured[-1], k_p / (1 + k_p) * goal, rtol=1e-9)


# --- stability ----------------------------------------------------------------------------------

def test_table_i_gain_gives_documented_spectral_radius():
    """For k_p = 10, T1 = 0.2 s, Ts = 10 ms the closed-loop pole is a - (1-a) k_p = 0.4635."""
    ctrl = ClarkeController(10.0, T1, TS)
    assert ctrl.spectral_radius == pytest.approx(abs(A - (1 - A) * 10.0), rel=1e-12)
    assert ctrl.spectral_radius == pytest.approx(0.4635, abs=1e-4)


@pytest.mark.parametrize("k_p", [50.0, 41.0, -1.5, [[10.0, 0.0], [0.0, 45.0]]])
def test_unstable_gains_raise_validation_error(k_p):
    """Gains outside -1 < k_p < (1+a)/(1-a) (= 40 for Table I) make the sampled loop unstable and are rejected."""
    with pytest.raises(ValidationError) as info:
        ClarkeController(k_p, T1, TS)
    message = str(info.value)
    assert "unstable" in message and "k_p=" in message and "spectral radius" in message
    assert "T1=0.2" in message and "Ts=0.01" in message


def test_k_p_50_is_named_with_its_value_in_the_instability_error():
    """The instability error for k_p = 50 with Ts = 0.01 s, T1 = 0.2 s shows the value 50."""
    with pytest.raises(ValidationError, match=r"k_p=\[\[50\.0, 0\.0\], \[0\.0, 50\.0\]\].*unstable"):
        ClarkeController(50, 0.2, 0.01)


def test_gain_limit_is_one_plus_a_over_one_minus_a():
    """Gains just below (1+a)/(1-a) are accepted and just above are rejected."""
    limit = (1 + A) / (1 - A)
    ClarkeController(limit * 0.999, T1, TS)
    with pytest.raises(ValidationError):
        ClarkeController(limit * 1.001, T1, TS)


def test_unstable_pd_gain_is_rejected():
    """A derivative gain that destabilises the 4x4 error dynamics raises ValidationError naming k_d."""
    with pytest.raises(ValidationError, match="k_d="):
        ClarkeController(10.0, T1, TS, k_d=1.0)


def test_closed_loop_matrix_structure():
    """closed_loop_matrix is [[aI - b(Kp + Kd/Ts), b Kd/Ts], [I, 0]] with b = 1 - a."""
    kp = np.array([[10.0, 1.0], [-2.0, 8.0]])
    kd = np.array([[0.02, 0.0], [0.01, 0.03]])
    M = closed_loop_matrix(kp, kd, T1, TS)
    b = 1 - A
    np.testing.assert_allclose(M[:2, :2], A * np.eye(2) - b * (kp + kd / TS), rtol=1e-14)
    np.testing.assert_allclose(M[:2, 2:], b * kd / TS, rtol=1e-14)
    np.testing.assert_array_equal(M[2:, :2], np.eye(2))
    np.testing.assert_array_equal(M[2:, 2:], np.zeros((2, 2)))


# --- 2x2 gains and PD -----------------------------------------------------------------------------

KP_MATRIX = np.array([[10.0, 2.0], [-1.0, 8.0]])


def test_matrix_gain_command_is_feedforward_plus_kp_times_error():
    """With a non-diagonal K_p the command is u_ff + K_p e (matrix times column error), per segment."""
    ctrl = ClarkeController(KP_MATRIX, T1, TS, segments=2)
    rd = np.array([[0.01, 0.0], [0.0, -0.02]])
    vd = np.array([[0.001, 0.002], [0.0, 0.0]])
    ad = np.array([[0.0, 0.003], [0.001, 0.0]])
    m = np.array([[0.008, 0.001], [0.002, -0.018]])
    u = ctrl.step(rd, vd, ad, m)
    expected = rd + ctrl.c1 * vd + ctrl.c2 * ad + (KP_MATRIX @ (rd - m).T).T
    np.testing.assert_allclose(u, expected, rtol=1e-14)


def test_matrix_gain_closed_loop_converges_and_tracks():
    """A stable non-diagonal 2x2 K_p converges to a constant goal and tracks a trajectory."""
    ctrl = ClarkeController(KP_MATRIX, T1, TS, segments=2)
    assert ctrl.spectral_radius < 1
    goal = np.array([[0.003, -0.01], [-0.004, 0.0]])
    measured = _run(ctrl, np.zeros((2, 2)), _constant(goal, 300))
    np.testing.assert_allclose(measured[-1], goal, atol=1e-14)
    start, desired = _motion()
    ctrl = ClarkeController(KP_MATRIX, T1, TS, segments=2)
    assert np.abs(_run(ctrl, start, desired) - desired[0]).max() < 1e-8


def test_pd_derivative_term_uses_previous_error_and_reset_clears_it():
    """PD adds K_d (e_k - e_{k-1})/Ts from the second step on; reset() makes the next step P-only again."""
    ctrl = ClarkeController(10.0, T1, TS, k_d=0.02)
    zero = np.zeros((1, 2))
    rd = np.array([[0.01, 0.0]])
    m1, m2 = np.array([[0.0, 0.0]]), np.array([[0.004, 0.001]])
    u1 = ctrl.step(rd, zero, zero, m1)
    np.testing.assert_allclose(u1, rd + 10.0 * (rd - m1), rtol=1e-14)
    u2 = ctrl.step(rd, zero, zero, m2)
    np.testing.assert_allclose(u2, rd + 10.0 * (rd - m2) + 0.02 * ((rd - m2) - (rd - m1)) / TS, rtol=1e-14)
    ctrl.reset()
    np.testing.assert_allclose(ctrl.step(rd, zero, zero, m2), rd + 10.0 * (rd - m2), rtol=1e-14)


def test_pd_matrix_gains_derivative_term():
    """A 2x2 K_d enters as K_d (e_k - e_{k-1})/Ts with the matrix acting on the column error."""
    kd = np.array([[0.02, 0.01], [0.0, 0.03]])
    ctrl = ClarkeController(KP_MATRIX, T1, TS, k_d=kd)
    zero = np.zeros((1, 2))
    rd = np.array([[0.01, -0.01]])
    m1, m2 = np.array([[0.0, 0.0]]), np.array([[0.004, 0.001]])
    ctrl.step(rd, zero, zero, m1)
    u2 = ctrl.step(rd, zero, zero, m2)
    de = (m1 - m2)[0]
    expected = rd[0] + KP_MATRIX @ (rd - m2)[0] + kd @ de / TS
    np.testing.assert_allclose(u2[0], expected, rtol=1e-14)


def test_pd_closed_loop_converges_and_tracks():
    """A stable PD controller converges to a constant goal and tracks the trajectory on the exact plant."""
    ctrl = ClarkeController(10.0, T1, TS, k_d=0.02, segments=2)
    assert ctrl.spectral_radius < 1
    goal = np.array([[0.003, -0.01], [-0.004, 0.0]])
    measured = _run(ctrl, np.zeros((2, 2)), _constant(goal, 400))
    np.testing.assert_allclose(measured[-1], goal, atol=1e-14)
    start, desired = _motion()
    ctrl = ClarkeController(10.0, T1, TS, k_d=0.02, segments=2)
    assert np.abs(_run(ctrl, start, desired) - desired[0]).max() < 1e-8


# --- validation ---------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, fragments", [
    (dict(k_p=np.eye(3)), ["k_p must be a scalar or a 2x2 matrix", "(3, 3)"]),
    (dict(k_p=np.nan), ["k_p must be finite", "nan"]),
    (dict(k_d=[0.1, 0.2]), ["k_d must be a scalar or a 2x2 matrix", "(2,)"]),
    (dict(time_constant_s=0.0), ["time_constant_s must be > 0", "0.0"]),
    (dict(sample_time_s=-0.01), ["sample_time_s must be > 0", "-0.01"]),
    (dict(precompensation="feedforward"), ["precompensation must be one of", "'feedforward'"]),
], ids=lambda v: "|".join(v) if isinstance(v, list) else None)
def test_controller_rejects_bad_parameters_naming_them(kwargs, fragments):
    """Bad gains, time constants or pre-compensation modes raise ValidationError naming parameter and value."""
    args = dict(k_p=10.0, time_constant_s=T1, sample_time_s=TS)
    args.update(kwargs)
    with pytest.raises(ValidationError) as info:
        ClarkeController(**args)
    for fragment in fragments:
        assert fragment in str(info.value)


def test_step_with_non_finite_input_raises_naming_the_argument():
    """A NaN measurement makes step raise ValidationError naming measured_position instead of returning NaN."""
    ctrl = ClarkeController(10.0, T1, TS)
    zero = np.zeros((1, 2))
    with pytest.raises(ValidationError, match="measured_position must be finite"):
        ctrl.step(zero, zero, zero, np.array([[np.nan, 0.0]]))
    with pytest.raises(ValidationError, match="desired_velocity must be finite"):
        ctrl.step(zero, np.array([[0.0, np.inf]]), zero, zero)
