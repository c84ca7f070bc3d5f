"""services.status: the report filtered by --segments, printed as plain text, and 'cannot reach' (issue 13)."""

from dataclasses import replace

from common.config import Settings
from common.robot import paper_demo
from services.status import build_report, format_status, unreachable_message

ROBOT = paper_demo()
TOKENS = {"clarke/demo/live/router/none/h-1-a": True, "clarke/demo/live/recorder/none/h-2-b": True,
          "clarke/demo/live/controller/0-1/h-3-c": True, "clarke/demo/live/bridge/0-3/h-4-d": True,
          "clarke/demo/live/planner/2-3/h-5-e": True, "clarke/demo/live/trajectory/0-3/h-6-f": False}
STATS = {"controller/h-3-c": {"status": "ok", "uptime_s": 10.0, "segments": [0, 1],
                              "received": {"desired": 1000, "measured": 500}, "published": {"command": 1000},
                              "rejected": {"stale": 3, "future": 0}, "dropped": {"superseded:measured": 7},
                              "latency_us": {"measured_to_command": {"p50": 120.0, "p99": 450.0}}}}


def test_every_live_instance_is_reported_without_a_selection():
    report = build_report(ROBOT, Settings(), TOKENS, STATS)
    assert [s["service"] for s in report["services"]] == ["bridge", "controller", "planner", "recorder", "router"]
    assert report["by_segment"]["0"] == ["bridge", "controller"] and report["by_segment"]["3"] == ["bridge", "planner"]
    assert report["all_segments"] and report["connect"] == ["tcp/127.0.0.1:7447"]


def test_segments_select_the_services_of_those_segments():
    """--segments 0: the services of segment 0 and the robot-wide ones, not the planner of 2-3; by_segment only 0."""
    report = build_report(ROBOT, replace(Settings(), segments="0"), TOKENS, STATS)
    assert [s["service"] for s in report["services"]] == ["bridge", "controller", "recorder", "router"]
    assert report["by_segment"] == {"0": ["bridge", "controller"]}
    assert "for segment(s) 0" in format_status(report).splitlines()[0]


def test_the_text_is_readable_not_python_dicts():
    """No braces, quotes or colon-joined counters: 'rejected: stale 3', 'in: desired 100/s, measured 50/s'."""
    text = format_status(build_report(ROBOT, Settings(), TOKENS, STATS))
    assert "{" not in text and "}" not in text and "'" not in text
    assert "in: desired 100/s, measured 50/s" in text and "out: command 100/s" in text
    assert "rejected: stale 3" in text and "dropped: superseded:measured 7" in text
    assert "measured_to_command p50 120 us, p99 450 us" in text
    assert "segments none (robot-wide)" in text
    assert text.splitlines()[0] == "robot demo at tcp/127.0.0.1:7447: 5 live service instances"


def test_nothing_reachable_names_the_endpoint():
    line = unreachable_message(Settings(), 1.5)
    assert line.startswith("cannot reach tcp/127.0.0.1:7447 (zenoh_connect, peer mode)") and "1.5 s" in line
