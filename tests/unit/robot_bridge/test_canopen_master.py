"""The CANopen master (robot_bridge/canopen402/master.py) against the simulated drives, in-process on
python-can's virtual bus: start-up errors, quick stop, reset, reboot. A third bus on the channel
records every frame, as candump would."""

from __future__ import annotations

import threading
import time
import uuid

import can
import pytest

from common.config import Settings
from common.drives import robot_drives
from common.robot import paper_demo
from robot_bridge.canopen402 import cia402
from robot_bridge.bus import open_bus
from robot_bridge.canopen402.master import PDO_LAYOUT, CanopenMaster, StartupError
from simulators.drive_sim import SimulatedDrives

TIMEOUT_S = 10.0


class Rig:
    """Master (seam bus + receive thread), drives and an observer on one virtual channel."""

    def __init__(self, robot, sim_robot=None, faults=None, heartbeat_period_s: float = 0.1):
        self.channel = f"master-{uuid.uuid4().hex}"
        self.bus = open_bus("virtual", self.channel)
        self.sim_bus = can.Bus(interface="virtual", channel=self.channel)
        self.observer = can.Bus(interface="virtual", channel=self.channel)
        self.sim = SimulatedDrives(sim_robot or robot, Settings(heartbeat_period_s=heartbeat_period_s), self.sim_bus,
                                   faults=faults)
        self.faults = []
        self.heard = []     # (key, monotonic s) of every sign of life the master reports
        self.master = CanopenMaster(self.bus, robot_drives(robot), 0.01, heartbeat_period_s, sdo_timeout_s=2.0,
                                    on_fault=lambda key, reason: self.faults.append((key, reason)),
                                    on_heartbeat=lambda key, t: self.heard.append((key, t)))
        self.stop = threading.Event()
        self.paused = threading.Event()     # set: the receive thread reads nothing (a busy machine)
        self.rx = threading.Thread(target=self._receive, daemon=True)
        self.rx.start()

    def _receive(self):
        while not self.stop.is_set():
            if self.paused.is_set():
                time.sleep(0.005)
                continue
            got = self.bus.recv(0.05)
            if got is not None:
                self.master.notify(*got)

    def cycles(self, until=lambda: False, seconds: float = TIMEOUT_S):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            self.master.cycle()
            time.sleep(0.01)
        return until()

    def frames(self):
        out = []
        while (msg := self.observer.recv(0)) is not None:
            out.append(msg)
        return out

    def close(self):
        self.stop.set()
        self.rx.join(TIMEOUT_S)
        self.sim.close()
        for b in (self.sim_bus, self.observer):
            b.shutdown()
        self.bus.close()


@pytest.fixture
def rig():
    r = Rig(paper_demo(1))
    yield r
    r.close()


def _node(rig, s, j):
    return rig.master._by_key[(s, j)].joint.node_id


def _rpdos(frames, node):
    return [PDO_LAYOUT.unpack(bytes(m.data)) for m in frames if m.arbitration_id == cia402.RPDO1_BASE + node]


def test_start_up_names_the_drives_that_never_booted():
    r = Rig(paper_demo(2), sim_robot=paper_demo(1))
    try:
        with pytest.raises(StartupError, match=r"no boot-up message from S1J0 \(node 6\), .*S1J4 \(node 10\)"):
            r.master.start(0.5, 1.0)
    finally:
        r.close()


def test_an_sdo_refusal_names_node_object_and_abort_code():
    r = Rig(paper_demo(1), faults={"sdo_abort": {"node": [0, 3], "index": 0x6060, "abort_code": 0x06090030}})
    try:
        with pytest.raises(StartupError, match=r"S0J3 \(node 4\): SDO write of 0x6060:00 = 8 refused with abort "
                                               r"code 0x06090030 \(value range exceeded\)"):
            r.master.start(TIMEOUT_S, TIMEOUT_S)
    finally:
        r.close()


def test_a_fault_quick_stops_every_drive_once_and_nothing_follows(rig):
    rig.master.start(TIMEOUT_S, TIMEOUT_S)
    rig.cycles(seconds=0.1)
    rig.frames()
    rig.sim.set_faults(drive_fault=[[0, 1]])
    assert rig.cycles(lambda: rig.master.status())
    rig.cycles(seconds=0.2)
    frames = rig.frames()
    assert rig.master.status() == ["fault:S0J1"] and rig.faults == [((0, 1), "drive_fault")]
    for j in range(5):
        words = [w for w, _ in _rpdos(frames, _node(rig, 0, j))]
        if j == 1:
            assert cia402.CW_QUICK_STOP not in words    # the faulted drive: nothing more
        else:
            assert words.count(cia402.CW_QUICK_STOP) == 1, (j, words)
            assert words[words.index(cia402.CW_QUICK_STOP) + 1:] == [], (j, words)
    assert {d.state for d in rig.master.drives.values()} <= {cia402.State.QUICK_STOP_ACTIVE, cia402.State.FAULT}


def test_a_drive_whose_answer_to_the_last_sync_is_unread_gets_no_target(rig):
    """The receive path lags (the thread is held): after the first SYNC of the lag no RPDO goes out,
    since the unread TPDO1s may say Fault; once they are read, targets flow again. Without the
    rule, every cycle of the lag sends all five drives their targets."""
    rig.master.start(TIMEOUT_S, TIMEOUT_S)
    rig.cycles(seconds=0.1)
    node = _node(rig, 0, 1)
    rig.paused.set()
    time.sleep(0.06)            # the receive thread's last recv(0.05) has returned
    rig.frames()
    held = rig.master.held_stale
    rig.master.cycle()          # its statuswords are those of the SYNC before: fresh, sent
    time.sleep(0.02)
    rig.sim.set_faults(drive_fault=[[0, 1]])
    for _ in range(3):
        rig.master.cycle()      # the answers to these SYNCs are not read: held back
        time.sleep(0.02)
    frames = rig.frames()
    assert len(_rpdos(frames, node)) == 1 and sum(len(_rpdos(frames, _node(rig, 0, j))) for j in range(5)) == 5
    assert rig.master.held_stale - held == 3 * 5
    assert rig.master.detail()["rpdo_held_stale_status"] == rig.master.held_stale
    rig.paused.clear()          # the backlog is read: the fault, and quick stop of the others
    assert rig.cycles(lambda: rig.master.status() == ["fault:S0J1"])
    frames = rig.frames()
    assert _rpdos(frames, node) == []
    assert all([w for w, _ in _rpdos(frames, _node(rig, 0, j))] == [cia402.CW_QUICK_STOP] for j in (0, 2, 3, 4))


def test_reset_faults_enables_every_drive_and_targets_flow_again(rig):
    rig.master.start(TIMEOUT_S, TIMEOUT_S)
    rig.sim.set_faults(drive_fault=[[0, 1]])
    assert rig.cycles(lambda: rig.master.status())
    rig.cycles(seconds=0.1)
    reply = rig.master.reset_faults(TIMEOUT_S)
    assert reply == {"cleared": {"S0J1": "drive_fault"}} and rig.master.status() == []
    rig.frames()
    rig.cycles(seconds=0.1)
    frames = rig.frames()
    for j in range(5):
        assert _rpdos(frames, _node(rig, 0, j))[-1][0] == cia402.CW_ENABLE_OPERATION


def test_reset_is_refused_while_a_drive_is_silent(rig):
    rig.master.start(TIMEOUT_S, TIMEOUT_S)
    with pytest.raises(StartupError, match="S0J2 still without heartbeat"):
        rig.master.reset_faults(TIMEOUT_S, silent=["S0J2"])


def test_a_failed_reset_keeps_the_robot_stopped(rig):
    rig.master.start(TIMEOUT_S, TIMEOUT_S)
    rig.sim.set_faults(drive_fault=[[0, 1]])
    assert rig.cycles(lambda: rig.master.status())
    rig.cycles(seconds=0.1)
    rig.sim.set_faults(sdo_abort={"node": [0, 1], "index": 0x6064, "abort_code": 0x08000022})
    with pytest.raises(StartupError, match=r"reset-faults: S0J1 \(node 2\).*0x08000022"):
        rig.master.reset_faults(TIMEOUT_S)
    assert "fault:S0J1" in rig.master.status()
    rig.frames()
    rig.cycles(seconds=0.2)
    frames = rig.frames()
    for j in (0, 2, 3, 4):   # enabled by the reset, stopped again at once
        words = [w for w, _ in _rpdos(frames, _node(rig, 0, j))]
        assert words[:1] == [cia402.CW_QUICK_STOP] and len(words) == 1, (j, words)


def test_a_reboot_is_a_fault_and_the_reset_configures_the_drive_again(rig):
    rig.master.start(TIMEOUT_S, TIMEOUT_S)
    rig.cycles(seconds=0.1)
    rig.frames()
    node = _node(rig, 0, 3)
    rig.sim.set_faults(reboot=[[0, 3]])
    assert rig.cycles(lambda: rig.master.status())
    assert rig.faults[0] == ((0, 3), "reboot") and rig.master._by_key[(0, 3)].needs_config
    rig.cycles(seconds=0.2)
    frames = rig.frames()
    boot = next(i for i, m in enumerate(frames) if m.arbitration_id == cia402.HEARTBEAT_BASE + node and m.data[0] == 0)
    # After its boot-up message the drive gets nothing until the reset (one RPDO may be in flight).
    assert len(_rpdos(frames[boot:], node)) <= 1
    rig.master.reset_faults(TIMEOUT_S)
    sdo = [m for m in rig.frames() if m.arbitration_id == cia402.SDO_RX_BASE + _node(rig, 0, 3)]
    written = {int.from_bytes(bytes(m.data[1:3]), "little") for m in sdo}
    assert {0x1400, 0x1600, 0x1800, 0x1A00, 0x1016, 0x1017, 0x6060, 0x60C2, 0x6065} <= written
    assert not rig.master._by_key[(0, 3)].needs_config
    assert rig.cycles(lambda: set(rig.master.detail()["drives"].values()) == {cia402.State.OPERATION_ENABLED.value})


def test_a_rebooted_and_reconfigured_drive_is_heard_at_its_boot_up_and_at_the_heartbeat_write():
    """Heartbeats 2 s apart: the boot-up message and the 0x1017 write of the reset restart the
    supervision (the drive's next heartbeat is a whole period after either), so the silence of
    up to two periods around a reboot is no node silent."""
    rig = Rig(paper_demo(1), heartbeat_period_s=2.0)
    try:
        rig.master.start(TIMEOUT_S, TIMEOUT_S)
        t_reboot = time.monotonic()
        rig.sim.set_faults(reboot=[[0, 3]])
        assert rig.cycles(lambda: rig.master.status())
        after_boot = [t for key, t in rig.heard if key == (0, 3) and t >= t_reboot]
        assert after_boot and after_boot[0] - t_reboot < 1.0, "the boot-up message was not taken as a sign of life"
        t_reset = time.monotonic()
        rig.master.reset_faults(TIMEOUT_S)
        t_done = time.monotonic()
        during = [t for key, t in rig.heard if key == (0, 3) and t_reset <= t <= t_done]
        assert during, "the re-configuration's 0x1017 write did not restart the supervision"
    finally:
        rig.close()
