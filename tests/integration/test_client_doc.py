"""docs/client.md's ten lines run for real: a router, the demo chain with the simulated plant, the snippet as a script.

Then the same client in this process: a goal it cannot settle to within a nanometre gives a
SettleTimeout naming the segment and its distance, stats arrive through subscribe, and without a
planner goto raises GotoRefused naming the key.
"""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

import clarke
from clarke.goals import client_goals
from common import keys
from common.robot import paper_demo

from zenoh_harness import ROOT, wait_for

pytestmark = pytest.mark.integration
ROBOT = paper_demo()
CHAIN = ("sim-plant", "controller", "trajectory", "planner")


def docs_snippet() -> str:
    """The Python block of docs/client.md that connects (the ten-line example), exactly as printed."""
    text = (ROOT / "docs" / "client.md").read_text()
    return next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "clarke.connect(" in b)


def start_chain(net, bus):
    bus.subscribe("clarke/demo/**")
    for service in CHAIN:
        net.start(service)
    for service in CHAIN:
        wait_for(lambda: bus.stats("demo", service), 30, f"stats of {service}")
    wait_for(lambda: all(bus.get(keys.segment_key("demo", s, "command")) for s in range(4)), 15,
             "commands holding the start")


def test_the_docs_example_moves_the_robot_to_its_goals(net, bus, tmp_path):
    """The snippet, run as a user's script, exits 0, prints every segment's state, and the plant is at the goals."""
    code = docs_snippet()
    assert 8 <= len(code.strip().splitlines()) <= 12, "docs/client.md promises about ten lines"
    start_chain(net, bus)
    script = tmp_path / "move.py"
    script.write_text(code)
    env = {**net.env(), "PYTHONPATH": str(ROOT)}      # the checkout, as an installed package would be
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=120)
    print(proc.stdout)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for s in range(4):
        assert f"segment {s}: clarke (" in proc.stdout, proc.stdout
    seen = re.search(r"(\d+) live services; (\d+) goals; planned ([0-9.]+) s", proc.stdout)
    assert seen, proc.stdout
    assert int(seen.group(1)) >= len(CHAIN) + 1          # the chain and the router
    assert int(seen.group(2)) >= 3                        # one goal per moved segment, from the planner
    # What the snippet asked for, converted as the client converts it, is what the planner published ...
    expected = client_goals(ROBOT, {0: (0.004, -0.002)}, bend={1: (0.8, 1.5)},
                            joints={2: (0.002, 0.000618, -0.001618, -0.001618, 0.000618)})
    for s, goal in expected.items():
        published = bus.get(keys.segment_key("demo", s, "goal"))
        assert published, f"no goal published for segment {s}"
        np.testing.assert_allclose(published[-1]["position"], goal, atol=1e-15)
        # ... and the measured state is there now (mean of the last 20 measured: 0.1 mm sensor noise).
        measured = np.array([m["position"] for m in bus.get(keys.segment_key("demo", s, "measured"))[-20:]])
        assert np.hypot(*(measured.mean(axis=0) - goal)) < 1e-4, (s, measured.mean(axis=0), goal)
    assert not bus.get(keys.segment_key("demo", 3, "goal"))    # segment 3 was not asked to move


def test_the_client_in_process_names_what_did_not_settle_and_follows_stats(net, bus):
    """wait_settled with a 1 nm tolerance times out naming segment 0 and its distance; stats come through subscribe."""
    start_chain(net, bus)
    with clarke.connect(robot="demo", endpoint=net.endpoint) as robot:
        stats = []
        sub = robot.subscribe("stats", stats.append, segment=0)
        state = robot.state(wait_s=5.0)
        assert sorted(state) == [0, 1, 2, 3]
        assert all(0 <= st.received_age_s < 1.0 and len(st.joints) == 5 for st in state.values())
        reply = robot.goto({0: (0.003, 0.001)})
        assert reply["ok"] and set(reply["goals"]) == {"0"}
        with pytest.raises(clarke.SettleTimeout) as info:
            robot.wait_settled(timeout_s=reply["duration"] + 1.0, tolerance_m=1e-9)
        assert re.search(r"segment 0 is [0-9.e-]+ mm from its goal", str(info.value)), str(info.value)
        settled = robot.wait_settled()                          # the default 0.1 mm: it is there
        assert np.hypot(*(np.array(settled[0].clarke) - [0.003, 0.001])) < 3e-4
        wait_for(lambda: stats, 5, "stats through subscribe")
        assert {x.source.split("/")[0] for x in stats} >= {"controller", "trajectory", "sim-plant"}
        assert all(0 in x.message["segments"] for x in stats) and sub.rejected == 0
        with pytest.raises(clarke.GotoRefused) as refused:
            robot.goto(bend={1: (3.0, 0.0)})                     # beyond phi_max: the planner's admission says no
        assert refused.value.reply["ok"] is False and refused.value.reply["error"]


def test_without_a_planner_goto_says_no_planner_answered(net):
    with clarke.connect(robot="demo", endpoint=net.endpoint, watch=False) as robot:
        with pytest.raises(clarke.GotoRefused, match="no planner answered on clarke/demo/planner/goto within 0.5 s"):
            robot.goto({0: (0.001, 0.0)}, timeout_s=0.5)
        report = robot.status(wait_s=0.6)
        assert [e["service"] for e in report["services"]] == ["router"]
