"""Robot files: the shipped paper demo, validation of every key, round trips (common/robot.py)."""

import copy
import math

import numpy as np
import pytest

from common.errors import ConfigError
from common.layout import symmetric_angles
from common.robot import (FrameworkParams, PlantParams, RobotConfig, load_robot, make_segment, paper_demo,
                          robot_from_dict)


def _demo_dict():
    return copy.deepcopy(paper_demo().to_dict())


def _raises_config_error(data, *fragments):
    with pytest.raises(ConfigError) as info:
        robot_from_dict(data)
    for fragment in fragments:
        assert fragment in str(info.value)
    return info.value


# --- the shipped demo ---------------------------------------------------------------------------

def test_paper_demo_has_table_i_values():
    """The shipped paper_demo.toml gives Table I: phi_max = 2pi/3, theta_max = pi, 10 mm/s, 10 mm/s^2, k_p = 10."""
    robot = paper_demo()
    fw = robot.framework
    assert fw.phi_max_rad == pytest.approx(2 * math.pi / 3, rel=1e-15)
    assert fw.theta_max_rad == pytest.approx(math.pi, rel=1e-15)
    assert (fw.v_max_m_s, fw.a_max_m_s2, fw.k_p, fw.k_d_s) == (0.01, 0.01, 10.0, 0.0)
    assert (fw.sample_time_s, fw.trajectory_mode, fw.t_user_s) == (0.01, "paper", 0.0)
    assert (robot.plant.time_constant_s, robot.plant.noise_amplitude_m) == (0.2, 1e-4)
    assert robot.name == "demo"


def test_paper_demo_has_four_segments_of_five_symmetric_joints():
    """Sec. VI: four identical segments, n = 5, l = 70 mm, d = 10 mm, psi = 2 pi (i-1)/5."""
    robot = paper_demo()
    assert len(robot.segments) == 4
    for i, seg in enumerate(robot.segments):
        assert seg.index == i
        assert (seg.n, seg.length_m, seg.reference_distance_m) == (5, 0.07, 0.01)
        assert seg.distance_m == (0.01,) * 5
        np.testing.assert_allclose(seg.psi_rad, symmetric_angles(5), rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.diff(seg.psi_rad), 2 * np.pi / 5, rtol=1e-14)
    assert len(robot.layouts) == 4 and robot.layouts[2] is robot.segments[2].layout


def test_load_robot_default_equals_paper_demo():
    """load_robot(None) loads the shipped file, equal to paper_demo() with its four segments."""
    assert load_robot(None).to_dict() == paper_demo().to_dict()


# --- segment count ------------------------------------------------------------------------------

def test_with_segment_count_truncates_and_repeats_the_last_segment():
    """with_segment_count(2) keeps the first two segments; (6) repeats the last one with indices 4, 5."""
    data = _demo_dict()
    data["segments"][-1] = {"n": 7, "length_m": 0.05, "distance_m": 0.012}
    robot = robot_from_dict(data)
    assert len(robot.with_segment_count(2).segments) == 2
    six = robot.with_segment_count(6)
    assert [s.index for s in six.segments] == [0, 1, 2, 3, 4, 5]
    for seg in six.segments[3:]:
        assert (seg.n, seg.length_m) == (7, 0.05)
        assert seg.reference_distance_m == pytest.approx(0.012, rel=1e-15)
        assert seg.to_dict() == robot.segments[3].to_dict()
    assert six.framework == robot.framework and six.plant == robot.plant
    assert len(paper_demo(1).segments) == 1 and len(paper_demo(9).segments) == 9


@pytest.mark.parametrize("count", [0, -1, 2.0, True, "3"])
def test_with_segment_count_rejects_non_positive_or_non_integer(count):
    """with_segment_count raises ConfigError naming segments and the bad count."""
    with pytest.raises(ConfigError, match=f"segments must be a positive integer, got {count!r}"):
        paper_demo().with_segment_count(count)


# --- round trip ----------------------------------------------------------------------------------

def test_to_dict_round_trips_through_robot_from_dict():
    """robot_from_dict(cfg.to_dict()) rebuilds the same robot, layouts included."""
    robot = paper_demo()
    again = robot_from_dict(robot.to_dict())
    assert again.to_dict() == robot.to_dict()
    assert again.framework == robot.framework and again.plant == robot.plant
    for a, b in zip(again.layouts, robot.layouts):
        np.testing.assert_array_equal(a.decoder, b.decoder)


def test_custom_robot_round_trip_keeps_psi_and_per_joint_distances():
    """A robot with explicit psi, per-joint distances and non-default parameters survives to_dict -> robot_from_dict."""
    data = {
        "robot": {"name": "lab-arm_2"},
        "framework": {"v_max_m_s": 0.02, "trajectory_mode": "exact", "k_d_s": 0.01, "t_user_s": 1.5},
        "plant": {"time_constant_s": 0.1, "noise_amplitude_m": 0.0},
        "segments": [
            {"n": 4, "length_m": 0.1, "distance_m": [0.01, 0.012, 0.01, 0.008], "psi_rad": [0.0, 1.5, 3.0, 4.6]},
            {"n": 3, "length_m": 0.05},
        ],
    }
    robot = robot_from_dict(data)
    assert robot.segments[0].psi_rad == (0.0, 1.5, 3.0, 4.6)
    assert robot.segments[0].distance_m == (0.01, 0.012, 0.01, 0.008)
    assert robot.segments[1].distance_m == (0.01,) * 3
    assert robot.framework.trajectory_mode == "exact" and robot.framework.v_max_m_s == 0.02
    assert robot.framework.a_max_m_s2 == FrameworkParams().a_max_m_s2
    again = robot_from_dict(robot.to_dict())
    assert again.to_dict() == robot.to_dict()
    np.testing.assert_array_equal(again.layouts[0].encoder, robot.layouts[0].encoder)


def test_load_robot_reads_a_toml_file(tmp_path):
    """load_robot(path) parses a TOML robot file; missing sections take the Table I defaults."""
    path = tmp_path / "r.toml"
    path.write_text('[robot]\nname = "bench"\n\n[[segments]]\nn = 6\nlength_m = 0.08\n')
    robot = load_robot(path)
    assert robot.name == "bench" and robot.segments[0].n == 6
    assert robot.framework == FrameworkParams() and robot.plant == PlantParams()


def test_load_robot_reports_unreadable_and_invalid_files(tmp_path):
    """A missing file or invalid TOML raises ConfigError naming the path."""
    with pytest.raises(ConfigError, match="cannot read robot file .*nope.toml"):
        load_robot(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[framework\nk_p = ")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_robot(bad)


# --- validation ----------------------------------------------------------------------------------

@pytest.mark.parametrize("section, key", [("framework", "v_maxx_m_s"), ("plant", "tau_s"), ("framework", "kp")])
def test_unknown_key_in_a_section_is_named(section, key):
    """A typo in [framework] or [plant] raises ConfigError naming the unknown key and the section."""
    data = _demo_dict()
    data[section][key] = 1.0
    _raises_config_error(data, key, f"[{section}]")


def test_unknown_segment_key_and_unknown_section_are_named():
    """Unknown keys in a [[segments]] table and unknown top-level sections raise ConfigError naming them."""
    data = _demo_dict()
    data["segments"][2]["lenght_m"] = 0.07
    _raises_config_error(data, "segment 2", "lenght_m")
    data = _demo_dict()
    data["controller"] = {}
    _raises_config_error(data, "unknown section", "controller")


@pytest.mark.parametrize("key, value", [
    ("phi_max_rad", 0.0), ("phi_max_rad", -1.0), ("v_max_m_s", 0.0), ("v_max_m_s", float("nan")),
    ("a_max_m_s2", -0.01), ("a_max_m_s2", float("inf")), ("sample_time_s", 0), ("sample_time_s", "10ms"),
    ("theta_max_rad", -0.1), ("t_user_s", -1.0), ("k_d_s", -0.01), ("k_d_s", float("nan")),
    ("k_p", float("inf")), ("k_p", "10"), ("trajectory_mode", "fast"), ("trajectory_mode", 1),
])
def test_bad_framework_value_raises_config_error_naming_key_and_value(key, value):
    """Each bad [framework] value raises ConfigError naming framework.<key> and the value."""
    data = _demo_dict()
    data["framework"][key] = value
    _raises_config_error(data, f"framework.{key}", repr(value))


@pytest.mark.parametrize("key, value", [("time_constant_s", 0.0), ("time_constant_s", -0.2),
                                        ("time_constant_s", float("nan")), ("noise_amplitude_m", -1e-4)])
def test_bad_plant_value_raises_config_error_naming_key(key, value):
    """A non-positive time constant or negative noise amplitude raises ConfigError naming the plant key."""
    data = _demo_dict()
    data["plant"][key] = value
    _raises_config_error(data, f"plant.{key}" if key == "time_constant_s" else key, "plant")


def test_non_numeric_plant_value_raises_config_error():
    """plant.time_constant_s = "0.2" (a string) raises ConfigError naming the key."""
    data = _demo_dict()
    data["plant"]["time_constant_s"] = "0.2"
    _raises_config_error(data, "time_constant_s")


@pytest.mark.parametrize("key", ["noise_amplitude_m", "time_constant_s"])
def test_infinite_plant_value_raises_config_error(key):
    """plant.<key> = inf raises ConfigError naming the key, as every framework value does."""
    data = _demo_dict()
    data["plant"][key] = float("inf")
    _raises_config_error(data, key)


@pytest.mark.parametrize("section, key", [("framework", "k_p"), ("framework", "v_max_m_s"),
                                          ("plant", "time_constant_s")])
def test_boolean_value_is_rejected(section, key):
    """A TOML boolean where a number is expected raises ConfigError naming the key."""
    data = _demo_dict()
    data[section][key] = True
    _raises_config_error(data, key)


@pytest.mark.parametrize("segment, fragments", [
    ({"n": 2, "length_m": 0.07}, ["segment 1: n must be an integer >= 3", "got 2"]),
    ({"n": 5.0, "length_m": 0.07}, ["segment 1: n must be an integer >= 3", "5.0"]),
    ({"n": True, "length_m": 0.07}, ["segment 1: n must be an integer >= 3", "True"]),
    ({"n": 5, "length_m": 0.0}, ["segment 1: length_m must be > 0", "0.0"]),
    ({"n": 5, "length_m": "70mm"}, ["segment 1: length_m must be > 0", "'70mm'"]),
    ({"n": 5, "length_m": float("nan")}, ["segment 1: length_m must be > 0", "nan"]),
    ({"n": 5, "length_m": 0.07, "distance_m": -0.01}, ["segment 1: distance_m must be > 0", "-0.01"]),
    ({"n": 3, "length_m": 0.07, "distance_m": [0.01, 0.01]}, ["segment 1: distance_m", "[0.01, 0.01]"]),
    ({"n": 4, "length_m": 0.07, "psi_rad": [0.0, math.pi, 0.0, math.pi]}, ["segment 1: ", "rank < 2", "psi="]),
    ({"n": 3, "length_m": 0.07, "psi_rad": [0.0, 1.0, float("nan")]}, ["segment 1: psi must be finite", "nan"]),
    ({"length_m": 0.07}, ["segment 1: n and length_m are required"]),
], ids=lambda v: "|".join(v) if isinstance(v, list) else None)
def test_bad_segment_raises_config_error_naming_segment_key_and_value(segment, fragments):
    """A bad [[segments]] entry raises ConfigError naming the segment index, the parameter and the value."""
    data = _demo_dict()
    data["segments"][1] = segment
    _raises_config_error(data, *fragments)


def test_psi_count_different_from_n_is_reported_as_psi_rad():
    """A segment with n = 5 but four psi_rad angles raises ConfigError naming psi_rad."""
    data = _demo_dict()
    data["segments"][0] = {"n": 5, "length_m": 0.07, "distance_m": 0.01, "psi_rad": [0.0, 1.5, 3.0, 4.5]}
    _raises_config_error(data, "psi_rad")


@pytest.mark.parametrize("name", ["", "a/b", "a*", "wh?", "$x", "a#b", "two words", 7])
def test_bad_robot_name_raises_config_error(name):
    """A robot name that is not one key chunk raises ConfigError naming robot.name and the value."""
    data = _demo_dict()
    data["robot"]["name"] = name
    _raises_config_error(data, "robot.name", repr(name))


def test_missing_segments_and_non_table_sections_raise_config_error():
    """No [[segments]] or a section that is not a table raises ConfigError saying so."""
    data = _demo_dict()
    del data["segments"]
    _raises_config_error(data, "at least one [[segments]]")
    data = _demo_dict()
    data["segments"] = []
    _raises_config_error(data, "at least one [[segments]]")
    data = _demo_dict()
    data["framework"] = 3
    _raises_config_error(data, "[framework] must be a table")


def test_make_segment_errors_name_the_segment_index():
    """make_segment prefixes its errors with the segment index it was given."""
    with pytest.raises(ConfigError, match="segment 7: n must be an integer >= 3, got 1"):
        make_segment(7, 1, 0.07)
    seg = make_segment(3, 4, 0.07, distance_m=0.02)
    assert (seg.index, seg.reference_distance_m) == (3, 0.02)


def test_source_name_prefixes_config_errors():
    """robot_from_dict names its source (file path) in every error."""
    with pytest.raises(ConfigError, match="^my.toml: "):
        robot_from_dict({"segments": []}, source="my.toml")


def test_robot_config_defaults_are_table_i():
    """FrameworkParams() and PlantParams() defaults are Table I and Sec. VI values."""
    robot = RobotConfig("x", (make_segment(0, 5, 0.07),))
    assert robot.framework.k_p == 10.0 and robot.framework.phi_max_rad == pytest.approx(2 * math.pi / 3)
    assert robot.plant == PlantParams(0.2, 1e-4)


# --- everything refused before a service starts (issue 9, finding 6) ---------------------------

from common.config import (Settings, check_endpoint, check_settings_for_robot, load_service_config,  # noqa: E402
                           load_settings, parse_nodes)
from robot_bridge.clarke_can import POSITION_MAX_M, check_robot_fits_protocol  # noqa: E402
from services import session_errors  # noqa: E402


@pytest.mark.parametrize("value", [5, "demo", [1, 2]])
def test_robot_section_must_be_a_table(value):
    """`robot = 5` (or any non-table) raises ConfigError naming [robot], not an AttributeError."""
    data = _demo_dict()
    data["robot"] = value
    _raises_config_error(data, "[robot] must be a table")


def test_unknown_key_in_robot_section_is_named():
    """[robot] holds only name: another key raises ConfigError naming it, as in every other table."""
    data = _demo_dict()
    data["robot"]["colour"] = "red"
    _raises_config_error(data, "[robot]", "colour")


@pytest.mark.parametrize("value", [5, [1, 2], {"n": 5, "length_m": 0.07}, [{"n": 5, "length_m": 0.07}, 3]])
def test_segments_must_be_an_array_of_tables(value):
    """`segments = 5`, an array of numbers or a single [segments] table raise ConfigError naming segments."""
    data = _demo_dict()
    data["segments"] = value
    _raises_config_error(data, "segments must be an array of tables")


@pytest.mark.parametrize("key, value", [("phi_max_rad", 100.0), ("phi_max_rad", 2 * math.pi + 1e-6),
                                        ("theta_max_rad", math.pi + 1e-6), ("sample_time_s", 1.5),
                                        ("sample_time_s", 1e-5)])
def test_framework_values_beyond_their_sane_range_are_refused(key, value):
    """phi_max_rad > 2 pi, theta_max_rad > pi and sample_time_s outside [1e-4, 1] s raise ConfigError naming the key."""
    data = _demo_dict()
    data["framework"][key] = value
    _raises_config_error(data, f"framework.{key}", repr(value))


def test_framework_range_bounds_are_accepted():
    """The bounds themselves are allowed: phi_max_rad = 2 pi, theta_max_rad = pi, sample_time_s = 1 s and 1e-4 s."""
    for key, value in (("phi_max_rad", 2 * math.pi), ("theta_max_rad", math.pi), ("sample_time_s", 1.0),
                       ("sample_time_s", 1e-4)):
        data = _demo_dict()
        data["framework"][key] = value
        assert getattr(robot_from_dict(data).framework, key) == value


def _robot_with(segment0=None, segments=None, phi_max_rad=None):
    data = _demo_dict()
    if segment0 is not None:
        data["segments"][0] = segment0
    if segments is not None:
        data["segments"] = [copy.deepcopy(data["segments"][0]) for _ in range(segments)]
    if phi_max_rad is not None:
        data["framework"]["phi_max_rad"] = phi_max_rad
    return robot_from_dict(data)


def test_the_paper_robot_fits_the_can_protocol():
    """Four segments of five joints at 10 mm and phi_max = 2 pi / 3: 20.9 mm reach, within the 32.767 mm of int16."""
    check_robot_fits_protocol(paper_demo())


@pytest.mark.parametrize("robot, fragments", [
    (lambda: _robot_with(segment0={"n": 17, "length_m": 0.07}), ["segment 0", "16 joints", "n = 17"]),
    (lambda: _robot_with(segments=17), ["16 segments", "got 17"]),
    (lambda: _robot_with(segment0={"n": 5, "length_m": 0.07, "distance_m": 0.02}),
     ["segment 0 joint 0", "distance_m", "phi_max_rad", "41.888 mm", "32.767 mm", "15.645 mm"]),
    (lambda: _robot_with(segment0={"n": 5, "length_m": 0.07, "distance_m": [0.01, 0.01, 0.016, 0.01, 0.01]}),
     ["segment 0 joint 2", "0.016 m"]),
    (lambda: _robot_with(phi_max_rad=4.0), ["segment 0 joint 0", "40.000 mm", "phi_max_rad <= 3.2767 rad"]),
], ids=["n-17", "17-segments", "distance-0.02", "one-joint-too-far", "phi_max-4"])
def test_a_robot_the_can_frames_cannot_carry_is_refused(robot, fragments):
    """n > 16, more than 16 segments, or a joint reach d_i * phi_max beyond int16 at 1 um raise ConfigError naming segment, joint and limit."""
    with pytest.raises(ConfigError) as info:
        check_robot_fits_protocol(robot())
    for fragment in fragments:
        assert fragment in str(info.value)


def test_a_joint_reach_exactly_at_the_int16_limit_fits():
    """d_i * phi_max = 32.767 mm is representable and accepted."""
    phi_max = 2 * math.pi / 3
    check_robot_fits_protocol(_robot_with(segment0={"n": 5, "length_m": 0.07,
                                                    "distance_m": POSITION_MAX_M / phi_max}))


def _env_error(environ: dict, *fragments):
    with pytest.raises(ConfigError) as info:
        load_service_config({}, environ)
    message = str(info.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message, message
    return message


@pytest.mark.parametrize("var, value, fragments", [
    ("CLARKE_MAX_AGE_S", "inf", ["max_age_s (CLARKE_MAX_AGE_S) must be a finite number in (0, 60], got inf"]),
    ("CLARKE_SAMPLE_TIME_S", "inf", ["sample_time_s (CLARKE_SAMPLE_TIME_S)", "[0.0001, 1]"]),
    ("CLARKE_SAMPLE_TIME_S", "1e-6", ["sample_time_s"]),
    ("CLARKE_STATS_PERIOD_S", "1e12", ["stats_period_s", "3600"]),
    ("CLARKE_PLANNER_LEAD_S", "-0.1", ["planner_lead_s", "[0, 10]"]),
    ("CLARKE_SIM_DELAY_S", "-0.1", ["sim_delay_s", "[0, 1]"]),
    ("CLARKE_SIM_DELAY_S", "1e9", ["sim_delay_s"]),
    ("CLARKE_SIM_FEEDBACK_PERIOD_S", "-0.01", ["sim_feedback_period_s"]),
    ("CLARKE_COMMAND_TIMEOUT_S", "61", ["command_timeout_s", "(0, 60]"]),
    ("CLARKE_RATE_LIMIT_FACTOR", "nan", ["rate_limit_factor"]),
    ("CLARKE_PLANT_SEED", "-3", ["plant_seed", "[0, 4294967295]"]),
    ("CLARKE_PLANNER_SEED", "2.5", ["planner_seed (CLARKE_PLANNER_SEED) must be an integer"]),
    ("CLARKE_ENCODER_N", "2", ["encoder_n", "[3, 256]"]),
    ("CLARKE_LOG_LEVEL", "LOUD", ["log_level", "DEBUG", "'LOUD'"]),
    ("CLARKE_SIM_SILENCE", "abc", ["sim_silence", "segment:joint"]),
    ("CLARKE_SIM_SILENCE", "0:-1", ["sim_silence"]),
    ("CLARKE_ENCODER_SOURCE", "a/b", ["encoder_source"]),
    ("CLARKE_ZENOH_MODE", "server", ["zenoh_mode", "peer, client, router"]),
    ("CLARKE_CAN_FD", "maybe", ["can_fd (CLARKE_CAN_FD) must be true or false"]),
])
def test_a_bad_setting_raises_one_line_naming_it_and_its_variable(var, value, fragments):
    """Each out-of-range, non-finite or malformed setting raises a one-line ConfigError naming the setting and CLARKE_<NAME>."""
    _env_error({var: value}, *fragments)


def test_the_error_names_where_the_value_came_from(tmp_path):
    """The same bad max_age_s is reported as from the flag, the variable or the file key, whichever set it."""
    robot_file = tmp_path / "r.toml"
    robot_file.write_text(_paper_toml() + "\n[services]\nmax_age_s = inf\n")
    with pytest.raises(ConfigError, match=r"max_age_s \(.*r\.toml \[services\] max_age_s\)"):
        load_service_config({"robot_file": str(robot_file)}, {})
    with pytest.raises(ConfigError, match=r"max_age_s \(CLARKE_MAX_AGE_S\)"):
        load_service_config({"robot_file": str(robot_file)}, {"CLARKE_MAX_AGE_S": "-1"})
    with pytest.raises(ConfigError, match=r"max_age_s \(--set max_age_s\)"):
        load_service_config({"robot_file": str(robot_file), "max_age_s": "nan"}, {"CLARKE_MAX_AGE_S": "1"})
    with pytest.raises(ConfigError, match=r"zenoh_listen \(--listen\)"):
        load_service_config({"zenoh_listen": "tcp/127.0.0.1"}, {})


def _paper_toml() -> str:
    from importlib import resources
    return resources.files("common").joinpath("data/paper_demo.toml").read_text()


def test_good_settings_load_and_log_levels_are_case_insensitive():
    """Valid values at their bounds load; log_level accepts any case of a logging level name."""
    settings, robot = load_service_config({"log_level": "debug", "stats_period_s": "3600", "sim_delay_s": "1",
                                           "planner_lead_s": "0", "zenoh_listen": "tcp/[::1]:0,udp/127.0.0.1:0"},
                                          {"CLARKE_SIM_START_CLARKE_M": "0.02,0,0,0,0,-0.02,0,0"})
    assert settings.log_level == "debug" and settings.stats_period_s == 3600.0
    assert len(robot.segments) == 4
    load_settings({"log_level": "Warning"}, {})


@pytest.mark.parametrize("endpoint, listen", [
    ("tcp/127.0.0.1:7447", False), ("tcp/127.0.0.1:0", True), ("udp/127.0.0.1:7447", False),
    ("tcp/[::1]:7447", False), ("tcp/localhost:7447", False), ("tls/127.0.0.1:7447?x=1", False),
    ("tcp/127.0.0.1:7447#iface=lo", False), ("unixsock-stream//tmp/zenoh.sock", True), ("ws/127.0.0.1:8080", False),
])
def test_well_formed_endpoints_pass(endpoint, listen):
    """<protocol>/<address> with a known protocol and, where it has one, a port in range is accepted."""
    check_endpoint(endpoint, listen=listen)


@pytest.mark.parametrize("endpoint, listen, fragment", [
    ("127.0.0.1:7447", False, "<protocol>/<address>"), ("bogus", False, "<protocol>/<address>"),
    ("tcp/", False, "<protocol>/<address>"), ("foo/127.0.0.1:7447", False, "unknown protocol 'foo'"),
    ("tcp/127.0.0.1", False, "<host>:<port>"), ("tcp/127.0.0.1:99999", False, "1..65535"),
    ("tcp/127.0.0.1:0", False, "1..65535"), ("tcp/:7447", False, "<host>:<port>"),
    ("tcp/127.0.0.1:0x10", True, "0..65535"), ("tcp/::1:7447", False, "brackets"),
])
def test_malformed_endpoints_are_refused(endpoint, listen, fragment):
    """A missing protocol, an unknown protocol, a missing or out-of-range port (0 only to listen) raise ValueError saying which."""
    with pytest.raises(ValueError, match=fragment.replace("[", r"\[").replace(".", r"\.")):
        check_endpoint(endpoint, listen=listen)


def test_parse_nodes_reads_segment_joint_pairs():
    """sim_silence "0:1, 2:4," is {(0, 1), (2, 4)}; "" is none; a part without two integers is a ValueError."""
    assert parse_nodes("0:1, 2:4,") == {(0, 1), (2, 4)}
    assert parse_nodes("") == set()
    for bad in ("abc", "0:", ":1", "0:1:2", "a:b", "0:-1"):
        with pytest.raises(ValueError):
            parse_nodes(bad)


@pytest.mark.parametrize("changes, fragments", [
    (dict(sim_start_clarke_m=(1.0, 0.0) + (0.0,) * 6), ["sim_start_clarke_m", "segment 0", "1000 mm", "20.944 mm"]),
    (dict(sim_start_clarke_m=(0.0,) * 6 + (0.0, 0.03)), ["sim_start_clarke_m", "segment 3"]),
    (dict(sim_start_clarke_m=(0.0,) * 6), ["sim_start_clarke_m", "4 segments (8 numbers), got 6"]),
    (dict(sim_silence="9:0"), ["sim_silence", "no segment 9", "4 segments"]),
    (dict(sim_silence="1:5"), ["sim_silence", "no joint 5 of segment 1", "5 joints"]),
    (dict(segments="2-5"), ["segments", "[4, 5]"]),
    (dict(sim_step_s=0.02), ["sim_step_s", "feedback period"]),
    (dict(sim_step_s=0.005, heartbeat_period_s=0.002), ["sim_step_s", "heartbeat period"]),
])
def test_settings_that_depend_on_the_robot_are_checked_against_it(changes, fragments):
    """The simulated start (count, workspace), silenced nodes, segments and the simulation step are checked against the robot."""
    from dataclasses import replace
    with pytest.raises(ConfigError) as info:
        check_settings_for_robot(replace(Settings(), **changes), paper_demo())
    for fragment in fragments:
        assert fragment in str(info.value)


def test_a_start_on_the_workspace_edge_is_accepted():
    """|rho_bar| = d * phi_max on every segment is inside the workspace."""
    from dataclasses import replace
    edge = 0.01 * 2 * math.pi / 3
    check_settings_for_robot(replace(Settings(), sim_start_clarke_m=(edge, 0.0, 0.0, edge, -edge, 0.0, 0.0, -edge)),
                             paper_demo())


def test_an_empty_robot_file_is_refused_not_replaced_by_the_paper_robot(tmp_path):
    """A robot file without segments raises ConfigError; it no longer silently loads the shipped robot."""
    empty = tmp_path / "empty.toml"
    empty.write_text("# nothing yet\n")
    with pytest.raises(ConfigError, match="at least one"):
        load_service_config({"robot_file": str(empty)}, {})


# zenoh 1.10's messages for zenoh.open failures (as raised, Rust source locations included)
ZENOH_IN_USE = ("Can not create a new TCP listener bound to tcp/127.0.0.1:7447: [127.0.0.1:7447: Address already "
                "in use (os error 98) at /root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/io/"
                "zenoh-link-commons/src/tcp.rs:61.] at /root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/io/"
                "zenoh-links/zenoh-link-tcp/src/unicast.rs:338.")
ZENOH_NO_ROUTER = ("Unable to connect to any of [Single(tcp/127.0.0.1:1)]!  at /root/.cargo/git/checkouts/"
                   "zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/net/runtime/orchestrator.rs:447.")


def test_a_port_in_use_names_the_endpoint_the_setting_and_the_holder(monkeypatch):
    """Address in use becomes 'cannot listen on <endpoint> (zenoh_listen): address already in use; held by <pid: command>'."""
    monkeypatch.setattr(session_errors, "port_holder", lambda endpoint: "pid 42: clarke run router")
    line = session_errors.describe_open_error(Settings(zenoh_listen=("tcp/127.0.0.1:7447",)), ZENOH_IN_USE)
    assert line == ("cannot listen on tcp/127.0.0.1:7447 (zenoh_listen): address already in use; "
                    "held by pid 42: clarke run router")
    monkeypatch.setattr(session_errors, "port_holder", lambda endpoint: None)
    router = Settings(zenoh_mode="router", zenoh_connect=(), zenoh_listen=("tcp/127.0.0.1:7447",))
    line = session_errors.describe_open_error(router, ZENOH_IN_USE)
    assert "(zenoh_listen, or zenoh_connect for the router)" in line and line.endswith("by another process")


def test_other_open_failures_are_one_line_without_rust_locations():
    """A client without a router names zenoh_connect; anything else keeps zenoh's words minus the source locations."""
    line = session_errors.describe_open_error(Settings(zenoh_mode="client", zenoh_connect=("tcp/127.0.0.1:1",)),
                                              ZENOH_NO_ROUTER)
    assert line.startswith("cannot connect to tcp/127.0.0.1:1 (zenoh_connect, client mode)")
    line = session_errors.describe_open_error(Settings(), "invalid port value at /a/b/lib.rs:62.\nmore")
    assert line.endswith(": invalid port value more") and "\n" not in line and ".rs" not in line


def test_port_holder_finds_the_listening_process_through_proc(tmp_path):
    """/proc/net/tcp's LISTEN line for the port gives the inode; /proc/<pid>/fd the process; its cmdline reads as `clarke run router`."""
    (tmp_path / "net").mkdir()
    header = "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode\n"
    (tmp_path / "net" / "tcp").write_text(
        header
        + "   0: 0100007F:1D1F 00000000:0000 0A 00000000:00000000 00:00000000 00000000     0        0 777 1\n"
        + "   1: 0100007F:1F90 0100007F:9C40 01 00000000:00000000 00:00000000 00000000     0        0 888 1\n")
    (tmp_path / "net" / "tcp6").write_text(header)
    fd = tmp_path / "42" / "fd"
    fd.mkdir(parents=True)
    (fd / "3").symlink_to("socket:[777]")
    (tmp_path / "42" / "cmdline").write_bytes(b"/venv/bin/python\0-m\0cli.main\0run\0router\0")
    assert session_errors.port_holder("tcp/127.0.0.1:7455", proc=tmp_path) == "pid 42: clarke run router"
    assert session_errors.port_holder("tcp/127.0.0.1:8080", proc=tmp_path) is None   # connected, not listening
    assert session_errors.port_holder("unixsock-stream//tmp/z.sock", proc=tmp_path) is None
