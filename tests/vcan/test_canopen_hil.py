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

from robot_bridge import cia402
from robot_bridge.tools.canopen_log import pdo_values, summary
from zenoh_harness import wait_for

from canopen_system import (DRIVES, F, FINAL_TOLERANCE_M, GOALS, HEARTBEAT, RESULTS, ROBOT, TS, CanopenSystem,
                            k)

pytestmark = pytest.mark.vcan


@pytest.fixture(scope="module")
def system(tmp_path_factory, vcan_interface, candump_path):
    s = CanopenSystem(tmp_path_factory.mktemp("canopen"), vcan_interface, candump_path)
    try:
        wait_for(lambda: (st := s.stats("bridge")) and st["detail"].get("canopen_startup_s") and st,
                 60 + 20 * F, "bridge started its drives")
        yield s
        st = s.stats("bridge")
        print(f"bridge at the end: status {st['status']}, events {st['events']}")
    finally:
        s.close()


def _states(frames) -> dict[int, list[tuple[float, cia402.State | None]]]:
    """Each node's state over time, from its TPDO statuswords and SDO uploads of 0x6041."""
    out: dict[int, list] = {n: [] for n in DRIVES}
    for f in frames:
        if f.kind == "tpdo1":
            out[f.node].append((f.t, cia402.state_of(pdo_values(f)[0])))
        elif f.kind == "sdo_tx" and f.data[:1] in (b"\x4b", b"\x4f") and f.data[1:3] == b"\x41\x60":
            out[f.node].append((f.t, cia402.state_of(int.from_bytes(f.data[4:6], "little"))))
    return out


def _assert_rpdos_only_to_enabled_drives(frames):
    last: dict[int, cia402.State | None] = {}
    for f in frames:
        if f.kind == "tpdo1":
            last[f.node] = cia402.state_of(pdo_values(f)[0])
        elif f.kind == "sdo_tx" and f.data[:1] in (b"\x4b", b"\x4f") and f.data[1:3] == b"\x41\x60":
            last[f.node] = cia402.state_of(int.from_bytes(f.data[4:6], "little"))
        elif f.kind == "heartbeat" and f.fields.get("state") == cia402.NMT_BOOTUP:
            last[f.node] = None
        elif f.kind == "rpdo1":
            assert last.get(f.node) is cia402.State.OPERATION_ENABLED, (f.t, f.node, last.get(f.node))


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
    _assert_rpdos_only_to_enabled_drives(frames)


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


def _first(frames, pred, after: float):
    return next((f for f in frames if f.t > after and pred(f)), None)


def _quick_stops(frames, after: float, nodes) -> dict[int, float]:
    out = {}
    for f in frames:
        if f.t > after and f.kind == "rpdo1" and f.node in nodes and f.node not in out \
                and pdo_values(f)[0] == cia402.CW_QUICK_STOP:
            out[f.node] = f.t
    return out


def _wait_fault(system, name: str, since: float):
    return wait_for(lambda: (st := system.stats("bridge", newer_than=since)) and f"fault:{name}" in st["status"]
                    and st, 10 + 5 * F, f"bridge reports fault:{name}")


def _reset(system, since: float):
    reply = system.reset_faults()
    assert reply["ok"], reply
    wait_for(lambda: (st := system.stats("bridge", newer_than=time.time())) and "fault" not in st["status"]
             and set(st["detail"]["canopen"]["drives"].values()) == {cia402.State.OPERATION_ENABLED.value} and st,
             10 + 5 * F, "every drive enabled again")
    return reply


def test_a_drive_fault_quick_stops_every_drive_within_one_sample_until_reset(system):
    t0 = time.time()
    system.fault({"drive_fault": [[1, 2]]})
    st = _wait_fault(system, "S1J2", t0)
    node = next(n for n, d in DRIVES.items() if (d.segment, d.joint) == (1, 2))
    frames = system.frames()
    seen = _first(frames, lambda f: f.kind == "tpdo1" and f.node == node
                  and cia402.state_of(pdo_values(f)[0]) is cia402.State.FAULT, t0)
    emcy = _first(frames, lambda f: f.kind == "emcy" and f.node == node, t0)
    assert seen is not None and emcy is not None and emcy.fields["code"] != 0
    others = set(DRIVES) - {node}
    stops = _quick_stops(frames, seen.t - 1e-6, others)
    assert set(stops) == others, sorted(others - set(stops))
    reaction = max(stops.values()) - seen.t
    print(f"drive fault: quick stop of all {len(others)} other drives {reaction * 1e3:.1f} ms after the fault "
          f"statusword (sample {TS * 1e3:g} ms); EMCY 0x{emcy.fields['code']:04X}")
    assert reaction <= TS * 1.2, reaction
    assert st["detail"]["canopen"]["emcy"], st["detail"]["canopen"]
    t_reset = time.time()
    time.sleep(2 * TS)
    assert not [f for f in system.frames() if f.kind == "rpdo1" and seen.t + 2 * TS < f.t < t_reset
                and pdo_values(f)[0] != cia402.CW_QUICK_STOP]
    _reset(system, t_reset)
    wait_for(lambda: _first(system.frames(), lambda f: f.kind == "rpdo1" and f.node == node, t_reset),
             10 + 5 * F, "the drive commanded again after the reset")


def test_a_heartbeat_stop_is_reported_within_one_and_a_half_periods(system):
    node = next(n for n, d in DRIVES.items() if (d.segment, d.joint) == (2, 0))
    t0 = time.time()
    system.fault({"heartbeat_stop": [[2, 0]]})
    _wait_fault(system, "S2J0", t0)
    frames = system.frames()
    beats = [f.t for f in frames if f.kind == "heartbeat" and f.node == node and f.t <= time.time()]
    last_beat = max(b for b in beats if b < t0 + HEARTBEAT) if beats else t0
    stops = _quick_stops(frames, last_beat, set(DRIVES) - {node})
    assert stops, "no quick stop after the heartbeat stopped"
    reaction = min(stops.values()) - last_beat
    print(f"heartbeat stop: reported (quick stop) {reaction * 1e3:.1f} ms after the last heartbeat "
          f"(period {HEARTBEAT * 1e3:g} ms, limit 1.5 periods + one sample)")
    assert reaction <= 1.5 * HEARTBEAT + TS * 1.2, reaction
    system.fault({"heartbeat_resume": [[2, 0]]})
    time.sleep(2 * HEARTBEAT)
    _reset(system, time.time())


def test_a_rebooted_drive_is_reconfigured_and_commanded_only_after_reset(system):
    node = next(n for n, d in DRIVES.items() if (d.segment, d.joint) == (3, 4))
    t0 = time.time()
    system.fault({"reboot": [[3, 4]]})
    _wait_fault(system, "S3J4", t0)
    time.sleep(5 * TS)
    frames = system.frames()
    boot = _first(frames, lambda f: f.kind == "heartbeat" and f.node == node and f.fields["state"] == 0, t0)
    assert boot is not None
    assert not [f for f in frames if f.kind == "rpdo1" and f.node == node and f.t > boot.t], "commanded after reboot"
    t_reset = time.time()
    _reset(system, t_reset)
    frames = system.frames()
    config = [f for f in frames if f.kind == "sdo_rx" and f.node == node and f.t > t_reset]
    first_rpdo = _first(frames, lambda f: f.kind == "rpdo1" and f.node == node, t_reset)
    assert config and first_rpdo is not None and config[0].t < first_rpdo.t
    # The mapping is written again (0x1600 / 0x1A00) before the drive gets a target.
    written = {int.from_bytes(f.data[1:3], "little") for f in config if f.t < first_rpdo.t}
    assert {0x1600, 0x1A00, 0x6060} <= written, sorted(map(hex, written))
    _assert_rpdos_only_to_enabled_drives(frames)
