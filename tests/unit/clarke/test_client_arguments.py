"""clarke.Robot checks its arguments before it touches the network: a ClarkeError naming what was wrong.

No router runs here: every call below must fail (or convert) without opening a session.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import clarke
from clarke.goals import client_goals
from common.config import Settings
from common.errors import ConfigError
from common.robot import paper_demo

ROBOT = paper_demo()      # four segments of five joints each


@pytest.fixture
def robot():
    r = clarke.Robot(ROBOT, Settings(zenoh_connect=("tcp/127.0.0.1:9",)))
    yield r
    assert r._session is None, "an argument error must not open a session"
    r.close()


@pytest.mark.parametrize("kwargs, words", [
    (dict(clarke={4: (0.001, 0.0)}), ["clarke goal", "segment 4 does not exist", "0..3"]),
    (dict(clarke={-1: (0.001, 0.0)}), ["segment -1 does not exist"]),
    (dict(bend={"1": (0.5, 0.0)}), ["bend goal", "segment must be an integer", "'1'"]),
    (dict(arc={True: (1.0, 0.0)}), ["arc goal", "segment must be an integer", "True"]),
    (dict(clarke={1.0: (0.001, 0.0)}), ["segment must be an integer", "1.0"]),
])
def test_a_bad_segment_is_named(robot, kwargs, words):
    with pytest.raises(clarke.ClarkeError) as info:
        robot.goto(**kwargs)
    for word in words:
        assert word in str(info.value), (word, str(info.value))


@pytest.mark.parametrize("kwargs, words", [
    (dict(joints={2: [0.001, -0.001, 0.0]}), ["joints goal of segment 2", "3 values", "segment 2 has 5 joints"]),
    (dict(joints={0: [0.0] * 6}), ["joints goal of segment 0", "6 values", "5 joints"]),
    (dict(clarke={0: (0.001,)}), ["clarke goal of segment 0", "needs 2 values", "re [m], im [m]", "got 1"]),
    (dict(bend={3: (0.5, 0.1, 0.2)}), ["bend goal of segment 3", "phi [rad], theta [rad]", "got 3"]),
    (dict(clarke={0: 0.001}), ["clarke goal of segment 0 must be a sequence of 2 numbers"]),
    (dict(clarke={0: "ab"}), ["must be a sequence"]),
])
def test_the_wrong_number_of_values_is_named(robot, kwargs, words):
    with pytest.raises(clarke.ClarkeError) as info:
        robot.goto(**kwargs)
    for word in words:
        assert word in str(info.value), (word, str(info.value))


@pytest.mark.parametrize("kwargs, words", [
    (dict(clarke={0: (math.nan, 0.0)}), ["clarke goal of segment 0", "re is nan", "finite"]),
    (dict(bend={1: (0.5, math.inf)}), ["bend goal of segment 1", "theta is inf", "finite"]),
    (dict(arc={2: (-math.inf, 0.0)}), ["arc goal of segment 2", "kappa is -inf"]),
    (dict(joints={3: [0.001, np.float64("nan"), 0.0, 0.0, -0.001]}), ["joints goal of segment 3", "joint 2 is nan"]),
    (dict(clarke={0: (0.001, "0")}), ["im must be a number", "'0'"]),
    (dict(clarke={0: (None, 0.0)}), ["re must be a number", "None"]),
    (dict(bend={0: (True, 0.0)}), ["phi must be a number", "True"]),
])
def test_non_finite_or_non_numeric_values_are_named(robot, kwargs, words):
    with pytest.raises(clarke.ClarkeError) as info:
        robot.goto(**kwargs)
    for word in words:
        assert word in str(info.value), (word, str(info.value))


def test_no_goal_two_goals_for_a_segment_and_a_non_mapping_are_refused(robot):
    with pytest.raises(clarke.ClarkeError, match="give at least one goal: clarke=, bend=, arc= or joints="):
        robot.goto()
    with pytest.raises(clarke.ClarkeError, match="segment 1 has more than one goal"):
        robot.goto({1: (0.001, 0.0)}, bend={1: (0.5, 0.0)})
    with pytest.raises(clarke.ClarkeError, match="clarke must be a mapping segment -> values"):
        robot.goto([(0, 0.001, 0.0)])


def test_joints_that_do_not_sum_to_zero_are_refused_in_the_clients_words(robot):
    with pytest.raises(clarke.ClarkeError) as info:
        robot.goto(joints={0: [0.001, 0.0, 0.0, 0.0, 0.0]})
    text = str(info.value)
    assert "joints for segment 0" in text and "sum to 0.001 m" in text and "project=True" in text
    assert "--" not in text, "the client's message names no command-line flag"


def test_every_form_converts_as_clarke_goto_converts_it():
    """The same goals in every form as test_services' clarke goto: Clarke coordinates [m] by eqs. (5), (9), (12)."""
    said = []
    joints = ROBOT.segments[3].layout.joints_from_clarke(np.array([0.002, -0.001]))
    goals = client_goals(ROBOT, {0: (0.01, 0.004)}, bend={1: (1.2, 2.0)}, arc={2: (10.0, -1.0)},
                         joints={3: joints.tolist()}, say=said.append)
    d1, l2, d2 = ROBOT.segments[1].reference_distance_m, ROBOT.segments[2].length_m, ROBOT.segments[2].reference_distance_m
    np.testing.assert_allclose(goals[0], [0.01, 0.004])
    np.testing.assert_allclose(goals[1], [1.2 * d1 * np.cos(2.0), 1.2 * d1 * np.sin(2.0)])
    np.testing.assert_allclose(goals[2], [10.0 * d2 * l2 * np.cos(-1.0), 10.0 * d2 * l2 * np.sin(-1.0)])
    np.testing.assert_allclose(goals[3], [0.002, -0.001], atol=1e-15)
    assert said == []


@pytest.mark.parametrize("call, words", [
    (lambda r: r.subscribe("measurd", print), ["kind must be one of", "measured", "stats", "'measurd'"]),
    (lambda r: r.subscribe("measured", print, segment=9), ["subscribe('measured')", "segment 9 does not exist"]),
    (lambda r: r.subscribe("goal", "not a function"), ["callback must be callable", "str"]),
    (lambda r: r.wait_settled(), ["no motion to wait for", "goto() first"]),
    (lambda r: r.send_goals({0: [0.001, 0.0]}, timeout_s=math.nan), ["timeout_s", "nan"]),
    (lambda r: r.send_goals({0: [0.001, 0.0]}, timeout_s=0), ["timeout_s", "> 0"]),
])
def test_other_arguments_are_checked_before_the_session_opens(robot, call, words):
    with pytest.raises(clarke.ClarkeError) as info:
        call(robot)
    for word in words:
        assert word in str(info.value), (word, str(info.value))


def test_wait_settled_checks_its_tolerance_and_samples(robot):
    robot._motion = ({0: [0.001, 0.0]}, 0)      # as after an accepted goto
    with pytest.raises(clarke.ClarkeError, match="tolerance_m must be a finite number of metres > 0, got nan"):
        robot.wait_settled(tolerance_m=math.nan)
    with pytest.raises(clarke.ClarkeError, match="samples must be an integer >= 1, got 0"):
        robot.wait_settled(samples=0)
    with pytest.raises(clarke.ClarkeError, match="timeout_s must be a finite number of seconds >= 0, got -1"):
        robot.wait_settled(timeout_s=-1)


def test_state_and_wait_settled_need_the_watch():
    r = clarke.Robot(ROBOT, Settings(), watch=False)
    with pytest.raises(clarke.ClarkeError, match="watch=True"):
        r.state()
    r._motion = ({0: [0.001, 0.0]}, 0)
    with pytest.raises(clarke.ClarkeError, match="watch=True"):
        r.wait_settled()


@pytest.mark.parametrize("kwargs, words", [
    (dict(endpoint="nonsense"), ["nonsense"]),
    (dict(robot="a/b"), ["robot", "a/b"]),
    (dict(settings={"stats_period_s": "soon"}), ["stats_period_s", "soon"]),
    (dict(settings={"no_such_setting": 1}), ["no_such_setting"]),
    (dict(settings=42), ["settings must be a Settings or a mapping", "int"]),
    (dict(security="maybe"), ["security", "maybe"]),
])
def test_connect_refuses_bad_settings_before_it_opens_anything(kwargs, words, monkeypatch):
    for name in [k for k in __import__("os").environ if k.startswith("CLARKE_")]:
        monkeypatch.delenv(name)
    with pytest.raises(clarke.ClarkeError) as info:
        clarke.connect(**kwargs)
    for word in words:
        assert word in str(info.value), (word, str(info.value))


def test_connect_with_credentials_turns_the_security_profile_on(tmp_path, monkeypatch):
    """credentials= is the security profile's user file: security on, and a file that is not private is refused."""
    for name in [k for k in __import__("os").environ if k.startswith("CLARKE_")]:
        monkeypatch.delenv(name)
    cred = tmp_path / "operator.cred"
    cred.write_text("operator:secret\n")
    cred.chmod(0o644)
    with pytest.raises(ConfigError) as info:
        clarke.connect(endpoint="tcp/127.0.0.1:9", credentials=str(cred))
    assert str(cred) in str(info.value)


def _no_open(monkeypatch):
    """connect() without a network: the Robot it builds is returned unopened."""
    monkeypatch.setattr(clarke.Robot, "open", lambda self: self)
    for name in [k for k in __import__("os").environ if k.startswith("CLARKE_")]:
        monkeypatch.delenv(name)


def test_connect_layers_its_arguments_over_the_environment_and_a_mapping(monkeypatch):
    _no_open(monkeypatch)
    monkeypatch.setenv("CLARKE_STATS_PERIOD_S", "0.3")
    monkeypatch.setenv("CLARKE_ZENOH_CONNECT", "tcp/127.0.0.1:7001")
    r = clarke.connect(robot="lab", settings={"max_age_s": 0.2})
    assert r.name == "lab" and r.settings.stats_period_s == 0.3 and r.settings.max_age_s == 0.2
    assert r.settings.zenoh_connect == ("tcp/127.0.0.1:7001",)           # the environment's endpoint
    r = clarke.connect(endpoint=["tcp/127.0.0.1:7002", "tcp/127.0.0.1:7003"], segments="1-2")
    assert r.settings.zenoh_connect == ("tcp/127.0.0.1:7002", "tcp/127.0.0.1:7003") and r.name == "demo"
    assert r.settings.segment_indices(4) == [1, 2] and not r.settings.zenoh_multicast_scouting


def test_connect_takes_a_settings_object_as_it_is(monkeypatch):
    _no_open(monkeypatch)
    monkeypatch.setenv("CLARKE_STATS_PERIOD_S", "0.3")
    given = Settings(zenoh_connect=("tcp/127.0.0.1:7004",), stats_period_s=2.0)
    r = clarke.connect(settings=given)
    assert r.settings == given                      # the environment does not reach into a Settings
    r = clarke.connect(settings=given, endpoint="tcp/127.0.0.1:7005")
    assert r.settings.zenoh_connect == ("tcp/127.0.0.1:7005",) and r.settings.stats_period_s == 2.0


def test_credentials_imply_the_security_profile(tmp_path, monkeypatch):
    _no_open(monkeypatch)
    cred = tmp_path / "operator.cred"
    cred.write_text("operator:secret\n")
    cred.chmod(0o600)
    r = clarke.connect(credentials=str(cred))
    assert r.settings.security == "on" and r.settings.security_credentials_file == str(cred)
    assert clarke.connect(credentials=str(cred), security="off").settings.security == "off"
    from services.session import zenoh_config
    conf = str(zenoh_config(r.settings, r.role, r.name))
    assert '"operator"' in conf and "client" in conf
