"""One segment's flood must not degrade the others: real processes, a hostile flooding process.

The chain (the sim-plant stand-in, controller, trajectory, planner) moves all four segments
twice over the same distance: once undisturbed, once while another process publishes about
13,000 valid ``measured`` messages per second on segment 0. Segments 1-3 must track within 20%
of the undisturbed motion, and everything the controller did not use must be counted.

The plant is the sim-plant service, not the bridge with its embedded simulated bus: on a
2-core machine the flood itself (its publisher takes about a core, and three services receive
it) leaves the bridge process, which needs most of a core for 20 simulated nodes at 100 Hz,
too little CPU, and the loop degrades for that reason, not for a shared input. The bridge's
data path is what the lean data path work addresses; this test checks the inputs' isolation.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from common import keys

from zenoh_harness import ROOT, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timing]
OTHERS = (1, 2, 3)
FLOOD_RATE_HZ = 13_000

FLOOD = textwrap.dedent("""
    import sys, time, zenoh
    from common import schema
    endpoint, seconds, rate = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    with zenoh.open(conf) as session:
        pub = session.declare_publisher("clarke/demo/0/measured")
        time.sleep(0.5)
        n, t0 = 0, time.monotonic()
        while (el := time.monotonic() - t0) < seconds:
            while n < el * rate:
                pub.put(schema.encode("measured", n, time.time_ns(), position=[0.0, 0.0], joints=[0.0] * 5))
                n += 1
            time.sleep(0.001)
        pub.undeclare()
        print(n, n / seconds, flush=True)
""")


def k(segment, kind):
    return keys.segment_key("demo", segment, kind)


def tracking_rms(bus, segment, t0_ns, t1_ns) -> float:
    """RMS over [t0, t1] of |desired - measured| in Clarke coordinates, desired interpolated at each measured stamp."""
    desired = [m for m in bus.get(k(segment, "desired")) if isinstance(m, dict)]
    measured = [m for m in bus.get(k(segment, "measured")) if isinstance(m, dict) and t0_ns <= m["stamp"] <= t1_ns]
    ds = np.array([m["stamp"] for m in desired], dtype=float)
    dp = np.array([m["position"] for m in desired])
    ms = np.array([m["stamp"] for m in measured], dtype=float)
    mp = np.array([m["position"] for m in measured])
    interp = np.column_stack([np.interp(ms, ds, dp[:, i]) for i in range(2)])
    return float(np.sqrt(np.mean(np.sum((interp - mp) ** 2, axis=1))))


def goto(net, goals) -> dict:
    import json

    args = [a for s, (phi, theta) in goals.items() for a in ("--bend", str(s), str(phi), str(theta))]
    proc = net.run_cli("goto", *args, "--timeout", "5")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    try:
        return json.loads(proc.stdout)
    except json.JSONDecodeError as exc:
        raise AssertionError(f"goto printed no JSON reply ({exc}): stdout {proc.stdout!r}, stderr {proc.stderr!r}")


# realtime_priority > 0 also moves the controller's measured callbacks onto Zenoh's receiving threads
@pytest.mark.parametrize("realtime_priority", ["0", "10"], ids=["normal", "realtime"])
def test_a_flood_on_segment_0_leaves_the_other_segments_tracking_as_before(net, bus, realtime_priority):
    """13,000 valid measured/s on segment 0 during a motion: segments 1-3 track within 20% of the same motion without it."""
    for service in ("sim-plant", "controller", "trajectory", "planner"):
        net.start(service, realtime_priority=realtime_priority)
    for s in OTHERS:
        for kind in ("desired", "measured"):
            bus.subscribe(k(s, kind))
    bus.subscribe("clarke/demo/stats/controller/**")
    wait_for(lambda: all(bus.get(k(s, "desired")) for s in OTHERS), 30, "desired streams")
    out = {"goal": {s: (1.0, 0.5 + s) for s in range(4)}, "back": {s: (0.0, 0.0) for s in range(4)}}
    rms = {}
    flood = None
    for run, goals in (("quiet", out["goal"]), ("flood", out["back"])):
        if run == "flood":
            duration_guess = 6.0
            # At the lowest CPU priority: the flooder's own CPU (about a core) is not what is
            # tested, the services' handling of its messages is (on 2 cores it starved them).
            flood = subprocess.Popen(["nice", "-n", "19", sys.executable, "-c", FLOOD, net.endpoint,
                                      str(duration_guess), str(FLOOD_RATE_HZ)],
                                     cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            time.sleep(1.0)                                    # the flood is running before the motion starts
        reply = goto(net, goals)
        start, end = reply["start_stamp"], reply["start_stamp"] + int(reply["duration"] * 1e9)
        wait_for(lambda: time.time_ns() > end + int(0.3e9), reply["duration"] + 10, f"the {run} motion to end")
        rms[run] = {s: tracking_rms(bus, s, start, end) for s in OTHERS}
        if run == "flood":
            stdout, stderr = flood.communicate(timeout=20)
            assert flood.returncode == 0, stderr
            sent, rate = stdout.split()
            # The flood's own precondition: it ran at least at 60% of its pace (at nice 19 on a busy
            # 2-core machine it made 8691/s once); what is judged is the other segments' tracking.
            assert float(rate) > 0.6 * FLOOD_RATE_HZ, f"the flood reached only {float(rate):.0f}/s"
            assert reply["duration"] < duration_guess - 1.0, "the motion outlasted the flood"
    stats = wait_for(lambda: bus.stats("demo", "controller"), 5, "controller stats")
    print("tracking RMS [mm] quiet", {s: round(v * 1e3, 4) for s, v in rms["quiet"].items()},
          "flood", {s: round(v * 1e3, 4) for s, v in rms["flood"].items()})
    print("controller dropped", stats["dropped"], "rejected", stats["rejected"],
          "measured_to_command", stats["latency_us"].get("measured_to_command"))
    for s in OTHERS:
        assert rms["flood"][s] <= 1.2 * rms["quiet"][s], (s, rms)
    # What the controller did not act on is counted, not silently lost.
    counted = (stats["dropped"].get("queue_full:measured", 0) + stats["dropped"].get("superseded:measured", 0)
               + sum(stats["rejected"].values()))
    assert counted > 0
