"""CANopen faults on real SocketCAN and the bridge's reaction to each: the bridge as master and the
20 simulated drives (``drive-sim``) as their own process, no control chain (the bridge holds the
drives where they are and re-sends their targets every SYNC), candump as the observer.

One system serves the tests in order; ``clarke reset-faults`` ends each. Times are stretched by
``FAULT_TIME_SCALE`` in the VM (canopen_system.py).
"""

from __future__ import annotations

import time

import pytest

from canopen_system import DRIVES, FAULT_TIME_SCALE, CanopenSystem, assert_rpdos_only_to_enabled_drives
from robot_bridge.canopen402 import cia402
from robot_bridge.tools.canopen_log import pdo_values
from zenoh_harness import wait_for

# The CANopen HIL (marker canopen_vm) runs in the VM with the other vcan tests (bin/test); alone:
# .ci/vm/run-in-vm.sh out/vm -- .venv/bin/python -m pytest tests/vcan -m canopen_vm -v -s
pytestmark = [pytest.mark.vcan, pytest.mark.canopen_vm]
F = FAULT_TIME_SCALE


@pytest.fixture(scope="module")
def system(tmp_path_factory, vcan_interface, candump_path):
    # In the VM the heartbeat every 25 samples (5 s at scale 20), beyond the emulator's stalls.
    s = CanopenSystem(tmp_path_factory.mktemp("canopen-faults"), vcan_interface, candump_path, chain=False, scale=F,
                      heartbeat_samples=10 if F == 1 else 25)
    try:
        wait_for(lambda: (st := s.stats("bridge")) and st["detail"].get("canopen_startup_s")
                 and st["detail"].get("canopen") and st, 60 + 20 * F, "bridge started its drives")
        yield s
        st = s.stats("bridge")
        print(f"bridge at the end: status {st['status']}, events {st['events']}")
    finally:
        s.close()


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
                    and st, 10 + 5 * system.F, f"bridge reports fault:{name}")


def _reset(system, since: float):
    reply = system.reset_faults()
    assert reply["ok"], reply
    after = time.time()
    wait_for(lambda: (st := system.stats("bridge", newer_than=after)) and "fault" not in st["status"]
             and set(st["detail"]["canopen"]["drives"].values()) == {cia402.State.OPERATION_ENABLED.value} and st,
             10 + 5 * system.F, "every drive enabled again")
    return reply


def _running(system):
    """Each test starts with every drive enabled: a reset if an earlier test left a fault."""
    st = wait_for(lambda: system.stats("bridge"), 10 + 5 * system.F, "bridge stats")
    if "fault" in st["status"] or "silent" in st["status"]:
        system.fault({"heartbeat_resume": [[s, j] for s in range(4) for j in range(5)]})
        time.sleep(2 * system.HEARTBEAT)
        _reset(system, time.time())


def test_a_drive_fault_quick_stops_every_drive_within_one_sample_until_reset(system):
    _running(system)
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
          f"statusword (sample {system.TS * 1e3:g} ms); EMCY 0x{emcy.fields['code']:04X}")
    assert reaction <= system.TS * 1.2, reaction
    assert st["detail"]["canopen"]["emcy"], st["detail"]["canopen"]
    t_reset = time.time()
    time.sleep(2 * system.TS)
    assert not [f for f in system.frames() if f.kind == "rpdo1" and seen.t + 2 * system.TS < f.t < t_reset
                and pdo_values(f)[0] != cia402.CW_QUICK_STOP]
    _reset(system, t_reset)
    wait_for(lambda: _first(system.frames(), lambda f: f.kind == "rpdo1" and f.node == node, t_reset),
             10 + 5 * system.F, "the drive commanded again after the reset")


def test_a_heartbeat_stop_is_reported_within_one_and_a_half_periods(system):
    _running(system)
    node = next(n for n, d in DRIVES.items() if (d.segment, d.joint) == (2, 0))
    t0 = time.time()
    system.fault({"heartbeat_stop": [[2, 0]]})
    _wait_fault(system, "S2J0", t0)
    frames = system.frames()
    beats = [f.t for f in frames if f.kind == "heartbeat" and f.node == node and f.t <= time.time()]
    last_beat = max(b for b in beats if b < t0 + system.HEARTBEAT) if beats else t0
    stops = _quick_stops(frames, last_beat, set(DRIVES) - {node})
    assert stops, "no quick stop after the heartbeat stopped"
    reaction = min(stops.values()) - last_beat
    print(f"heartbeat stop: reported (quick stop) {reaction * 1e3:.1f} ms after the last heartbeat "
          f"(period {system.HEARTBEAT * 1e3:g} ms; limit 1.5 periods, plus one sample for the bridge's "
          f"once-per-sample check and one for its receive path)")
    assert reaction <= 1.5 * system.HEARTBEAT + 2 * system.TS, reaction
    system.fault({"heartbeat_resume": [[2, 0]]})
    time.sleep(2 * system.HEARTBEAT)
    _reset(system, time.time())


def test_a_rebooted_drive_is_reconfigured_and_commanded_only_after_reset(system):
    _running(system)
    node = next(n for n, d in DRIVES.items() if (d.segment, d.joint) == (3, 4))
    t0 = time.time()
    system.fault({"reboot": [[3, 4]]})
    _wait_fault(system, "S3J4", t0)
    time.sleep(5 * system.TS)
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
    assert_rpdos_only_to_enabled_drives(frames)


def test_a_rogue_sync_is_a_fault_of_the_bus_within_one_sample(system):
    """Another node on the bus sends SYNC at 1 kHz: the bridge names COB-ID 0x080 (fault:bus, reason
    foreign_sync) and quick-stops every drive within one sample of the first rogue SYNC (issue 26)."""
    import can

    _running(system)
    rogue = can.Bus(interface="socketcan", channel=system.channel)
    try:
        t0 = time.time()
        end = t0 + 3 * system.TS
        while time.time() < end:
            rogue.send(can.Message(arbitration_id=cia402.SYNC_COB_ID, data=b"", is_extended_id=False))
            time.sleep(0.001)
    finally:
        rogue.shutdown()
    st = _wait_fault(system, "bus", t0)
    assert st["detail"]["canopen"]["faults"].get("bus") == "foreign_sync", st["detail"]["canopen"]
    # The fault names the SYNC; the drives' answers to a rogue SYNC that lands between two of the
    # master's may be counted extra_tpdo afterwards (seen once in the VM: the last foreign frame
    # was 0x194), so the counts, not the last frame, show the foreign SYNCs.
    foreign = st["detail"]["canopen"]["foreign"]
    assert foreign["counts"].get("foreign_sync", 0) >= 1, foreign
    print(f"foreign frames while the rogue sent: {foreign['counts']}, the last {foreign['last']}")
    frames = system.frames()
    first = _first(frames, lambda f: f.kind == "sync", t0 - 1e-3)
    stops = _quick_stops(frames, t0, set(DRIVES))
    assert set(stops) == set(DRIVES), sorted(set(DRIVES) - set(stops))
    reaction = min(stops.values()) - first.t
    print(f"rogue SYNC: quick stop {reaction * 1e3:.1f} ms after the first SYNC since the rogue began "
          f"(sample {system.TS * 1e3:g} ms): {reaction / system.TS:.2f} samples")
    assert reaction <= system.TS * 1.2, reaction
    _reset(system, time.time())
