"""The bridge's promises under a hostile command stream, as real processes with a real bus log.

A 2 kHz stream of valid commands that jump between the two ends of the workspace: the bus must
show about one frame set per segment per sample time at most (a cell rate limit, see
``Bridge._due_s``), and no joint target moving faster than the
rate limit ``r`` over any window.
"""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest

from common import keys, schema
from common.config import Settings
from common.robot import paper_demo
from robot_bridge.bridge import SEND_INTERVAL, SEND_TOLERANCE

from zenoh_harness import wait_for

pytestmark = pytest.mark.integration
ROBOT = paper_demo()
FW = ROBOT.framework
TS = FW.sample_time_s
RATE_LIMIT = Settings().rate_limit_factor * FW.v_max_m_s
LSB = 1e-6


def frame_sets(log_path):
    """(time, segment, joint targets) per command frame set, timed by its first frame's hand-over."""
    import can

    from robot_bridge import clarke_can as cp

    first: dict[int, tuple[float, list]] = {}
    out = []
    for msg in can.CanutilsLogReader(str(log_path)):
        frame = cp.Frame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_fd)
        if cp.parse_id(frame.arbitration_id, frame.is_extended_id)[0] != cp.Kind.COMMAND:
            continue
        cmd = cp.decode(frame)
        if cmd.frame_index == 0:
            first[cmd.segment] = (msg.timestamp, list(cmd.targets_m))
        elif cmd.segment in first:
            t, targets = first.pop(cmd.segment)
            out.append((t, cmd.segment, np.array(targets + list(cmd.targets_m))))
    return out


def k(segment, kind):
    return keys.segment_key("demo", segment, kind)


def test_a_2khz_command_stream_gets_one_frame_set_per_sample_and_the_rate_rule_over_every_window(net, bus, tmp_path):
    """2 kHz of valid commands on segments 0 and 1: at most one frame set per sample slot, no joint faster than r over any window, the rest coalesced."""
    log = tmp_path / "bus.candump"
    net.start("bridge", bus_log=str(log))
    bus.subscribe("clarke/demo/**")
    wait_for(lambda: all(bus.get(k(s, "measured")) for s in range(4)), 20, "measured from the bridge")
    edge = 0.95 * 0.01 * FW.phi_max_rad
    targets = [np.array([edge, 0.0]), np.array([-edge, 0.0])]
    pubs = {s: bus.session.declare_publisher(k(s, "command")) for s in (0, 1)}
    sent, seq = 0, 0
    t_end = time.monotonic() + 2.0
    next_t = time.monotonic()
    while time.monotonic() < t_end:
        for s, pub in pubs.items():
            pub.put(schema.encode("command", seq, time.time_ns(), position=targets[seq % 2]))
        sent += 1
        seq += 1
        next_t += 0.0005
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    rate_hz = sent / 2.0
    time.sleep(0.3)
    stats = wait_for(lambda: (st := bus.stats("demo", "bridge")) and st["events"].get("coalesced") and st, 5,
                     "bridge stats with coalesced commands")
    for pub in pubs.values():
        pub.undeclare()
    net.stop_all()
    assert rate_hz > 1500, f"the test sent only {rate_hz:.0f} commands/s per segment"

    sets = frame_sets(log)
    for s in (0, 1):
        mine = [(t, j) for t, seg, j in sets if seg == s]
        times = np.array([t for t, _ in mine])
        joints = np.array([j for _, j in mine])
        assert len(mine) > 100, f"segment {s}: only {len(mine)} frame sets"
        # The send gate (Bridge._due_s): a cell rate limit of interval T = 0.9 Ts, tolerance
        # tau = Ts/2: any window W holds at most 1 + (W + tau) / T sets, none closer than
        # T - tau. Log times are wall-clock at hand-over, the gate's monotonic: 0.2 ms slack.
        T, tau = SEND_INTERVAL * TS, SEND_TOLERANCE * TS
        gaps = np.diff(times)
        assert gaps.min() >= T - tau - 0.2e-3, f"segment {s}: two frame sets {gaps.min() * 1e3:.2f} ms apart"
        for window in (TS, 10 * TS, 100 * TS):
            counts = np.searchsorted(times, times + window - 0.2e-3) - np.arange(len(times))
            assert counts.max() <= 1 + (window + tau) / T, (s, window, counts.max())
        # Every window: each pair of frame sets up to 1 s apart.
        worst = 0.0
        for i in range(len(mine)):
            j_end = np.searchsorted(times, times[i] + 1.0, side="right")
            steps = np.abs(joints[i + 1:j_end] - joints[i]).max(axis=1)
            allowed = RATE_LIMIT * (times[i + 1:j_end] - times[i] + 0.1e-3) + 2 * LSB
            if steps.size:
                worst = max(worst, float((steps / allowed).max()))
        assert worst <= 1.0, f"segment {s}: a joint target moved {worst:.2f} x the rate limit over some window"
        print(f"segment {s}: {rate_hz:.0f} commands/s in, {len(mine) / (times[-1] - times[0]):.1f} frame sets/s "
              f"out, closest {np.diff(times).min() * 1e3:.2f} ms apart, fastest joint over any window "
              f"{worst:.3f} x r (r = {RATE_LIMIT:.2f} m/s)")
        span = times[-1] - times[0]
        assert len(mine) <= 1 + (span + tau) / T
    assert stats["events"]["coalesced"] > 0.5 * sent, stats["events"]
