"""CANopen CiA 402 on real SocketCAN: the bridge as master, 20 simulated drives (``drive-sim``) as
their own process, candump as the independent observer; the log decoded with the shipped EDS.

Times are stretched by ``TIME_SCALE`` in the VM exactly as in test_hil.py (its docstring says
why): sample time, PT1 time constant, heartbeat period and timeouts times F, v_max / F,
a_max / F^2. One system serves the tests in order: start-up, the paper's motion, then each
fault with its reaction and ``clarke reset-faults`` after it. The SDO refusal gets a start of
its own (test_canopen_startup_errors.py).
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from robot_bridge.canopen402 import cia402
from robot_bridge.tools.canopen_log import pdo_values, summary
from zenoh_harness import wait_for

from canopen_system import (DRIVES, F, FINAL_TOLERANCE_M, GOALS, RESULTS, ROBOT, TS, CanopenSystem,
                            assert_rpdos_only_to_enabled_drives, k)

# The CANopen HIL (marker canopen_vm) runs in the VM with the other vcan tests (bin/test); alone:
# .ci/vm/run-in-vm.sh out/vm -- .venv/bin/python -m pytest tests/vcan -m canopen_vm -v -s
pytestmark = [pytest.mark.vcan, pytest.mark.canopen_vm]


@pytest.fixture(scope="module")
def system(tmp_path_factory, vcan_interface, candump_path):
    # Heartbeats are not what this module tests: in the VM every 25 samples (10 s at scale 40, the
    # largest heartbeat_period_s there is; 50 samples was refused as a bad setting).
    s = CanopenSystem(tmp_path_factory.mktemp("canopen"), vcan_interface, candump_path,
                      heartbeat_samples=10 if F == 1 else 25)
    try:
        wait_for(lambda: (st := s.stats("bridge")) and st["detail"].get("canopen_startup_s")
                 and st["detail"].get("canopen") and st, 60 + 20 * F, "bridge started its drives")
        yield s
        st = s.stats("bridge")
        print(f"bridge at the end: status {st['status']}, events {st['events']}")
    finally:
        s.close()


def test_start_up_brings_20_drives_to_operation_enabled(system):
    st = system.stats("bridge")
    took = st["detail"]["canopen_startup_s"]
    drives = st["detail"]["canopen"]["drives"]
    print(f"CANopen start-up of {len(drives)} drives on {system.channel}: {took:.3f} s (time scale {F:g})")
    (RESULTS / "canopen-startup.txt").write_text(f"{len(drives)} drives: {took:.3f} s, time scale {F:g}\n") \
        if RESULTS.is_dir() else None
    assert len(drives) == 20 and set(drives.values()) == {cia402.State.OPERATION_ENABLED.value}, drives
    frames = system.frames()
    boot = {f.node for f in frames if f.kind == "heartbeat" and f.fields["state"] == cia402.NMT_BOOTUP}
    assert boot == set(DRIVES)
    nmt = [f.fields["command"] for f in frames if f.kind == "nmt"]
    assert nmt[:2] == [0x82, 0x01], nmt
    assert_rpdos_only_to_enabled_drives(frames)


def test_the_paper_motion_over_canopen_reaches_its_goals(system):
    wait_for(lambda: all(system.bus.get(k(s, "command")) for s in range(4)), 30 + 3 * F, "commands flowing")
    args = []
    for s, (phi, theta) in GOALS.items():
        args += ["--bend", str(s), str(phi), str(theta)]
    proc = system.procs.run_cli("goto", *args, timeout=60 + 6 * F, **system.settings)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    time.sleep(json.loads(proc.stdout)["duration"] + 3 * 0.2 * F + 2 * TS)
    for s, (phi, theta) in GOALS.items():
        layout = ROBOT.segments[s].layout
        goal = layout.joints_from_clarke([0.01 * phi * np.cos(theta), 0.01 * phi * np.sin(theta)])
        measured = np.array([m["joints"] for m in system.bus.get(k(s, "measured"))[-10:]])
        assert np.abs(measured.mean(axis=0) - goal).max() < FINAL_TOLERANCE_M, (s, measured.mean(axis=0), goal)


def test_every_rpdo_target_is_the_decoder_of_a_recorded_command_within_one_count(system):
    observed = {s: system.bus.get(k(s, "command")) for s in range(4)}
    implied = {s: np.array([ROBOT.segments[s].layout.joints_from_clarke(m["position"]) for m in observed[s]])
               for s in range(4)}
    first = min(m[0]["stamp"] for m in observed.values()) * 1e-9
    last = min(m[-1]["stamp"] for m in observed.values()) * 1e-9
    st = system.stats("bridge")
    clamped = sum(v for key, v in st["events"].items() if key.startswith("clamped_"))
    # Each node's commanded positions in counts, sorted once (a candump log holds thousands of RPDOs).
    counts = {n: np.sort(np.array([d.counts(x) for x in implied[d.segment][:, d.joint]])) for n, d in DRIVES.items()}
    matched = unmatched = 0
    previous = {}
    for f in system.frames():
        if f.kind != "rpdo1" or not first + 3 * TS < f.t < last:
            continue
        control, target = pdo_values(f)
        near = counts[f.node][np.clip(np.searchsorted(counts[f.node], target) - 1, 0, None):][:2]
        held = previous.get(f.node) == target
        previous[f.node] = target
        if len(near) and np.abs(near - target).min() <= 1:
            matched += 1
        elif not held:     # a target is re-sent every SYNC until the next command
            unmatched += 1
    print(f"RPDO targets: {matched} matched a recorded command within one count, {unmatched} did not "
          f"(bridge clamped {clamped})")
    assert matched > 200 and unmatched <= 5 * clamped + 0.01 * matched, (matched, unmatched, clamped)


def test_the_sync_period_holds_within_ten_percent_on_average(system):
    frames = system.frames()
    t = np.array([f.t for f in frames if f.kind == "sync"])
    gaps = np.diff(t)
    figures = summary(frames)["sync_interval_ms"]
    line = (f"SYNC: {len(t)} frames, mean {gaps.mean() * 1e3:.3f} ms (Ts {TS * 1e3:g} ms), p50 {figures['p50']} ms, "
            f"p99 {figures['p99']} ms, max {figures['max']} ms")
    print(line)
    if RESULTS.is_dir():
        (RESULTS / "canopen-sync.txt").write_text(line + "\n")
    assert abs(gaps.mean() - TS) <= 0.1 * TS, line
