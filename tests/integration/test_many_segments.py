"""`clarke demo` with the shipped robots of six and eight segments and mixed joint counts.

Real processes (router, bridge with its simulated bus, controller, trajectory, planner,
recorder) on loopback. Issue 12's figures for these robots: every segment ends within 0.1 mm
of its goal, the closed loop tracks at least 3 times better than the open loop (RMS over all
joints), and the bridge reports no node silent.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from common.robot import load_robot

from zenoh_harness import ROOT

pytestmark = pytest.mark.integration
ROBOTS = ROOT / "examples" / "robots"


@pytest.mark.parametrize("name, segments, joints", [("six_segments", 6, 29), ("eight_segments", 8, 35)])
def test_a_demo_of_many_mixed_segments_reaches_its_goals_closed_loop(name, segments, joints, tmp_path):
    """Six or eight segments, n from 3 to 6, one uneven layout: final <= 0.1 mm, open/closed RMS >= 3, no node silent."""
    robot_file = ROBOTS / f"{name}.toml"
    robot = load_robot(str(robot_file))
    assert len(robot.segments) == segments and sum(s.n for s in robot.segments) == joints
    assert {s.n for s in robot.segments} >= {3, 6}
    proc = subprocess.run([sys.executable, "-m", "cli.main", "demo", "--robot-file", str(robot_file),
                           "--out", str(tmp_path), "--seed", "1", "--settle", "1.5"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    o = summary["overall"]
    finals = [e["closed_loop"]["final_m"] * 1e3 for e in summary["segments"]]
    print(f"{name}: final [mm] {', '.join(f'{f:.3f}' for f in finals)}; RMS open/closed "
          f"{o['rms_open_over_closed_all_joints']:.1f}")
    assert o["segments"] == segments and o["synchronized"] and o["all_within_limits"]
    assert max(finals) <= 0.1, finals
    assert o["rms_open_over_closed_all_joints"] >= 3.0, o
    bridge = next(s["stats"] for s in summary["services"] if s["service"] == "bridge")
    assert bridge["events"].get("node_silent", 0) == 0, bridge["events"]
    assert bridge["detail"]["silent_nodes"] == []
