"""A recording answers "why did the robot do that" (issue 21): real processes, a lab's controller.

A controller class written to a temporary folder outside the project runs in the networked
demo (``PYTHONPATH`` plus ``--controller module:Class``) with
``controller_delay_compensation = "none"``. Every recorded command names the ``desired`` and
``measured`` messages it was computed from (``desired_seq``, ``measured_seq``); the class's law
applied to exactly those recorded messages gives the command, to 1e-12. Every desired state of
the motion names the recorded goal it follows (``goal_seq``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from common import keys, schema
from recordings.recording import read_raw

from zenoh_harness import ROOT

pytestmark = pytest.mark.integration

LAW = textwrap.dedent('''
    """A lab's controller: PT1 feed-forward plus a proportional term, without memory."""


    class Law:
        def __init__(self, context, gain: float = 3.0):
            self.t1 = context.plant_time_constant_s
            self.gain = gain

        def reset(self):
            pass

        def step(self, desired, measured, t):
            p, v = desired.position, desired.velocity
            return tuple(p[i] + self.t1 * v[i] + self.gain * (p[i] - measured[i]) for i in range(2))
''')


def law(t1: float, gain: float, desired: dict, measured: dict) -> list[float]:
    """The same law, written again here: the command of one recorded desired and measured message [m]."""
    p, v, m = desired["position"], desired["velocity"], measured["position"]
    return [p[i] + t1 * v[i] + gain * (p[i] - m[i]) for i in range(2)]


@pytest.fixture(scope="module")
def traced_demo(tmp_path_factory):
    lab = tmp_path_factory.mktemp("elsewhere")
    (lab / "tracelab.py").write_text(LAW)
    out = tmp_path_factory.mktemp("traced")
    env = dict(os.environ, PYTHONPATH=str(lab), CLARKE_CONTROLLER_DELAY_COMPENSATION="none")
    proc = subprocess.run([sys.executable, "-m", "cli.main", "demo", "--out", str(out), "--seed", "2",
                           "--settle", "1.0", "--controller", "tracelab:Law"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, json.loads((out / "summary.json").read_text())


def _by_seq(raw) -> dict[tuple[int, str], dict[int, dict]]:
    """Decoded messages of the recording by (segment, kind), then by seq."""
    out: dict[tuple[int, str], dict[int, dict]] = {}
    for topic, message in raw.messages:
        try:
            _, segment, kind = keys.parse_segment_key(topic)
        except Exception:
            continue
        msg = schema.decode(kind, message.data)
        out.setdefault((segment, kind), {})[msg["seq"]] = msg
    return out


def test_every_recorded_command_is_the_lab_law_of_the_inputs_it_names(traced_demo):
    out, summary = traced_demo
    raw = read_raw(out / "recording.mcap")
    t1 = raw.robot.plant.time_constant_s
    msgs = _by_seq(raw)
    checked, worst = 0, 0.0
    for s in range(len(raw.robot.segments)):
        commands = list(msgs[s, "command"].values())
        assert len(commands) > 300, (s, len(commands))
        for cmd in commands:
            d = msgs[s, "desired"][cmd["desired_seq"]]       # KeyError: an input the recording lacks
            m = msgs[s, "measured"][cmd["measured_seq"]]
            assert d["stamp"] <= cmd["stamp"] and m["stamp"] <= cmd["stamp"]
            err = np.abs(np.subtract(cmd["position"], law(t1, 3.0, d, m))).max()
            worst = max(worst, err)
            checked += 1
    print(f"{checked} commands checked against the law of their recorded inputs; largest difference {worst:.3g} m")
    assert worst <= 1e-12
    assert summary["overall"]["segments"] == 4
    for e in summary["segments"]:
        assert e["closed_loop"]["final_m"] < 1e-4, e


def test_every_desired_state_of_the_motion_names_the_recorded_goal_it_follows(traced_demo):
    out, _ = traced_demo
    raw = read_raw(out / "recording.mcap")
    msgs = _by_seq(raw)
    for s in range(len(raw.robot.segments)):
        goals = msgs[s, "goal"]
        desired = sorted(msgs[s, "desired"].values(), key=lambda m: m["seq"])
        following = [d for d in desired if "goal_seq" in d]
        assert following and set(d["goal_seq"] for d in following) <= set(goals), (s, sorted(goals))
        first = following[0]
        assert all("goal_seq" not in d for d in desired if d["seq"] < first["seq"])   # the hold before
        assert all("goal_seq" in d for d in desired if d["seq"] > first["seq"])       # and never lost after
        goal = goals[following[-1]["goal_seq"]]
        np.testing.assert_allclose(following[-1]["position"], goal["position"], atol=1e-12)
