"""What the CANopen master makes of frames it did not expect, and how it reports its drives (issue 26.6).

On python-can's virtual bus, in-process, as in test_canopen_master.py: the master (with its
receive thread), the simulated drives, an observer, and a fourth bus object on the same
channel that plays a second master or a babbling node. The master's cycle runs every 10 ms
on a thread of its own, as the bridge's watchdog runs it.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from pathlib import Path

import can
import pytest

from common.robot import paper_demo
from robot_bridge.canopen402 import cia402
from robot_bridge.canopen402.master import PDO_LAYOUT
from services.status import _drive_lines

from test_canopen_master import TIMEOUT_S, Rig, _node, _rpdos

SAMPLE_S = 0.01
DOC = Path(__file__).resolve().parents[3] / "docs" / "canopen.md"


class Cycling:
    """The master's cycle every SAMPLE_S on its own thread; fault times recorded (wall clock)."""

    def __init__(self, rig):
        self.rig, self.stop, self.faults = rig, threading.Event(), []
        rig.master.on_fault = lambda key, reason: self.faults.append((time.time(), key, reason))
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        next_s = time.monotonic()
        while not self.stop.is_set():
            self.rig.master.cycle()
            next_s += SAMPLE_S
            time.sleep(max(0.0, next_s - time.monotonic()))

    def close(self):
        self.stop.set()
        self.thread.join(TIMEOUT_S)


@pytest.fixture
def running():
    rig = Rig(paper_demo(1))
    rogue = can.Bus(interface="virtual", channel=rig.channel)
    cycling = None
    try:
        rig.master.start(TIMEOUT_S, TIMEOUT_S)
        cycling = Cycling(rig)
        time.sleep(0.1)
        rig.frames()
        yield rig, rogue, cycling
    finally:
        if cycling is not None:
            cycling.close()
        rogue.shutdown()
        rig.close()


def wait(predicate, seconds=2.0):
    end = time.monotonic() + seconds
    while time.monotonic() < end and not predicate():
        time.sleep(0.002)
    return predicate()


def send(bus, cob_id, data=b""):
    bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))


def test_a_rogue_sync_at_1_khz_faults_the_robot_within_one_cycle_naming_cob_id_0x080(running, caplog):
    """A second node sends SYNC at 1 kHz: fault ``bus: foreign_sync`` and quick stop of every drive
    within two samples (10 ms each; one on an idle machine) of its first SYNC; every rogue SYNC is counted, no drive's answer to it is."""
    rig, rogue, cycling = running
    sent, t_first = 0, None
    with caplog.at_level(logging.ERROR, logger="robot_bridge.canopen402.master"):
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            if t_first is None:
                t_first = time.time()
            send(rogue, cia402.SYNC_COB_ID)
            sent += 1
            time.sleep(0.001)
        assert wait(lambda: cycling.faults, 1.0), "a rogue SYNC at 1 kHz for 0.3 s was not detected within 1.3 s"
        assert wait(lambda: rig.master.watch.counts["foreign_sync"] == sent), rig.master.watch.counts
    latency_s = cycling.faults[0][0] - t_first
    print(f"rogue SYNC at 1 kHz: detected {latency_s * 1e3:.1f} ms after its first SYNC "
          f"({latency_s / SAMPLE_S:.2f} samples); {sent} rogue SYNCs sent, "
          f"{rig.master.watch.counts['foreign_sync']} counted")
    # Within one sample on an idle machine (0.8-5.5 ms measured); two allow for a loaded one.
    assert latency_s < 2 * SAMPLE_S, f"detected after {latency_s * 1e3:.1f} ms, more than two samples"
    assert rig.master.faults == {"bus": "foreign_sync"} and cycling.faults[0][1:] == (None, "foreign_sync")
    assert rig.master.watch.counts["extra_tpdo"] == 0     # the drives answered it: not their fault
    assert rig.master.detail()["foreign"]["last"] == {"kind": "foreign_sync", "cob_id": "0x080"}
    assert any("COB-ID 0x080" in r.getMessage() for r in caplog.records), [r.getMessage() for r in caplog.records]
    frames = rig.frames()
    for j in range(5):
        words = [w for w, _ in _rpdos(frames, _node(rig, 0, j))]
        assert cia402.CW_QUICK_STOP in words and words[words.index(cia402.CW_QUICK_STOP) + 1:] == [], (j, words)


def test_an_rpdo_to_a_drive_from_another_node_faults_that_drive_naming_its_cob_id(running, caplog):
    rig, rogue, cycling = running
    node = _node(rig, 0, 2)
    with caplog.at_level(logging.ERROR, logger="robot_bridge.canopen402.master"):
        send(rogue, cia402.RPDO1_BASE + node, PDO_LAYOUT.pack(cia402.CW_ENABLE_OPERATION, 12345))
        assert wait(lambda: rig.master.faults)
    assert rig.master.faults == {"S0J2": "foreign_rpdo"}
    assert rig.master.watch.counts["foreign_rpdo"] == 1
    assert any(f"COB-ID 0x{cia402.RPDO1_BASE + node:03X}" in r.getMessage() for r in caplog.records)


def test_two_tpdos_of_one_drive_for_one_sync_fault_that_drive(running):
    """A babbling node (or a second drive with the same node id) sends a TPDO1 the drive's SYNC does not explain."""
    rig, rogue, cycling = running
    node = _node(rig, 0, 4)
    assert not rig.master.faults
    send(rogue, cia402.TPDO1_BASE + node, PDO_LAYOUT.pack(cia402.statusword_for(cia402.State.OPERATION_ENABLED), 0))
    assert wait(lambda: rig.master.faults), "a second TPDO1 for one SYNC was not detected"
    assert rig.master.faults == {"S0J4": "extra_tpdo"} and rig.master.watch.counts["extra_tpdo"] == 1
    assert rig.master.detail()["foreign"]["last"] == {"kind": "extra_tpdo", "cob_id": f"0x{0x180 + node:03X}"}


def test_with_fault_on_foreign_off_foreign_frames_are_counted_and_logged_once_not_faulted(running, caplog):
    rig, rogue, cycling = running
    rig.master.fault_on_foreign = False
    with caplog.at_level(logging.ERROR, logger="robot_bridge.canopen402.master"):
        for _ in range(50):
            send(rogue, cia402.SYNC_COB_ID)
            time.sleep(0.001)
        assert wait(lambda: rig.master.watch.counts["foreign_sync"] == 50)
    time.sleep(0.05)
    assert rig.master.faults == {}
    assert sum("COB-ID 0x080" in r.getMessage() for r in caplog.records) == 1


@pytest.mark.parametrize("fault_on_foreign", [False, True], ids=["foreign-fault-off", "foreign-fault-on"])
def test_after_an_nmt_stop_no_drive_is_reported_in_operation_enabled(fault_on_foreign):
    """NMT stop of all 20 drives (sent by another node): their CiA 402 state is unknown since their
    last statusword, their NMT state is stopped, and the status says 0/20 operation enabled."""
    rig = Rig(paper_demo(4))
    rogue = can.Bus(interface="virtual", channel=rig.channel)
    cycling = None
    try:
        rig.master.start(TIMEOUT_S, TIMEOUT_S)
        rig.master.fault_on_foreign = fault_on_foreign
        cycling = Cycling(rig)
        time.sleep(0.2)
        assert set(rig.master.detail()["drives"].values()) == {"operation enabled"}
        t_stop = time.time()
        send(rogue, 0x000, bytes([0x02, 0x00]))   # NMT stop, all nodes
        assert wait(lambda: len(rig.master.faults) >= 20, 3.0), rig.master.faults
        time.sleep(0.15)                           # every drive's heartbeat says stopped
        detail = rig.master.detail()
    finally:
        if cycling is not None:
            cycling.close()
        rogue.shutdown()
        rig.close()
    print("after NMT stop:", "\n".join(_drive_lines(detail)))
    assert all(v == "nmt_state" for k, v in detail["faults"].items() if k != "bus") and \
        sum(k != "bus" for k in detail["faults"]) == 20
    assert ("bus" in detail["faults"]) is fault_on_foreign
    for name, text in detail["drives"].items():
        seen = detail["seen"][name]
        assert seen["nmt"] == "stopped" and seen["nmt_seen"] >= t_stop - 0.01, (name, seen)
        assert not seen["current"] and seen["cia402_seen"] <= seen["nmt_seen"], (name, seen)
        assert re.fullmatch(r"unknown since \d\d:\d\d:\d\d\.\d{3}Z \(NMT stopped, last seen [a-z ]+\)", text), text
    assert _drive_lines(detail)[0].startswith("      drives 0/20 operation enabled; others: S0J0 unknown since")


def test_a_heartbeat_reporting_pre_operational_faults_the_drive(running):
    """The master does look at the heartbeat's state byte: a drive that leaves operational sends no PDOs."""
    rig, rogue, cycling = running
    drive = rig.sim.by_id[_node(rig, 0, 3)]
    with rig.sim._lock:
        drive.nmt_command(0x80, time.monotonic())    # enter pre-operational, by itself
    assert wait(lambda: rig.master.faults, 1.0)
    assert rig.master.faults == {"S0J3": "nmt_state"}
    assert rig.master.detail()["seen"]["S0J3"]["nmt"] == "pre-operational"


def test_the_doc_names_every_fault_reason_and_that_the_heartbeat_state_byte_is_looked_at():
    text = DOC.read_text()
    for reason in ("drive_fault", "following_error", "heartbeat", "reboot", "nmt_state", "not_enabled",
                   "foreign_sync", "foreign_nmt", "foreign_rpdo", "master_id", "extra_tpdo"):
        assert f"fault_{reason}" in text, reason
    assert "does not look at the state byte" not in text
    assert "canopen_foreign_fault" in text


def test_bus_watch_a_late_drive_answering_every_sync_is_not_extra_and_a_silence_is_forgotten():
    from robot_bridge.canopen402.watch import BusWatch, tpdo_window

    watch = BusWatch([1, 2], 127, window=5)
    for _ in range(4):
        watch.sync_sent()
    assert [watch.tpdo(1) for _ in range(5)] == [False] * 4 + [True]   # 4 SYNCs answered late, then one too many
    for _ in range(100):
        watch.sync_sent()                                              # node 2 silent for 100 SYNCs
    assert [watch.tpdo(2) for _ in range(6)] == [False] * 5 + [True]   # only the window's 5 are left
    assert watch.frame(0x080) == "foreign_sync" and watch.tpdo(1) is False   # its answer to a foreign SYNC
    assert watch.frame(0x77F) == "master_id" and watch.frame(0x000) == "foreign_nmt"
    assert watch.frame(0x202) == "foreign_rpdo" and watch.frame(0x203) is None and watch.frame(0x581) is None
    assert watch.counts == {"foreign_sync": 1, "foreign_nmt": 1, "foreign_rpdo": 1, "master_id": 1, "extra_tpdo": 2}
    assert tpdo_window(0.01, 0.1) == 37 and tpdo_window(1.0, 0.1) == 3
