"""A constant joint bias of the simulated CAN actuator nodes (setting ``sim_joint_bias_m``, simulators/actuator_sim.py).

The joint is at the PT1 state plus the bias b (tendon slack, friction), and its feedback frames
report that; the command still sets the PT1 target. Driven with a fake monotonic clock on
python-can's virtual bus, as tests/unit/simulators/test_actuator_sim.py does.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from can_support import unpack_feedback
from common.config import Settings, load_service_config
from common.errors import ConfigError, ValidationError
from common.robot import paper_demo
from robot_bridge import clarke_can as cp
from robot_bridge.bus import open_bus
from simulators.actuator_sim import SimulatedActuators

ROBOT = paper_demo()
ROBOT_TOML = Path(__file__).resolve().parents[3] / "common" / "data" / "paper_demo.toml"
BIAS_M = 0.0005                       # +0.5 mm on joint 0 of every segment
LSB_M = 1e-6                          # the feedback frames' resolution
_channel = itertools.count()


@pytest.fixture
def buses():
    """A fresh virtual channel: the simulated nodes' bus, a listener, and a sender standing in for the bridge."""
    channel = f"actuator-sim-bias-{next(_channel)}"
    opened = [open_bus("virtual", channel) for _ in range(3)]
    yield channel, opened
    for bus in opened:
        bus.close()


def _feedback(listener) -> dict[tuple[int, int], float]:
    """The last reported position [m] of every node heard since the last call."""
    out = {}
    while (got := listener.recv(0.0)) is not None:
        kind, *_ = cp.parse_id(got[0].arbitration_id, got[0].is_extended_id)
        if kind == cp.Kind.FEEDBACK:
            s, j, position_m, _, _ = unpack_feedback(got[0])
            out[(s, j)] = position_m
    return out


def _run(robot, channel, bus, listener, sender, bias, t_end_s=0.3):
    """Command segment 0 to a target at t = 0, tick every ms to ``t_end_s``; the sim and the last feedback."""
    sim = SimulatedActuators(robot, replace(Settings(), can_channel=channel, sim_joint_bias_m=bias), bus)
    sim.tick(100.0)
    _feedback(listener)
    target = robot.segments[0].layout.joints_from_clarke([0.003, -0.001])
    for frame in cp.pack_command(0, target, cp.AliveCounters())[0]:
        sender.send(frame)
    for k in range(1, round(t_end_s / 0.001) + 1):
        sim.tick(100.0 + k * 0.001)
    sim.tick(100.0 + t_end_s + 0.01)           # one more feedback round at the end
    return sim, _feedback(listener)


def test_the_feedback_reports_the_pt1_state_plus_the_bias_on_joint_0(buses):
    """Noise-free, bias +0.5 mm on joint 0 of every segment: each node reports its PT1 state plus its bias (to 1 LSB),
    the PT1 state follows the command as without bias, and joint_position_m is the state plus the bias."""
    channel, (bus, listener, sender) = buses
    robot = replace(ROBOT, plant=replace(ROBOT.plant, noise_amplitude_m=0.0))
    sim, heard = _run(robot, channel, bus, listener, sender, (BIAS_M,))
    assert len(heard) == 20
    target = cp.frames.position_m_from_raw(cp.frames.raw_from_position_m(
        robot.segments[0].layout.joints_from_clarke([0.003, -0.001]))[0])
    state = target * (1.0 - math.exp(-0.309 / robot.plant.time_constant_s))  # from straight (0): taken at 1 ms, to 310 ms
    np.testing.assert_allclose(sim.nodes[0].position_m, state, rtol=1e-9, atol=1e-15)
    for s in range(4):
        bias = np.zeros(5)
        bias[0] = BIAS_M
        np.testing.assert_allclose(sim.joint_position_m(s), sim.nodes[s].position_m + bias, rtol=0, atol=1e-15)
        reported = np.array([heard[(s, j)] for j in range(5)])
        np.testing.assert_allclose(reported, sim.nodes[s].position_m + bias, rtol=0, atol=LSB_M)
    assert heard[(1, 0)] == pytest.approx(BIAS_M, abs=LSB_M) and heard[(1, 1)] == 0.0   # segment 1 never commanded


def test_with_noise_a_bias_per_joint_shifts_every_report_by_its_bias_and_nothing_else(buses):
    """Same seed with and without a bias of one value per joint (20): the reports differ by the bias (to 1 LSB), so the
    noise stream and the PT1 states are unchanged."""
    channel, (bus, listener, sender) = buses
    bias = tuple(np.random.default_rng(7).uniform(-0.002, 0.002, 20).round(6))
    plain, heard_plain = _run(ROBOT, channel, bus, listener, sender, ())
    biased, heard_biased = _run(ROBOT, channel, bus, listener, sender, bias)
    for s in range(4):
        np.testing.assert_array_equal(biased.nodes[s].position_m, plain.nodes[s].position_m)
        for j in range(5):
            assert heard_biased[(s, j)] - heard_plain[(s, j)] == pytest.approx(bias[5 * s + j], abs=1.5 * LSB_M)


@pytest.mark.parametrize("value, needle", [
    ("0.02", "|b| <= 0.01 m"), ("nan", "finite"), ("0.001,0.002", "one per joint of the robot (20 = 5 + 5 + 5 + 5)"),
])
def test_a_bad_bias_setting_is_refused_naming_the_setting(value, needle):
    """sim_joint_bias_m out of range, not finite or of the wrong count is a ConfigError naming the setting and its source."""
    with pytest.raises(ConfigError, match="sim_joint_bias_m \\(CLARKE_SIM_JOINT_BIAS_M\\)") as err:
        load_service_config({}, {"CLARKE_SIM_JOINT_BIAS_M": value})
    assert needle in str(err.value)


def test_one_number_in_the_robot_files_services_table_is_the_bias_of_joint_0(tmp_path):
    """[services] sim_joint_bias_m = 0.0005 (one number, as in examples/lab_components/robots/paper_bias.toml) loads."""
    path = tmp_path / "bias.toml"
    path.write_text(ROBOT_TOML.read_text() + "\n[services]\nsim_joint_bias_m = 0.0005\n")
    settings, _ = load_service_config({"robot_file": str(path)}, {})
    assert settings.sim_joint_bias_m == (0.0005,)


def test_the_nodes_refuse_a_bias_of_the_wrong_count_themselves(buses):
    """Built with unchecked settings, SimulatedActuators still refuses a wrong count (ValidationError naming the setting)."""
    channel, (bus, _, _) = buses
    with pytest.raises(ValidationError, match="sim_joint_bias_m"):
        SimulatedActuators(ROBOT, replace(Settings(), can_channel=channel, sim_joint_bias_m=(0.001, 0.002)), bus)
