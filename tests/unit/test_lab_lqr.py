"""lab_components' LQR (examples/lab_components, issue 21 section 6) and the offline feedback delay it is measured with.

The package is not part of the project: it is imported here from its folder on sys.path, as a
lab's checkout would be, never by the project's code.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from common.actuator import joint_bias_from_spec
from common.components import build_controllers, controller_context, desired, load_controller_class
from common.errors import ConfigError
from common.robot import load_robot
from common.simulation import plan_demo_motion, simulate

LAB = Path(__file__).resolve().parents[2] / "examples" / "lab_components"
LQR = "lab_components.lqr:LqrController"
ROBOT_FILE = LAB / "robots" / "paper_delay20ms.toml"
DELAY_S = 0.02


pytestmark = pytest.mark.usefixtures("lab_on_path")     # examples/lab_components importable (tests/conftest.py)


@pytest.fixture(scope="module")
def robot():
    return load_robot(None)


def _lqr(robot, **params):
    from lab_components.lqr import LqrController

    return LqrController(controller_context(robot, 0), **params)


@pytest.mark.parametrize("delay_s", [0.0, 0.01, 0.02, 0.05])
def test_the_riccati_solution_is_stabilizing_and_solves_the_equation(robot, delay_s):
    """The iterated P solves the discrete Riccati equation, and A - BK has every eigenvalue inside the unit circle."""
    c = _lqr(robot, feedback_delay_s=delay_s)
    A, B, Q, P, K = c.A, c.B, c.Q, c.P, c.K
    R = np.array([[0.01]])
    assert A.shape == (c.delay_samples + 2,) * 2 and c.delay_samples == round(delay_s / 0.01)
    residual = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) - P
    assert np.abs(residual).max() <= 1e-8 * np.abs(P).max()
    assert np.all(np.linalg.eigvalsh(P) > 0)
    assert np.abs(np.linalg.eigvals(A - B @ K)).max() < 1.0


def test_the_augmented_plant_is_the_pt1_with_the_delay_and_the_integral(robot):
    """z = (e_{k-2}, w_{k-2}, w_{k-1}, sigma): the error moves by a e - b w_{k-2}, the commands shift in, sigma sums Ts e."""
    from lab_components.lqr import augmented_plant

    a = np.exp(-0.01 / 0.2)
    A, B = augmented_plant(a, 1 - a, 0.01, 2)
    z = np.array([1.0, 2.0, 3.0, 4.0])
    assert np.allclose(A @ z + B[:, 0] * 5.0, [a - (1 - a) * 2.0, 3.0, 5.0, 4.0 + 0.01])


@pytest.mark.parametrize("params, name", [
    ({"q_position": 0.0}, "q_position"), ({"q_integral": -1.0}, "q_integral"),
    ({"r_command": float("nan")}, "r_command"), ({"feedback_delay_s": -0.01}, "feedback_delay_s"),
    ({"feedback_delay_s": 2.0}, "feedback_delay_s"), ({"max_iterations": 0}, "max_iterations"),
    ({"max_iterations": 3}, "max_iterations"),
])
def test_bad_parameters_are_refused_naming_the_parameter(robot, params, name):
    with pytest.raises(ValueError, match=name):
        _lqr(robot, **params)


def test_it_is_loaded_by_name_and_runs_through_the_hosts_interface(robot):
    """common.components loads "lab_components.lqr:LqrController", checks its parameters, builds it; step returns two floats."""
    cls = load_controller_class(LQR)
    hosted = build_controllers(dataclasses.replace(robot, controller={"component": LQR, "feedback_delay_s": DELAY_S}))
    assert set(hosted) == {0, 1, 2, 3} and all(isinstance(h.component, cls) for h in hosted.values())
    with pytest.raises(ConfigError, match="r_command must be float"):
        build_controllers(dataclasses.replace(robot, controller={"component": LQR, "r_command": "fast"}))
    with pytest.raises(ConfigError, match="q_integral"):
        build_controllers(dataclasses.replace(robot, controller={"component": LQR, "q_integral": 0.0}))
    c = hosted[0].component
    c.reset()
    u = c.step(desired((0.001, 0.0), (0.0, 0.0), (0.0, 0.0)), (0.0, 0.0), 0.0)
    assert type(u) is tuple and len(u) == 2 and all(type(x) is float for x in u)
    assert u[0] > 0.001 and u[1] == 0.0            # a positive error pushes the command beyond the target


def test_at_rest_on_target_the_command_is_the_target(robot):
    """With the measurement on a still desired position the feedback is zero: the command is the position itself."""
    c = _lqr(robot, feedback_delay_s=DELAY_S)
    for _ in range(20):
        u = c.step(desired((0.002, -0.001), (0.0, 0.0), (0.0, 0.0)), (0.002, -0.001), 0.0)
    assert u == pytest.approx((0.002, -0.001), abs=1e-15)


def test_a_constant_bias_leaves_no_steady_state_error_where_p_leaves_one(robot):
    """The plant model with a constant input bias (friction, slack): the integral state takes it out, P keeps bias/(1+k_p)."""
    from lab_components.lqr import LqrController

    ctx = controller_context(robot, 0)
    a = np.exp(-ctx.sample_time_s / ctx.plant_time_constant_s)
    bias, goal = -0.0005, np.array([0.002, 0.001])
    finals = {}
    for name, ctl in (("lqr", LqrController(ctx, feedback_delay_s=DELAY_S)),
                      ("p", load_controller_class("p")(ctx, k_p=10.0))):
        x, readings = np.zeros(2), [np.zeros(2)] * 3
        for _ in range(1500):
            readings = readings[1:] + [x.copy()]                 # delayed by two samples
            u = np.array(ctl.step(desired(tuple(goal), (0.0, 0.0), (0.0, 0.0)), tuple(readings[0]), 0.0))
            x = a * x + (1 - a) * (u + bias)
        finals[name] = np.abs(goal - x).max()
    assert finals["lqr"] < 1e-9
    assert finals["p"] == pytest.approx(abs(bias) / 11.0, rel=1e-3)


def test_the_offline_feedback_delay_shifts_the_measurements_by_whole_samples(robot):
    """Open loop, same seed: a delay of k samples gives the readings of no delay k samples later (the first one held before)."""
    motion = plan_demo_motion(robot, 3)
    base = simulate(robot, motion, 3, closed_loop=False, settle_s=0.2)
    for k in (1, 2, 5):
        late = simulate(robot, motion, 3, closed_loop=False, settle_s=0.2, feedback_delay_s=k * 0.01)
        assert np.array_equal(late.measured_position[k:], base.measured_position[:-k])
        assert np.array_equal(late.measured_position[:k], np.repeat(base.measured_position[:1], k, axis=0))
        for s in range(len(robot.segments)):
            assert np.array_equal(late.measured_joints[s][k:], base.measured_joints[s][:-k])
            assert np.array_equal(late.true_joints[s], base.true_joints[s])       # the plant is the same
    with pytest.raises(ValueError, match="feedback_delay_s"):
        simulate(robot, motion, 3, closed_loop=False, settle_s=0.2, feedback_delay_s=-0.01)


def _true_rms(result) -> float:
    """The pooled RMS [m] over the motion window and all joints of the noise-free plant against the desired joints
    (summary.json's ``closed_loop_true``, pooled over segments)."""
    window = result.time_s <= result.motion.trajectory.end_time_s
    errors = [result.true_joints[s][window] - seg.layout.joints_from_clarke(result.desired_position[window, s])
              for s, seg in enumerate(result.robot.segments)]
    return float(np.sqrt(np.mean(np.concatenate([e.ravel() for e in errors]) ** 2)))


@pytest.mark.parametrize("seed", [0, 1])
def test_offline_with_20ms_feedback_delay_the_lqr_tracks_better_than_p(seed):
    """Paper robot, 20 ms feedback delay: the LQR's noise-free tracking RMS is below half of P's (measured: 0.37 and 0.39 of it)."""
    robot = load_robot(ROBOT_FILE)
    motion = plan_demo_motion(robot, seed)
    lqr = _true_rms(simulate(robot, motion, seed, feedback_delay_s=DELAY_S))
    p = _true_rms(simulate(robot, motion, seed, feedback_delay_s=DELAY_S, controller="p"))
    assert lqr < 0.5 * p, (lqr, p)


def _final_errors(result) -> tuple[np.ndarray, np.ndarray]:
    """Per segment the final error [m] over the last 0.5 s (summary.json's window) of the measured Clarke coordinates
    against the goal (inf-norm), and summary.json's ``final_m`` of the measured joints."""
    tail = result.time_s >= result.time_s[-1] - 0.5
    clarke, joints = [], []
    for s, seg in enumerate(result.robot.segments):
        goal = result.motion.goals[s]
        clarke.append(np.abs(result.measured_position[tail, s].mean(axis=0) - goal).max())
        joints.append(np.abs(result.measured_joints[s][tail].mean(axis=0) - seg.layout.joints_from_clarke(goal)).max())
    return np.array(clarke), np.array(joints)


def test_offline_under_a_constant_joint_bias_the_lqr_leaves_a_fifth_of_ps_final_error():
    """Paper robot, seed 0, +0.5 mm on joint 0 of every segment (clarke simulate --joint-bias-m 0.0005), LQR with its
    defaults: P keeps E b / (1 + k_p) = 0.2 mm / 11 of the Clarke coordinates (measured 0.017-0.019 mm), the LQR's
    integral takes it out (measured 0.0004-0.0014 mm, below 0.2 x P's on every segment). In the joints both keep
    (I - DE) b, 0.29-0.31 mm that no controller on the manifold sees; the LQR's final_m is P's less P's share."""
    robot = load_robot(None)
    motion = plan_demo_motion(robot, 0)
    bias = joint_bias_from_spec([seg.n for seg in robot.segments], 0.0005)
    runs = {name: _final_errors(simulate(robot, motion, 0, controller=name, joint_bias_m=bias)) for name in ("p", LQR)}
    (p_clarke, p_joints), (lqr_clarke, lqr_joints) = runs["p"], runs[LQR]
    share = 0.0002 / 11.0                                     # E b / (1 + k_p) [m]
    assert np.all(np.abs(p_clarke - share) < 0.25 * share), p_clarke
    assert np.all(lqr_clarke < 0.2 * p_clarke), (lqr_clarke, p_clarke)
    assert np.all(lqr_joints > 0.29e-3) and np.all(p_joints - lqr_joints > 0.5 * share), (p_joints, lqr_joints)
