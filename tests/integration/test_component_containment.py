"""A lab's controller that misbehaves is contained by the controller service (issue 21): real processes.

The bridge (with the simulated actuator nodes on its virtual bus and a candump log of every
frame), the trajectory service and the controller run as separate processes over real Zenoh on
loopback; the trajectory and the controller serve segments 0 and 1. Segment 0's controller is a class of
tests/component_helpers.py, loaded as ``component_helpers:<Class>`` through ``PYTHONPATH`` from a
robot file: one that raises on every step, one that returns NaN, one that sleeps 50 ms (the
budget is half the 10 ms sample). In each: no command is ever published for segment 0, no
command frame of segment 0 reaches the bus (its nodes hold), segment 1 is commanded on the bus, the controller stays alive, its status names segment
and component, the events count the failures by kind, its stats carry the component's step
time, and the log says it once, then with a count (the rate limit's interval is 10 s).
"""

from __future__ import annotations

import time

import can
import pytest

from common import keys
from robot_bridge.clarke_can import can_ids

from zenoh_harness import ROOT, wait_for

pytestmark = pytest.mark.integration
PAPER = (ROOT / "common/data/paper_demo.toml").read_text()


def k(segment, kind):
    return keys.segment_key("demo", segment, kind)


def command_frames_by_segment(log) -> dict[int, int]:
    """Command frames per segment in a candump log (the project's CAN protocol, docs/can-protocol.md)."""
    out: dict[int, int] = {}
    for msg in can.CanutilsLogReader(str(log)):
        kind, segment, _, _ = can_ids.parse_id(msg.arbitration_id, msg.is_extended_id)
        if kind == can_ids.Kind.COMMAND:
            out[segment] = out.get(segment, 0) + 1
    return out


def _robot_file(tmp_path, component: str):
    text = PAPER.replace("distance_m = 0.01\n", f'distance_m = 0.01\ncontroller = {{ component = "{component}" }}\n', 1)
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("cls,kind", [("Raiser", "raised"), ("NanReturner", "non_finite"), ("Sleeper", "too_slow")])
def test_a_misbehaving_controller_publishes_nothing_and_the_service_lives_on(net, bus, tmp_path, monkeypatch,
                                                                           cls, kind):
    monkeypatch.setenv("PYTHONPATH", str(ROOT / "tests"))
    name = f"component_helpers:{cls}"
    path = _robot_file(tmp_path, name)
    bus.subscribe("clarke/demo/**")
    log = tmp_path / "bus.candump"
    net.start("bridge", robot_file=path, bus_log=str(log))
    net.start("trajectory", segments="0-1", robot_file=path)
    ctl = net.start("controller", segments="0-1", robot_file=path)
    wait_for(lambda: len(bus.get(k(1, "command"))) > 20, 20, "commands for segment 1")
    expected = f"component_error:0:{name}"

    def failing_stats():
        found = [m for key, v in list(bus.messages.items()) if key.startswith("clarke/demo/stats/controller/")
                 for _, m in v if isinstance(m, dict) and expected in m.get("status", "").split()]
        return found[-1] if found else None

    stats = wait_for(failing_stats, 10, f"status {expected}")
    print(f"{name}: status {stats['status']!r}, events {stats['events']}, step time "
          f"{stats['latency_us'][f'component_step:{name}']}, p step time {stats['latency_us'].get('component_step:p')}")
    time.sleep(1.0)
    assert ctl.poll() is None, net.log(ctl)[-3000:]
    assert bus.get(k(0, "command")) == []
    assert len(bus.get(k(0, "measured"))) > 50       # the bridge reports the held segment all along
    net.stop_all()
    frames = command_frames_by_segment(log)
    print(f"command frames on the bus per segment: {frames}")
    assert frames.get(0, 0) == 0 and frames.get(1, 0) > 40, frames
    assert stats["events"]["component_error"] >= 1 and stats["events"][f"component_error:{kind}"] >= 1
    assert stats["latency_us"][f"component_step:{name}"]["count"] >= 1
    assert stats["detail"]["controllers"] == {"0": name, "1": "p"}
    if cls == "Sleeper":
        assert stats["latency_us"][f"component_step:{name}"]["p50"] >= 50_000
    lines = [line for line in net.log(ctl).splitlines() if "no command, the segment holds" in line]
    assert lines and f"segment 0: controller '{name}'" in lines[0] and f"({kind})" in lines[0], lines
    # Once per kind, then with a count (and the stop writes the summary of what it still held back).
    assert all("more like this" in line or " suppressed " in line for line in lines[1:]), lines
