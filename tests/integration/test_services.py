"""The networked services as separate processes over real Zenoh sessions on loopback."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest

from common import keys, schema
from common.robot import paper_demo
from common.trajectory import Trajectory, clarke_duration

from zenoh_harness import ROOT, wait_alive, wait_for

pytestmark = pytest.mark.integration
ROBOT = paper_demo()
FW = ROBOT.framework
TS_NS = int(FW.sample_time_s * 1e9)


def k(segment, kind):
    return keys.segment_key("demo", segment, kind)


def test_a_goal_yields_a_desired_stream_with_the_eq17_duration_rate_and_limits(net, bus):
    """A goal on the wire makes the trajectory service stream eq. (18) at exactly 10 ms with the eq. (17) duration and joint limits held."""
    bus.subscribe("clarke/demo/**")
    net.start("trajectory", segments="0")
    wait_alive(bus, "trajectory")
    start = np.array([0.002, -0.001])
    bus.put(k(0, "measured"), schema.encode("measured", 0, time.time_ns(), position=start,
                                             joints=ROBOT.segments[0].layout.joints_from_clarke(start)))
    wait_for(lambda: len(bus.get(k(0, "desired"))) > 5, 10, "desired stream holding the measured position")
    goal = np.array([0.012, -0.006])
    bus.put(k(0, "goal"), schema.encode("goal", 0, time.time_ns(), position=goal))
    T = clarke_duration(start, goal, ROBOT.segments[0].layout, FW.v_max_m_s, FW.a_max_m_s2, "paper")
    time.sleep(T + 0.6)
    msgs = bus.get(k(0, "desired"))
    stamps = np.array([m["stamp"] for m in msgs])
    steps = np.diff(stamps)
    assert (steps % TS_NS == 0).all() and np.mean(steps == TS_NS) > 0.99, np.unique(steps)
    pos = np.array([m["position"] for m in msgs])
    at_start = np.flatnonzero(np.all(pos == start, axis=1))
    t0 = stamps[at_start[-1]]
    ref = Trajectory(start, goal, T, 0.0)
    rel = (stamps - t0) * 1e-9
    p, v, a, _ = ref.evaluate(rel)
    np.testing.assert_allclose(pos, p, atol=1e-12)
    np.testing.assert_allclose([m["velocity"] for m in msgs], v, atol=1e-12)
    np.testing.assert_allclose(pos[-1], goal, atol=1e-15)
    jv = ROBOT.segments[0].layout.joints_from_clarke(np.array([m["velocity"] for m in msgs]))
    ja = ROBOT.segments[0].layout.joints_from_clarke(np.array([m["acceleration"] for m in msgs]))
    assert np.abs(jv).max() <= FW.v_max_m_s and np.abs(ja).max() <= FW.a_max_m_s2


# realtime_priority > 0 also moves event inputs onto Zenoh's receiving threads (Service.subscribe_segments)
REALTIME = pytest.mark.parametrize("realtime_priority", ["0", "10"], ids=["normal", "realtime"])


@REALTIME
def test_four_segments_reach_their_goals_over_zenoh_with_synchronized_goals(net, bus, realtime_priority):
    """planner, trajectory, controller and the stand-in plant as separate processes drive four segments to their goals, synchronized."""
    bus.subscribe("clarke/demo/**")
    for service in ("sim-plant", "controller", "trajectory", "planner"):
        net.start(service, realtime_priority=realtime_priority)
    for service in ("sim-plant", "controller", "trajectory", "planner"):
        wait_alive(bus, service)
    wait_for(lambda: all(bus.get(k(s, "command")) for s in range(4)), 10, "commands holding the start")
    proc = net.run_cli("goto", "--clarke", "0", "0.01", "0.004", "--bend", "1", "1.2", "2.0",
                       "--arc", "2", "10.0", "-1.0", "--joints", "3", "0.002", "0.001", "-0.001", "-0.002", "0.0")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    reply = json.loads(proc.stdout)
    assert reply["ok"] and reply["duration"] == pytest.approx(max(reply["own_duration"].values()))
    goals = {s: bus.get(k(s, "goal"))[-1] for s in range(4)}
    assert len({g["start_stamp"] for g in goals.values()}) == 1
    assert len({g["duration"] for g in goals.values()}) == 1
    time.sleep(reply["duration"] + 1.5)
    for s in range(4):
        layout = ROBOT.segments[s].layout
        goal_j = layout.joints_from_clarke(np.array(goals[s]["position"]))
        measured = np.array([m["joints"] for m in bus.get(k(s, "measured"))[-50:]])
        assert np.abs(measured.mean(axis=0) - goal_j).max() < 1e-4, s
        desired = bus.get(k(s, "desired"))
        jv = layout.joints_from_clarke(np.array([m["velocity"] for m in desired]))
        assert np.abs(jv).max() <= FW.v_max_m_s * (1 + 1e-9)
    assert bus.get(k(0, "command"))[-1]["seq"] > 100


def test_encoder_maps_a_4_joint_robot_into_the_5_joint_framework_and_back(net, bus):
    """Joint values of a 4-joint design become a goal of the 5-joint segment, and the framework's state comes back in 4-joint terms."""
    bus.subscribe("clarke/demo/**")
    for service in ("sim-plant", "controller", "trajectory"):
        net.start(service, segments="1")
    net.start("encoder", segments="1", encoder_n="4", encoder_source="lab4")
    for service in ("sim-plant", "controller", "trajectory", "encoder"):
        wait_alive(bus, service)
    ext = np.array([0.004, -0.001, -0.004, 0.001])            # on the 4-joint manifold
    expected = np.array([0.004, -0.001])                      # eq. (7) for n = 4
    wait_for(lambda: bus.get(k(1, "desired")), 10, "desired holding")
    bus.put(keys.external_joints_key("demo", 1, "lab4"), schema.encode("joints", 0, time.time_ns(), joints=ext))
    goal = wait_for(lambda: bus.get(k(1, "goal")), 5, "goal from the encoder")[-1]
    np.testing.assert_allclose(goal["position"], expected, atol=1e-15)
    T = clarke_duration([0, 0], expected, ROBOT.segments[1].layout, FW.v_max_m_s, FW.a_max_m_s2, "paper")
    time.sleep(T + 1.5)
    state = np.array([m["joints"] for m in bus.get(keys.external_state_key("demo", 1, "lab4"))[-50:]])
    assert state.shape[1] == 4
    assert np.abs(state.mean(axis=0) - ext).max() < 1e-4


def _valid(kind, seq, stamp, n=5):
    fields = {"goal": dict(position=[0.001, 0.0]),
              "desired": dict(position=[0.0, 0.0], velocity=[0.0, 0.0], acceleration=[0.0, 0.0]),
              "command": dict(position=[0.0, 0.0]),
              "measured": dict(position=[0.0, 0.0], joints=[0.0] * n),
              "joints": dict(joints=[0.0] * 4)}[kind]
    return schema.encode(kind, seq, stamp, **fields)


def _malformed(kind):
    """(reason, payload) pairs that every receiver must reject."""
    now = time.time_ns()
    good = msgpack.unpackb(_valid(kind, 5, now))
    out = [("decode", b"\xc1\xff\x00garbage"), ("type", msgpack.packb([1, 2, 3])),
           ("version", msgpack.packb({**good, "v": 2})),
           ("type", msgpack.packb({**good, "seq": "seven"})),
           ("missing", msgpack.packb({k: v for k, v in good.items() if k != "stamp"})),
           ("stale", _valid(kind, 6, now - 10**10))]
    vec = "joints" if kind == "joints" else "position"
    nan = dict(good)
    nan[vec] = [float("nan")] + list(good[vec][1:])
    out.append(("non_finite", msgpack.packb(nan)))
    return out


@pytest.mark.parametrize("service, inputs, realtime_priority", [
    ("trajectory", ["goal", "measured"], "0"),
    ("controller", ["desired", "measured"], "0"),
    ("controller", ["desired", "measured"], "10"),
    ("sim-plant", ["command"], "0"),
    ("encoder", ["joints", "measured"], "0"),
    ("encoder", ["joints", "measured"], "10"),
])
def test_malformed_payloads_are_rejected_and_counted_while_the_service_keeps_running(net, bus, service, inputs,
                                                                                      realtime_priority):
    """Random bytes, wrong types, NaN, unknown versions, stale and replayed messages on every subscribed key are rejected by reason; the service stays up."""
    bus.subscribe("clarke/demo/**")
    # The paced puts take ~1 s: the controller's own freshness rule for measured (3 samples,
    # tested elsewhere) is widened so that the older message is out of order, not stale.
    proc = net.start(service, segments="2", encoder_n="4", measured_max_age_samples="50",
                     realtime_priority=realtime_priority)
    wait_alive(bus, service)
    expected: dict[str, int] = {}

    def put(key, payload):
        # Paced: inputs that need only their latest value (the controller's, the trajectory's
        # measured) validate the newest of a burst and drop the older ones as superseded.
        bus.put(key, payload)
        time.sleep(0.06)   # longer than the slowest poll (the controller polls desired every 25 ms)
    for kind in inputs:
        key = keys.external_joints_key("demo", 2, "ext") if kind == "joints" else k(2, kind)
        for reason, payload in _malformed(kind):
            put(key, payload)
            expected[reason] = expected.get(reason, 0) + 1
        good_stamp = time.time_ns()
        good = _valid(kind, 10, good_stamp)
        put(key, good)
        put(key, good)                                       # the same message again
        expected["replayed"] = expected.get("replayed", 0) + 1
        put(key, _valid(kind, 9, good_stamp - 10**7))        # older than the last accepted
        expected["out_of_order"] = expected.get("out_of_order", 0) + 1
    time.sleep(0.2)

    def counted():
        st = bus.stats("demo", service)
        return st if st and all(st["rejected"].get(r, 0) >= n for r, n in expected.items()) else None
    st = wait_for(counted, 5, f"rejection counts {expected}")
    assert {r: st["rejected"][r] for r in expected} == expected
    assert proc.poll() is None
    seq_before = bus.stats("demo", service)["seq"]
    wait_for(lambda: bus.stats("demo", service)["seq"] > seq_before + 1, 3, "stats still flowing")
    assert "Traceback" not in net.log(proc)


def test_planner_rejects_a_malformed_request_with_a_reason(net, bus):
    """A goto outside the workspace or for an unknown segment is refused with an error naming it."""
    bus.subscribe("clarke/demo/**")
    net.start("sim-plant", segments="0")
    net.start("planner", segments="0")
    wait_alive(bus, "planner")
    wait_for(lambda: bus.get(k(0, "measured")), 5, "measured")
    proc = net.run_cli("goto", "--bend", "0", "3.0", "0.0")
    assert proc.returncode == 1 and "beyond phi_max" in json.loads(proc.stdout)["error"]
    proc = net.run_cli("goto", "--clarke", "3", "0.001", "0.0")
    assert proc.returncode == 1 and "not served" in json.loads(proc.stdout)["error"]
    proc = net.run_cli("goto", "--joints", "0", "0.001", "0.0")
    assert proc.returncode == 2 and "has 5 joints" in proc.stderr


def test_a_killed_controller_is_detected_and_a_restarted_one_resumes(net, bus):
    """After kill -9 the commands stop; a new controller process resumes them and the plant accepts its fresh sequence."""
    bus.subscribe("clarke/demo/**")
    net.start("sim-plant", segments="0")
    net.start("trajectory", segments="0")
    ctl = net.start("controller", segments="0")
    wait_for(lambda: len(bus.get(k(0, "command"))) > 20, 15, "commands")
    ctl.send_signal(signal.SIGKILL)
    ctl.wait()
    time.sleep(0.3)
    n = len(bus.get(k(0, "command")))
    time.sleep(0.3)
    assert len(bus.get(k(0, "command"))) == n
    net.start("controller", segments="0")
    wait_for(lambda: len(bus.get(k(0, "command"))) > n + 20, 15, "commands from the restarted controller")
    fresh = bus.get(k(0, "command"))[-1]
    assert fresh["seq"] < n + 20
    wait_for(lambda: (bus.stats("demo", "sim-plant") or {}).get("events", {}).get("command_publisher_restart"),
             5, "the plant counting the publisher restart")


def test_controller_stops_commanding_when_measurements_stop(net, bus):
    """Without measured messages for the timeout the controller publishes nothing and reports measured_timeout."""
    bus.subscribe("clarke/demo/**")
    plant = net.start("sim-plant", segments="0")
    net.start("trajectory", segments="0")
    net.start("controller", segments="0", measured_timeout_s="0.1")
    wait_for(lambda: len(bus.get(k(0, "command"))) > 20, 15, "commands")
    net.stop(plant)
    time.sleep(0.3)
    n = len(bus.get(k(0, "command")))
    time.sleep(0.5)
    assert len(bus.get(k(0, "command"))) == n
    st = wait_for(lambda: (s := bus.stats("demo", "controller")) and s["status"].startswith("measured_timeout") and s,
                  5, "measured_timeout status")
    assert st["events"]["measured_timeout"] >= 1


def test_status_sees_a_service_appear_and_disappear(net, bus):
    """`clarke status` lists a controller while it runs, with its stats, and not after it stopped."""
    def status():
        proc = net.run_cli("status", "--json", "--wait", "0.6")
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout)
    assert "controller" not in {s["service"] for s in status()["services"]}
    ctl = net.start("controller", segments="1-2")
    report = wait_for(lambda: (r := status()) and any(s["service"] == "controller" for s in r["services"]) and r,
                      20, "controller in status")
    entry = next(s for s in report["services"] if s["service"] == "controller")
    assert entry["segments"] == "1-2" and report["by_segment"]["1"] == ["controller"]
    assert "published" in entry["stats"]
    assert net.stop(ctl) < 2.0
    wait_for(lambda: "controller" not in {s["service"] for s in status()["services"]}, 10, "controller gone")
    table = net.run_cli("status", "--wait", "0.5").stdout
    assert "router" in table


def test_the_plain_zenoh_msgpack_example_reads_every_key(net, bus):
    """examples/read_all_keys.py, with only zenoh and msgpack, prints goal, desired, command and measured messages."""
    bus.subscribe("clarke/demo/**")
    for service in ("sim-plant", "controller", "trajectory", "planner"):
        net.start(service, segments="0")
    wait_for(lambda: bus.get(k(0, "command")), 15, "commands")
    reader = subprocess.Popen([sys.executable, str(ROOT / "examples" / "read_all_keys.py"), net.endpoint, "3"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.0)
    assert net.run_cli("goto", "--clarke", "0", "0.003", "0.001").returncode == 0
    out, err = reader.communicate(timeout=15)
    assert reader.returncode == 0, err
    seen = {line.split(" ", 1)[0] for line in out.splitlines()}
    assert {k(0, kind) for kind in keys.KINDS} <= seen
    line = next(l for l in out.splitlines() if l.startswith(k(0, "desired")))
    assert "'velocity'" in line and "'stamp'" in line


@REALTIME
def test_sigint_and_sigterm_end_every_service_within_two_seconds(net, bus, realtime_priority):
    """Each service exits with status 0 within 2 s of SIGINT or SIGTERM."""
    bus.subscribe("clarke/demo/**")
    procs = {s: net.start(s, realtime_priority=realtime_priority)
             for s in ("sim-plant", "controller", "trajectory", "planner", "encoder")}
    for s in procs:
        wait_alive(bus, s)
    for i, (name, proc) in enumerate(procs.items()):
        took = net.stop(proc, signal.SIGINT if i % 2 else signal.SIGTERM)
        assert took < 2.0 and proc.returncode == 0, (name, took, proc.returncode, net.log(proc)[-2000:])


def test_a_goal_during_a_motion_replans_without_a_jump_and_within_limits(net, bus):
    """A second goal mid-motion continues the desired stream without a jump in position, velocity or acceleration and keeps every joint within the limits."""
    bus.subscribe("clarke/demo/**")
    net.start("trajectory", segments="0")
    wait_alive(bus, "trajectory")
    layout = ROBOT.segments[0].layout
    bus.put(k(0, "measured"), schema.encode("measured", 0, time.time_ns(), position=[0.0, 0.0], joints=[0.0] * 5))
    wait_for(lambda: len(bus.get(k(0, "desired"))) > 5, 10, "desired holding")
    bus.put(k(0, "goal"), schema.encode("goal", 0, time.time_ns(), position=[0.015, 0.005]))
    time.sleep(2.0)                                     # well inside the first motion (about 5.7 s)
    second = np.array([-0.012, 0.010])
    bus.put(k(0, "goal"), schema.encode("goal", 1, time.time_ns(), position=second))
    time.sleep(0.2)
    st = wait_for(lambda: (s := bus.stats("demo", "trajectory")) and s["events"].get("goals_started", 0) >= 2 and s,
                  5, "both goals started")
    moving = st["detail"]["moving"]
    assert moving == [0]
    wait_for(lambda: np.allclose(bus.get(k(0, "desired"))[-1]["position"], second, atol=1e-15)
             and bus.stats("demo", "trajectory")["detail"]["moving"] == [], 30, "arrival at the second goal")
    msgs = bus.get(k(0, "desired"))
    pos = np.array([m["position"] for m in msgs])
    vel = np.array([m["velocity"] for m in msgs])
    acc = np.array([m["acceleration"] for m in msgs])
    jv, ja = layout.joints_from_clarke(vel), layout.joints_from_clarke(acc)
    assert np.abs(jv).max() <= FW.v_max_m_s * (1 + 1e-9) and np.abs(ja).max() <= FW.a_max_m_s2 * (1 + 1e-9)
    # Continuity: between samples the joints move no more than v_max * Ts and their velocity
    # changes no more than a_max * Ts (plus the second-order term); a jump would break both.
    jp = layout.joints_from_clarke(pos)
    dt = np.diff([m["stamp"] for m in msgs])[:, None] * 1e-9     # a skipped tick doubles a step
    assert (np.abs(np.diff(jp, axis=0)) / dt).max() <= FW.v_max_m_s * (1 + 1e-6)
    assert (np.abs(np.diff(jv, axis=0)) / dt).max() <= FW.a_max_m_s2 * 1.01
    # The second motion changed direction mid-way: velocity of joint 0 changed sign smoothly.
    assert (np.sign(vel[:, 0]) > 0).any() and (np.sign(vel[:, 0]) < 0).any()


def test_every_service_answers_the_description_query(net, bus):
    """clarke/<robot>/description returns the robot design (n, psi, d, l, limits) from any live service."""
    bus.subscribe("clarke/demo/**")
    net.start("controller", segments="0")
    wait_alive(bus, "controller")
    replies = [msgpack.unpackb(r.ok.payload.to_bytes()) for r in bus.session.get(keys.description_key("demo"), timeout=3)
               if r.ok is not None]
    assert replies, "no description reply"
    d = replies[0]
    assert d["v"] == 1 and d["robot"]["name"] == "demo" and len(d["segments"]) == 4
    assert d["segments"][0]["n"] == 5 and d["segments"][0]["length_m"] == 0.07
    assert d["framework"]["v_max_m_s"] == 0.01 and d["framework"]["k_p"] == 10.0
    np.testing.assert_allclose(d["segments"][0]["psi_rad"], 2 * np.pi * np.arange(5) / 5)
