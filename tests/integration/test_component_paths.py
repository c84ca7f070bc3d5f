"""A lab's planner and trajectory generator in the networked system (issue 21): real processes.

The stand-in plant, the controller, the trajectory service and the planner run as separate
processes over real Zenoh on loopback, with components of tests/component_helpers.py named in a
robot file (``PYTHONPATH``): a planner that routes every goal through a via point is followed
point to point (the desired stream passes the via point at rest, then reaches the goal, and
names both goals); a planner that raises or overruns ``planner_budget_s`` refuses the request
with that reason and the planner lives on; a trajectory generator that raises refuses the goal,
the segments hold and the status names the generator.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from common import keys

from zenoh_harness import ROOT, wait_alive, wait_for

pytestmark = pytest.mark.integration
PAPER = (ROOT / "common/data/paper_demo.toml").read_text()


def k(segment, kind):
    return keys.segment_key("demo", segment, kind)


def _robot_file(tmp_path, table: str):
    path = tmp_path / "robot.toml"
    path.write_text(PAPER.replace("[plant]", f"{table}\n\n[plant]", 1))
    return path


def _start(net, bus, path, services=("sim-plant", "controller", "trajectory", "planner"), **settings):
    bus.subscribe("clarke/demo/**")
    procs = {s: net.start(s, segments="0-1", robot_file=path, **settings) for s in services}
    for s in services:
        wait_alive(bus, s)
    wait_for(lambda: all(bus.get(k(s, "desired")) for s in (0, 1)), 10, "desired holding the start")
    return procs


GOTO = ("goto", "--clarke", "0", "0.004", "0.0", "--clarke", "1", "-0.003", "0.002")


def test_a_lab_planners_path_is_followed_point_to_point(net, bus, tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", str(ROOT / "tests"))
    path = _robot_file(tmp_path, '[framework.planner]\ncomponent = "component_helpers:ViaPlanner"\noffset_m = 0.002')
    procs = _start(net, bus, path)
    starts = {s: np.array(bus.get(k(s, "desired"))[-1]["position"]) for s in (0, 1)}
    done = net.run_cli(*GOTO, robot_file=path)
    assert done.returncode == 0, done.stdout + done.stderr
    reply = json.loads(done.stdout)
    assert reply["ok"] and reply["waypoints"] == 2 and reply["clearance_m"] == 0.001
    (s0, d0), (s1, d1) = reply["legs"]
    assert s1 == s0 + int(d0 * 1e9) and reply["duration"] == pytest.approx(d0 + d1)
    time.sleep(reply["duration"] + 1.0)
    for s, goal in ((0, (0.004, 0.0)), (1, (-0.003, 0.002))):
        goals = bus.get(k(s, "goal"))
        assert len(goals) == 2 and [g["start_stamp"] for g in goals] == [s0, s1]
        via = (starts[s] + np.array(goal)) / 2 + np.array([0.0, 0.002])
        np.testing.assert_allclose(goals[0]["position"], via, atol=1e-15)
        desired = bus.get(k(s, "desired"))
        pos = np.array([m["position"] for m in desired])
        vel = np.array([m["velocity"] for m in desired])
        nearest = int(np.argmin(np.linalg.norm(pos - via, axis=1)))
        print(f"segment {s}: closest desired to the via point {np.linalg.norm(pos[nearest] - via):.2e} m "
              f"at speed {np.linalg.norm(vel[nearest]):.2e} m/s")
        assert np.linalg.norm(pos[nearest] - via) < 1e-6 and np.linalg.norm(vel[nearest]) < 1e-5
        np.testing.assert_allclose(pos[-1], goal, atol=1e-15)
        following = [m["goal_seq"] for m in desired if "goal_seq" in m]
        assert following == sorted(following) and set(following) == {goals[0]["seq"], goals[1]["seq"]}
        measured = np.array([m["position"] for m in bus.get(k(s, "measured"))[-30:]])
        assert np.abs(measured.mean(axis=0) - goal).max() < 1e-4
    stats = bus.stats("demo", "planner")
    assert stats["detail"]["planner"] == "component_helpers:ViaPlanner"
    assert stats["events"].get("path_legs_published") == 1
    assert "component_plan:component_helpers:ViaPlanner" in stats["latency_us"]
    assert all(p.poll() is None for p in procs.values())


@pytest.mark.parametrize("cls,reason,settings", [("RaisingPlanner", "component_error", {}),
                                                 ("SlowPlanner", "too_slow", {"planner_budget_s": "0.2"})])
def test_a_planner_that_fails_refuses_the_request_and_lives_on(net, bus, tmp_path, monkeypatch, cls, reason, settings):
    monkeypatch.setenv("PYTHONPATH", str(ROOT / "tests"))
    path = _robot_file(tmp_path, f'[framework.planner]\ncomponent = "component_helpers:{cls}"')
    procs = _start(net, bus, path, services=("sim-plant", "trajectory", "planner"), **settings)
    for _ in range(2):
        done = net.run_cli(*GOTO, robot_file=path)
        reply = json.loads(done.stdout)
        assert done.returncode == 1 and not reply["ok"] and reply["reason"] == reason, reply
        assert f"planner 'component_helpers:{cls}'" in reply["error"]
    time.sleep(0.6)
    stats = bus.stats("demo", "planner")
    kind = "raised" if cls == "RaisingPlanner" else "too_slow"
    assert stats["events"]["component_error"] == 2 and stats["events"][f"component_error:{kind}"] == 2
    assert bus.get(k(0, "goal")) == [] and procs["planner"].poll() is None


def test_a_trajectory_generator_that_fails_refuses_the_goal_and_the_segments_hold(net, bus, tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", str(ROOT / "tests"))
    path = _robot_file(tmp_path, '[framework.trajectory]\ncomponent = "component_helpers:FlakyTrajectory"')
    procs = _start(net, bus, path)
    held = {s: bus.get(k(s, "desired"))[-1]["position"] for s in (0, 1)}
    # The planner asks the generator for the durations: a goal with a negative real part makes it raise.
    done = net.run_cli("goto", "--clarke", "0", "-0.004", "0.0", robot_file=path)
    reply = json.loads(done.stdout)
    assert done.returncode == 1 and reply["reason"] == "component_error" and "cannot go left" in reply["error"]
    # Sent past the planner, straight to the trajectory service: refused there, counted, in the status.
    from common import schema
    bus.put(k(1, "goal"), schema.encode("goal", 0, time.time_ns(), position=[-0.002, 0.0]))
    expected = "component_error:1:component_helpers:FlakyTrajectory"
    stats = wait_for(lambda: (st := bus.stats("demo", "trajectory")) and expected in st["status"] and st, 5,
                     f"status {expected}")
    assert stats["events"]["component_error:raised"] == 1
    time.sleep(0.5)
    for s in (0, 1):
        assert bus.get(k(s, "desired"))[-1]["position"] == held[s]
    assert all(p.poll() is None for p in procs.values())
