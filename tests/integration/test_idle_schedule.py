"""An idle system keeps the simulated bus's schedule (issue 9, finding 2): real processes, a real bus log.

The bridge runs on the virtual bus with the simulated actuators embedded and a candump log,
and nobody sends a goal. For 30 s the log must show every node's heartbeat within 1.5
heartbeat periods of the previous one and its feedback at the feedback rate (the log stamps
received frames with their send time, so this is the simulator's schedule), and the bridge
must report no silent node at any time, start-up included.

Two systems: the bridge alone (only the simulator's schedule and the bridge's view of it),
and the idle control loop of the issue (controller and trajectory service too: the
controller holds the straight pose and commands once per ``measured``).
"""

from __future__ import annotations

import time
from collections import defaultdict

import can
import numpy as np
import pytest

from common import keys
from common.config import Settings
from robot_bridge import clarke_can as cp
from simulators.actuator_service import EMBEDDED_FEEDBACK_SAMPLES

from zenoh_harness import wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timing]
IDLE_S = 30.0
SETTINGS = Settings()
HEARTBEAT_S = SETTINGS.heartbeat_period_s
# The simulated bus embedded in the bridge reports every EMBEDDED_FEEDBACK_SAMPLES samples.
FEEDBACK_S = SETTINGS.sim_feedback_period_s or EMBEDDED_FEEDBACK_SAMPLES * (SETTINGS.sample_time_s or 0.01)
NODES = [(s, j) for s in range(4) for j in range(5)]


def _send_times(log_path, t0: float, t1: float) -> dict[int, dict[tuple[int, int], np.ndarray]]:
    """Send times [s] of heartbeat and feedback frames per node within [t0, t1], from a candump log."""
    out: dict[int, dict[tuple[int, int], list[float]]] = {cp.Kind.HEARTBEAT: defaultdict(list),
                                                          cp.Kind.FEEDBACK: defaultdict(list)}
    for msg in can.CanutilsLogReader(str(log_path)):
        if not t0 <= msg.timestamp <= t1:
            continue
        kind, s, j, _ = cp.parse_id(msg.arbitration_id, msg.is_extended_id)
        if kind in out:
            out[kind][s, j].append(msg.timestamp)
    return {kind: {node: np.sort(v) for node, v in nodes.items()} for kind, nodes in out.items()}


def _idle(net, bus, log, ready) -> dict:
    """Wait for ``ready``, stay idle for IDLE_S, stop the bridge (closing its log) and check the log and stats."""
    wait_for(ready, 30, "the system to start")
    t0 = time.time()
    time.sleep(IDLE_S)
    t1 = time.time()
    # A stats message published after the window covers all of it.
    stats = wait_for(lambda: (s := bus.stats("demo", "bridge")) and s["stamp"] * 1e-9 > t1 + 0.3 and s, 5,
                     "bridge stats after the window")
    bridge = next(proc for name, proc, _ in net.procs if name == "bridge")
    assert net.stop(bridge) < 2.0
    times = _send_times(log, t0, t1)
    beats, feedback = times[cp.Kind.HEARTBEAT], times[cp.Kind.FEEDBACK]
    assert sorted(beats) == NODES and sorted(feedback) == NODES
    # The log holds what the bridge received; a receive backlog leaves the window's end out.
    behind = t1 - max(t[-1] for t in beats.values())
    assert behind < 2 * HEARTBEAT_S, f"the bridge's log ends {behind:.2f} s before the window: its receive lagged"
    slow = {f"S{s}J{j}": round(float(np.diff(t).max()), 3) for (s, j), t in beats.items()
            if np.diff(t).max() > 1.5 * HEARTBEAT_S}
    assert not slow, f"heartbeat intervals above 1.5 x {HEARTBEAT_S} s on the bus: {slow}"
    for node, t in beats.items():
        assert len(t) >= IDLE_S / HEARTBEAT_S - 1, (node, len(t))
    rates = {f"S{s}J{j}": round(len(t) / IDLE_S, 1) for (s, j), t in feedback.items()}
    intervals = np.concatenate([np.diff(t) for t in beats.values()])
    print(f"idle {IDLE_S:.0f} s: heartbeat intervals p50 {np.median(intervals) * 1e3:.1f} ms, "
          f"max {intervals.max() * 1e3:.1f} ms (limit {1.5 * HEARTBEAT_S * 1e3:.0f}); feedback "
          f"{min(rates.values())}-{max(rates.values())} frames/s per node; "
          f"node_silent {stats['events'].get('node_silent', 0)}, hold {stats['events'].get('hold', 0)}")
    assert min(rates.values()) >= 0.95 / FEEDBACK_S, f"feedback frames per second below the rate: {rates}"
    assert stats["events"].get("node_silent", 0) == 0, stats["events"]
    return stats


def test_the_bridge_alone_sees_every_heartbeat_in_time_for_30_s(net, bus, tmp_path):
    """Bridge and simulated bus idle for 30 s: heartbeat intervals on the bus <= 1.5 periods, feedback at its rate, no silent node."""
    bus.subscribe("clarke/demo/**")
    log = tmp_path / "bus.log"
    net.start("bridge", bus_log=str(log))
    _idle(net, bus, log, lambda: (s := bus.stats("demo", "bridge")) and s["status"] == "ok")


def test_an_idle_control_loop_keeps_every_heartbeat_within_one_and_a_half_periods_for_30_s(net, bus, tmp_path):
    """Bridge, controller and trajectory idle for 30 s (commands once per measured): the same bounds hold and no node is ever silent."""
    bus.subscribe("clarke/demo/**")
    log = tmp_path / "bus.log"
    net.start("bridge", bus_log=str(log))
    net.start("controller")
    net.start("trajectory")
    _idle(net, bus, log, lambda: all(bus.get(keys.segment_key("demo", s, "command")) for s in range(4)))
