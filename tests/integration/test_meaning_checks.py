"""Inputs valid in form but wrong in meaning, and what the services report: real processes.

- a goal stamped to start far in the future is refused; one that starts soon waits for its
  start, and ``desired`` never steps beyond what the joint limits allow;
- a valid command put on a wildcard key reaches no bus;
- a controller whose ``desired`` goes stale says so in its status and in ``clarke status``;
- SIGTERM during a flood shuts the controller down without a traceback.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from common import keys, schema
from common.robot import paper_demo

from test_flood_isolation import FLOOD
from zenoh_harness import ROOT, wait_for

pytestmark = pytest.mark.integration
ROBOT = paper_demo()
FW = ROBOT.framework


def k(segment, kind):
    return keys.segment_key("demo", segment, kind)


def test_a_goal_far_in_the_future_is_refused_and_a_soon_one_starts_without_a_jump(net, bus):
    """start_stamp 10 s ahead: rejected start_window; 1 s ahead during a motion: starts then, joint steps within v_max Ts."""
    net.start("sim-plant", segments="0")
    net.start("trajectory", segments="0")
    bus.subscribe(k(0, "desired"))
    bus.subscribe("clarke/demo/stats/trajectory/**")
    wait_for(lambda: bus.get(k(0, "desired")), 15, "desired holding the measured start")
    bus.put(k(0, "goal"), schema.encode("goal", 0, time.time_ns(), position=[0.012, 0.004]))
    time.sleep(1.5)                                                    # mid-motion
    now = time.time_ns()
    bus.put(k(0, "goal"), schema.encode("goal", 1, now, position=[-0.01, 0.0], start_stamp=now + 10 * 10**9))
    soon = time.time_ns() + 10**9
    bus.put(k(0, "goal"), schema.encode("goal", 2, time.time_ns(), position=[-0.01, 0.0], start_stamp=soon))
    stats = wait_for(lambda: (st := bus.stats("demo", "trajectory")) and st["events"].get("goals_started", 0) >= 2
                     and st, 10, "the second goal to start")
    assert stats["rejected"].get("start_window") == 1, stats["rejected"]

    def turned_back():
        desired = bus.get(k(0, "desired"))
        pos = np.array([m["position"] for m in desired])
        return (pos[-1, 0] < pos[:, 0].max() - 1e-4) and desired
    desired = wait_for(turned_back, 10, "desired heading for the second goal")
    pos = np.array([m["position"] for m in desired])
    stamps = np.array([m["stamp"] for m in desired])
    layout = ROBOT.segments[0].layout
    steps = np.abs(np.array([layout.joints_from_clarke(d) for d in np.diff(pos, axis=0)])).max(axis=1)
    dt = np.diff(stamps) * 1e-9
    assert (steps <= FW.v_max_m_s * dt * 1.01 + 1e-12).all(), f"largest joint step {steps.max() * 1e3:.4f} mm"
    # The new motion began at its start_stamp, not before: the path turned back only after it.
    turned = stamps[1:][np.diff(pos[:, 0]) < -1e-9]
    assert turned.size and turned[0] >= soon - 10**7


def test_a_valid_command_on_a_wildcard_key_is_rejected_and_puts_nothing_on_the_bus(net, bus, tmp_path):
    """One put on clarke/demo/** or clarke/demo/*/command is not a command for any segment: unexpected_key, no frame."""
    log = tmp_path / "bus.candump"
    net.start("bridge", bus_log=str(log))
    bus.subscribe("clarke/demo/stats/bridge/**")
    bus.subscribe(k(0, "measured"))
    wait_for(lambda: bus.get(k(0, "measured")), 20, "measured from the bridge")
    for i, key in enumerate(("clarke/demo/**", "clarke/demo/*/command", "clarke/demo/0/*")):
        bus.put(key, schema.encode("command", i, time.time_ns(), position=[0.001, 0.0]))
    stats = wait_for(lambda: (st := bus.stats("demo", "bridge")) and st["rejected"].get("unexpected_key", 0) >= 9
                     and st, 5, "the rejections")
    time.sleep(0.3)
    net.stop_all()
    # Each put reaches the subscriber of every segment it intersects (4 + 4 + 1): counted, never sent.
    assert stats["rejected"]["unexpected_key"] == 4 + 4 + 1
    assert stats["received"].get("command", 0) == 0
    command_ids = {f"{0x100 | (s << 4) | i:03X}" for s in range(4) for i in range(2)}
    sent = [line for line in log.read_text().splitlines() if line.split()[2].split("#")[0] in command_ids]
    assert sent == []


def test_a_controller_with_stale_desired_reports_holding_in_status(net, bus):
    """kill -9 of the trajectory service: the controller holds and says holding:stale_desired, and clarke status shows it."""
    net.start("bridge")
    # Measurements are stamped with their bus time: on a busy machine the bridge's receive lag
    # alone can pass 3 samples, and the controller would report measured_timeout instead.
    net.start("controller", measured_max_age_samples="10")
    traj = net.start("trajectory")
    bus.subscribe("clarke/demo/stats/controller/**")
    wait_for(lambda: (st := bus.stats("demo", "controller")) and st["received"].get("desired", 0) > 50, 20,
             "the controller running")
    assert bus.stats("demo", "controller")["status"] == "ok"
    traj.send_signal(signal.SIGKILL)
    traj.wait()
    st = wait_for(lambda: (st := bus.stats("demo", "controller")) and "stale_desired" in st["status"] and st, 5,
                  "a holding status")
    assert st["status"].startswith("holding:stale_desired:0-3"), st["status"]
    out = net.run_cli("status", "--wait", "1.0")
    assert out.returncode == 0 and "holding:stale_desired:0-3" in out.stdout, out.stdout + out.stderr


def test_sigterm_during_a_flood_stops_the_controller_cleanly(net, bus):
    """A controller flooded with measured on every segment stops on SIGTERM within 2 s, exit 0, no traceback."""
    for attempt in range(3):
        ctl = net.start("controller")
        bus.subscribe("clarke/demo/stats/controller/**")
        floods = [subprocess.Popen([sys.executable, "-c", FLOOD.replace("clarke/demo/0/measured",
                                                                        f"clarke/demo/{s}/measured"),
                                    net.endpoint, "3", "4000"], cwd=ROOT, stdout=subprocess.DEVNULL)
                  for s in (0, 2)]
        def busy():
            with bus.lock:
                mine = [m for key, v in bus.messages.items() if key.startswith("clarke/demo/stats/controller/")
                        for _, m in v if m.get("pid") == ctl.pid]
            return mine and sum(mine[-1]["received"].values()) + sum(mine[-1]["rejected"].values()) > 1000
        wait_for(busy, 15, "this controller under the flood")
        took = net.stop(ctl)
        for f in floods:
            f.wait(timeout=10)
        assert took < 2.0 and ctl.returncode == 0, (took, ctl.returncode)
        assert "Traceback" not in net.log(ctl), net.log(ctl)[-3000:]
