"""The simulated CiA 402 drives (simulators/drive_sim/) against a canopen master on python-can's
virtual bus: NMT boot-up and heartbeats, SDO configuration of the PDOs, the power state
machine, SYNC / TPDO, the PT1 response, and every fault's reaction.

Timing is never asserted exactly: conditions are awaited with generous timeouts, and the PT1
check brackets each sample between the times the master knows for sure (SYNC sent, TPDO seen).
"""

from __future__ import annotations

import collections
import json
import math
import struct
import threading
import time
import uuid

import can
import canopen
import msgpack
import pytest
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from common.config import Settings
from common.drives import robot_drives
from common.errors import ConfigError, ValidationError
from common.robot import paper_demo
from robot_bridge.canopen402 import cia402 as c4
from simulators import drive_sim_service
from robot_bridge.canopen402.cia402 import State
from simulators.drive_sim import SimulatedDrives, eds_path

TIMEOUT_S = 5.0
T1_S = 0.2


class Recorder(can.Listener):
    """Every frame the master's bus receives, with the master's monotonic receive time."""

    def __init__(self):
        self.frames: list[tuple[float, int, bytes]] = []
        self.cond = threading.Condition()

    def on_message_received(self, msg):
        with self.cond:
            self.frames.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))
            self.cond.notify_all()

    def of(self, cob_id: int, since: float = 0.0) -> list[tuple[float, bytes]]:
        with self.cond:
            return [(t, d) for t, c, d in self.frames if c == cob_id and t >= since]

    def wait(self, predicate, timeout: float = TIMEOUT_S):
        """Wait until ``predicate()`` is truthy; return its value (assert on timeout)."""
        end = time.monotonic() + timeout
        with self.cond:
            while True:
                value = predicate()
                if value:
                    return value
                left = end - time.monotonic()
                assert left > 0, "condition not met in time"
                self.cond.wait(min(left, 0.05))


class Rig:
    """Master network (one RemoteNode per drive, from the same EDS) and the simulated drives."""

    def __init__(self, segments: int = 1, settings: Settings | None = None, faults=None):
        channel = f"drive-sim-{uuid.uuid4().hex}"
        self.robot = paper_demo(segments)
        self.joints = robot_drives(self.robot)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.rec = Recorder()
        self.net = canopen.Network(self.bus)
        self.net.NOTIFIER_CYCLE = 0.1                          # a quick disconnect
        self.net.listeners.append(self.rec)
        self.net.connect()
        self.nodes = {}
        for joint in self.joints:
            node = self.net.add_node(joint.node_id, eds_path())
            node.sdo.RESPONSE_TIMEOUT = 3.0
            self.nodes[joint.node_id] = node
        self.sim_bus = can.Bus(interface="virtual", channel=channel)
        self.sim = SimulatedDrives(self.robot, settings or Settings(), self.sim_bus, faults=faults)

    def close(self):
        self.sim.close()
        self.sim_bus.shutdown()
        self.net.disconnect()

    def configure_pdos(self, node):
        """RPDO1 = controlword + target, TPDO1 = statusword + position actual, both synchronous."""
        node.rpdo.read()
        node.rpdo[1].clear()
        node.rpdo[1].add_variable(c4.CONTROLWORD)
        node.rpdo[1].add_variable(c4.TARGET_POSITION)
        node.rpdo[1].trans_type = 1
        node.rpdo[1].enabled = True
        node.tpdo.read()
        node.tpdo[1].clear()
        node.tpdo[1].add_variable(c4.STATUSWORD)
        node.tpdo[1].add_variable(c4.POSITION_ACTUAL)
        node.tpdo[1].trans_type = 1
        node.tpdo[1].enabled = True
        node.rpdo.save()
        node.tpdo.save()

    def state(self, node) -> State:
        return c4.state_of(node.sdo[c4.STATUSWORD].raw)

    def enable(self, node):
        """Switch on disabled -> ... -> operation enabled by SDO, checking every step."""
        for cw, expected in ((c4.CW_SHUTDOWN, State.READY_TO_SWITCH_ON), (c4.CW_SWITCH_ON, State.SWITCHED_ON),
                             (c4.CW_ENABLE_OPERATION, State.OPERATION_ENABLED)):
            node.sdo[c4.CONTROLWORD].raw = cw
            assert self.state(node) is expected

    def start_all(self):
        """PDOs configured, NMT start, operation enabled: every drive."""
        for node in self.nodes.values():
            self.configure_pdos(node)
        self.net.nmt.state = "OPERATIONAL"      # broadcast start
        self.rec.wait(lambda: all(d["nmt"] == "OPERATIONAL" for d in self.sim.snapshot()["nodes"].values()))
        for node in self.nodes.values():
            self.enable(node)

    def sync(self) -> float:
        """Send a SYNC; return the monotonic time just before."""
        t = time.monotonic()
        self.net.sync.transmit()
        return t

    def tpdo(self, node_id: int, since: float) -> tuple[float, int, int]:
        """The first TPDO1 of a node after ``since``: (receive time, statusword, position)."""
        t, data = self.rec.wait(lambda: self.rec.of(c4.TPDO1_BASE + node_id, since))[0]
        statusword, position = struct.unpack("<Hi", data)
        return t, statusword, position

    def emcy(self, node_id: int, since: float = 0.0) -> list[tuple[int, int]]:
        return [c4.decode_emcy(d)[:2] for _, d in self.rec.of(c4.EMCY_BASE + node_id, since)]


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_bootup_and_heartbeat_of_every_node():
    r = Rig(segments=2)
    try:
        ids = [j.node_id for j in r.joints]
        assert len(ids) == 10
        r.rec.wait(lambda: all(r.rec.of(c4.HEARTBEAT_BASE + i) for i in ids))
        for i in ids:
            assert r.rec.of(c4.HEARTBEAT_BASE + i)[0][1] == b"\x00"        # boot-up first
        # then heartbeats (default 0x1017 from heartbeat_period_s) in pre-operational
        r.rec.wait(lambda: all(len(r.rec.of(c4.HEARTBEAT_BASE + i)) >= 2 for i in ids))
        assert all(r.rec.of(c4.HEARTBEAT_BASE + i)[1][1] == bytes((c4.NMT_PRE_OPERATIONAL,)) for i in ids)
        node = r.nodes[ids[0]]
        assert node.sdo[c4.DEVICE_TYPE].raw == 0x00020192
        assert node.sdo[0x1018][4].raw == ids[0]
        assert node.sdo[c4.FOLLOWING_ERROR_WINDOW].raw == r.joints[0].following_error_window_counts
    finally:
        r.close()


def test_heartbeat_period_written_to_0x1017(rig):
    node = rig.nodes[1]
    node.sdo[c4.PRODUCER_HEARTBEAT].raw = 20
    t = time.monotonic()
    rig.rec.wait(lambda: len(rig.rec.of(0x701, t)) >= 8)     # 10 ms heartbeats: 8 within a few 100 ms
    node.sdo[c4.PRODUCER_HEARTBEAT].raw = 0
    time.sleep(0.1)
    t = time.monotonic()
    time.sleep(0.3)
    assert rig.rec.of(0x701, t) == []
    assert rig.rec.of(0x702, t)                               # the others keep their 100 ms


def test_sdo_pdo_configuration_nmt_start_state_machine_and_sync(rig):
    rig.start_all()
    node = rig.nodes[1]
    node.rpdo.read()
    node.tpdo.read()
    assert [v.index for v in node.rpdo[1]] == [c4.CONTROLWORD, c4.TARGET_POSITION]
    assert [v.index for v in node.tpdo[1]] == [c4.STATUSWORD, c4.POSITION_ACTUAL]
    assert node.sdo[c4.MODES_DISPLAY].raw == c4.MODE_CSP
    t = rig.sync()
    for joint in rig.joints:
        _, statusword, position = rig.tpdo(joint.node_id, t)
        assert c4.state_of(statusword) is State.OPERATION_ENABLED
        assert abs(position) <= 150                                # straight start, 0.1 mm noise
    time.sleep(0.1)
    for joint in rig.joints:                                       # exactly one TPDO per drive
        assert len(rig.rec.of(c4.TPDO1_BASE + joint.node_id, t)) == 1
    assert rig.sim.snapshot()["counts"]["syncs"] == 1


def test_mapping_rules_abort_bad_sdo_writes(rig):
    node = rig.nodes[1]
    with pytest.raises(SdoAbortedError) as err:                    # mapping while the PDO is valid
        node.sdo[c4.RPDO1_MAP][0].raw = 1
    assert err.value.code == 0x08000022
    node.sdo[c4.RPDO1_COMM][1].raw = 0x80000201
    node.sdo[c4.RPDO1_MAP][0].raw = 0
    node.sdo[c4.RPDO1_MAP][1].raw = c4.FOLLOWING_ERROR_WINDOW << 16 | 32   # not mappable
    with pytest.raises(SdoAbortedError) as err:
        node.sdo[c4.RPDO1_MAP][0].raw = 1
    assert err.value.code == 0x06040041


def test_target_moves_the_joint_as_a_pt1(rig):
    rig.start_all()
    node, joint = rig.nodes[2], rig.joints[1]
    step = joint.counts(0.005)                                     # 5 mm, inside the 20 mm window
    noise = joint.counts(rig.robot.plant.noise_amplitude_m) + 1
    node.rpdo[1][c4.CONTROLWORD].raw = c4.CW_ENABLE_OPERATION
    node.rpdo[1][c4.TARGET_POSITION].raw = step
    node.rpdo[1].transmit()
    rig.rec.wait(lambda: rig.sim.snapshot()["counts"]["rpdos"] >= 1)
    t0_lo = rig.sync()                                             # the target takes effect here
    t0_hi, _, position = rig.tpdo(joint.node_id, t0_lo)
    assert abs(position) <= noise                                  # not before the SYNC
    for delay in (0.05, 0.1, 0.2, 0.4):
        time.sleep(max(0.0, t0_lo + delay - time.monotonic()))
        t_lo = rig.sync()
        t_hi, statusword, position = rig.tpdo(joint.node_id, t_lo)
        lower = step * (1 - math.exp(-max(0.0, t_lo - t0_hi) / T1_S))
        upper = step * (1 - math.exp(-(t_hi - t0_lo) / T1_S))
        assert lower - noise <= position <= upper + noise, (delay, lower, position, upper)
        assert c4.state_of(statusword) is State.OPERATION_ENABLED
    other = rig.tpdo(rig.joints[0].node_id, t_lo)[2]
    assert abs(other) <= noise                                     # the other drives hold


def test_mode_and_quick_stop_gate_the_target(rig):
    rig.start_all()
    node = rig.nodes[1]
    node.sdo[c4.MODES_OF_OPERATION].raw = 1                        # not CSP: the target does not drive
    assert node.sdo[c4.MODES_DISPLAY].raw == 1
    node.sdo[c4.TARGET_POSITION].raw = 5000
    time.sleep(0.1)
    assert abs(rig.sim.position_m(0, 0)) < 1e-9
    node.sdo[c4.MODES_OF_OPERATION].raw = c4.MODE_CSP
    node.sdo[c4.TARGET_POSITION].raw = 5000                        # by SDO: effective at once
    rig.rec.wait(lambda: rig.sim.position_m(0, 0) > 0.001)
    node.sdo[c4.CONTROLWORD].raw = c4.CW_QUICK_STOP
    assert rig.state(node) is State.QUICK_STOP_ACTIVE
    held = rig.sim.position_m(0, 0)
    time.sleep(0.1)
    assert rig.sim.position_m(0, 0) == pytest.approx(held, abs=1e-9)


def test_drive_fault_sends_emcy_and_shows_fault_then_resets(rig):
    rig.start_all()
    node = rig.nodes[3]
    faults = rig.sim.set_faults(drive_fault=[[0, 2]])
    assert faults["in_fault"] == [[0, 2]]
    assert rig.rec.wait(lambda: rig.emcy(3)) == [(0x2310, 0x03)]   # generic | current
    assert rig.state(node) is State.FAULT
    assert node.sdo[c4.ERROR_REGISTER].raw == 0x03
    t = rig.sync()
    assert c4.state_of(rig.tpdo(3, t)[1]) is State.FAULT
    assert c4.state_of(rig.tpdo(1, t)[1]) is State.OPERATION_ENABLED
    node.sdo[c4.CONTROLWORD].raw = c4.CW_FAULT_RESET               # rising edge of bit 7
    assert rig.state(node) is State.SWITCH_ON_DISABLED
    assert rig.rec.wait(lambda: rig.emcy(3)[1:]) == [(0x0000, 0x00)]


def test_following_error_sets_bit_13_and_faults(rig):
    rig.start_all()
    t = rig.sync()
    rig.tpdo(2, t)
    rig.sim.set_faults(following_error=[[0, 1]])
    t = rig.sync()
    _, statusword, position = rig.tpdo(2, t)
    assert statusword & c4.SW_FOLLOWING_ERROR
    assert c4.state_of(statusword) is State.FAULT
    assert abs(position) > rig.joints[1].following_error_window_counts
    assert rig.rec.wait(lambda: rig.emcy(2)) == [(0x8611, 0x21)]   # generic | device profile
    assert not rig.tpdo(1, t)[1] & c4.SW_FOLLOWING_ERROR


def test_heartbeat_stop_and_resume(rig):
    rig.start_all()
    rig.sim.set_faults(heartbeat_stop=[[0, 0]])
    time.sleep(0.15)                       # a heartbeat in flight has arrived
    t = rig.sync()
    rig.tpdo(2, t)
    time.sleep(0.35)
    assert rig.rec.of(0x701, t) == [] and rig.rec.of(c4.TPDO1_BASE + 1, t) == []
    assert rig.rec.of(0x702, t)
    assert rig.sim.set_faults(heartbeat_resume=[[0, 0]])["heartbeat_stopped"] == []
    t = time.monotonic()
    assert rig.rec.wait(lambda: rig.rec.of(0x701, t))[0][1] == bytes((c4.NMT_OPERATIONAL,))


def test_reboot_sends_bootup_and_resets_state_and_store(rig):
    node = rig.nodes[4]
    node.sdo[c4.FOLLOWING_ERROR_WINDOW].raw = 12345
    node.sdo[c4.CONTROLWORD].raw = c4.CW_SHUTDOWN
    assert rig.state(node) is State.READY_TO_SWITCH_ON
    rig.net.nmt.state = "OPERATIONAL"
    rig.rec.wait(lambda: all(d["nmt"] == "OPERATIONAL" for d in rig.sim.snapshot()["nodes"].values()))
    t = time.monotonic()
    rig.sim.set_faults(reboot=[[0, 3]])
    assert rig.rec.wait(lambda: rig.rec.of(0x704, t))[0][1] == b"\x00"
    assert rig.state(node) is State.SWITCH_ON_DISABLED
    assert node.sdo[c4.FOLLOWING_ERROR_WINDOW].raw == rig.joints[3].following_error_window_counts
    assert rig.sim.snapshot()["nodes"]["S0J3"]["nmt"] == "PRE-OPERATIONAL"
    assert rig.sim.snapshot()["nodes"]["S0J2"]["nmt"] == "OPERATIONAL"


def test_nmt_reset_node_boots_and_stopped_node_is_silent_on_sdo(rig):
    node = rig.nodes[5]
    t = time.monotonic()
    node.nmt.state = "RESET"
    assert rig.rec.wait(lambda: rig.rec.of(0x705, t))[0][1] == b"\x00"
    node.nmt.state = "STOPPED"
    rig.rec.wait(lambda: rig.sim.snapshot()["nodes"]["S0J4"]["nmt"] == "STOPPED")
    node.sdo.RESPONSE_TIMEOUT = 0.2
    with pytest.raises(SdoCommunicationError):
        node.sdo[c4.STATUSWORD].raw
    node.nmt.state = "PRE-OPERATIONAL"
    node.sdo.RESPONSE_TIMEOUT = 3.0
    rig.rec.wait(lambda: rig.sim.snapshot()["nodes"]["S0J4"]["nmt"] == "PRE-OPERATIONAL")
    assert rig.state(node) is State.SWITCH_ON_DISABLED


def test_sdo_abort_fault(rig):
    code = 0x08000020
    rig.sim.set_faults(sdo_abort={"node": [0, 0], "index": c4.STATUSWORD, "abort_code": code})
    node = rig.nodes[1]
    with pytest.raises(SdoAbortedError) as err:
        node.sdo[c4.STATUSWORD].raw
    assert err.value.code == code
    with pytest.raises(SdoAbortedError) as err:
        node.sdo[c4.STATUSWORD].raw = 0
    assert err.value.code in (code, 0x06010002)   # a read-only object: canopen checks access first
    assert rig.state(rig.nodes[2]) is State.SWITCH_ON_DISABLED
    assert node.sdo[c4.CONTROLWORD].raw == 0
    assert rig.sim.set_faults(sdo_abort=None)["sdo_abort"] is None
    assert rig.state(node) is State.SWITCH_ON_DISABLED


@pytest.mark.parametrize("request_", [
    {"drive_fault": [[0, 1]], "reboot": [[0, 9]]},
    {"heartbeat_stop": [[0, 0]], "sdo_abort": {"node": [0, 0], "index": 0x6041}},
    {"heartbeat_stop": [[0, 0]], "sdo_abort": {"node": [0, 0], "index": 0x6041, "abort_code": -1}},
    {"following_error": [0, 1]},
    {"heartbeat_stop": [[0, True]]},
    {"heartbeat_stop": [[0, 0]], "heartbeat_resume": [[0, 0]]},
    {"drive_fault": [[0, 1]], "unknown": 1},
])
def test_bad_fault_request_raises_and_changes_nothing(rig, request_):
    before = rig.sim.snapshot()
    with pytest.raises(ValidationError):
        rig.sim.set_faults(**request_)
    time.sleep(0.05)
    after = rig.sim.snapshot()
    assert after["faults"] == before["faults"] and after["nodes"] == before["nodes"]
    assert after["counts"]["emcy"] == before["counts"]["emcy"] == 0


def test_faults_at_start_and_the_service_refuses_virtual():
    r = Rig(faults={"heartbeat_stop": [[0, 0]]})
    try:
        assert r.sim.faults()["heartbeat_stopped"] == [[0, 0]]
    finally:
        r.close()
    request = {"sdo_abort": {"node": [0, 2], "index": 0x6060, "abort_code": 0x06090030}}
    r = Rig(settings=Settings(sim_drive_faults=json.dumps(request)))
    try:
        assert r.sim.faults()["sdo_abort"] == request["sdo_abort"]
        with pytest.raises(SdoAbortedError) as err:
            r.nodes[3].sdo[c4.MODES_OF_OPERATION].raw = c4.MODE_CSP
        assert err.value.code == 0x06090030
    finally:
        r.close()
    for bad in ("{not json", '{"reboot": [[7, 0]]}', "[1]"):
        with can.Bus(interface="virtual", channel=f"drive-sim-{uuid.uuid4().hex}") as bus:
            with pytest.raises(ValidationError, match="sim_drive_faults"):
                SimulatedDrives(paper_demo(1), Settings(sim_drive_faults=bad), bus)
    with pytest.raises(ConfigError, match="embeds"):
        drive_sim_service.main(paper_demo(1), Settings(can_interface="virtual"))


def test_snapshot_counts(rig):
    rig.start_all()
    t = rig.sync()
    rig.tpdo(5, t)
    counts = collections.Counter(rig.sim.snapshot()["counts"])
    assert counts["syncs"] == 1 and counts["tpdos"] == 5 and counts["bootups"] == 5
    assert set(rig.sim.snapshot()["nodes"]) == {f"S0J{j}" for j in range(5)}


def test_disabled_tpdo_is_not_sent_and_asynchronous_rpdo_acts_at_once(rig):
    node = rig.nodes[1]
    rig.configure_pdos(node)
    node.tpdo[1].enabled = False                                   # COB-ID bit 31 set
    node.tpdo.save()
    assert node.sdo[c4.TPDO1_COMM][1].raw & 0x80000000
    node.rpdo[1].trans_type = 255                                  # asynchronous: no SYNC needed
    node.rpdo.save()
    node.nmt.state = "OPERATIONAL"
    rig.rec.wait(lambda: rig.sim.snapshot()["nodes"]["S0J0"]["nmt"] == "OPERATIONAL")
    rig.enable(node)
    node.rpdo[1][c4.CONTROLWORD].raw = c4.CW_ENABLE_OPERATION
    node.rpdo[1][c4.TARGET_POSITION].raw = 5000
    node.rpdo[1].transmit()
    rig.rec.wait(lambda: rig.sim.position_m(0, 0) > 0.001)
    t = rig.sync()
    time.sleep(0.1)
    assert rig.rec.of(c4.TPDO1_BASE + 1, t) == []
    assert rig.sim.snapshot()["counts"]["syncs"] == 1


def test_start_position_from_sim_start_clarke_m_and_run_reports_snapshots():
    settings = Settings(sim_start_clarke_m=(0.004, -0.002))
    r = Rig(settings=settings)
    try:
        expected = r.robot.segments[0].layout.joints_from_clarke([0.004, -0.002])
        for joint, metres in zip(r.joints, expected):
            assert r.sim.position_m(0, joint.joint) == pytest.approx(metres)
            position = r.nodes[joint.node_id].sdo[c4.POSITION_ACTUAL].raw
            assert abs(position - joint.counts(metres)) <= joint.counts(r.robot.plant.noise_amplitude_m) + 1
        stop, snapshots = threading.Event(), []
        runner = threading.Thread(target=r.sim.run, args=(stop, snapshots.append, 0.02))
        runner.start()
        r.rec.wait(lambda: len(snapshots) >= 2)
        stop.set()
        runner.join(TIMEOUT_S)
        assert not runner.is_alive() and snapshots[-1]["nodes"]["S0J0"]["state"] == "switch on disabled"
    finally:
        r.close()


def test_heartbeat_consumer_timeout_faults_the_drive(rig):
    master_id, node = 100, rig.nodes[2]
    node.sdo[c4.CONSUMER_HEARTBEAT][1].raw = master_id << 16 | 100        # 100 ms
    node.sdo[c4.CONTROLWORD].raw = c4.CW_SHUTDOWN
    time.sleep(0.3)
    assert rig.emcy(2) == []                                   # not monitored before the first heartbeat
    for _ in range(3):
        rig.net.send_message(c4.HEARTBEAT_BASE + master_id, bytes((c4.NMT_OPERATIONAL,)))
        time.sleep(0.03)
    assert rig.rec.wait(lambda: rig.emcy(2)) == [(0x8130, 0x11)]     # generic | communication
    assert rig.state(node) is State.FAULT
    assert rig.state(rig.nodes[1]) is State.SWITCH_ON_DISABLED


class _FakeService:
    """The parts of services.runtime.Service that serve_drive_faults uses."""

    def __init__(self):
        from services.stats import Stats
        self.stats, self.queryables = Stats(), {}

    def queryable(self, key, callback):
        self.queryables[key] = callback


class _FakeQuery:
    def __init__(self, request):
        self.payload = type("Payload", (), {"to_bytes": lambda _: msgpack.packb(request)})()
        self.replies = []

    def reply(self, key, payload):
        self.replies.append((key, msgpack.unpackb(payload)))


def test_faults_queryable_answers_and_a_bad_request_changes_nothing(rig):
    svc = _FakeService()
    drive_sim_service.serve_faults(svc, rig.robot, rig.sim)
    key = f"clarke/{rig.robot.name}/drive-sim/faults"
    on_query = svc.queryables[key]
    good = _FakeQuery({"heartbeat_stop": [[0, 1]]})
    on_query(good)
    assert good.replies == [(key, {"ok": True, **rig.sim.faults()})]
    assert rig.sim.faults()["heartbeat_stopped"] == [[0, 1]]
    for request in ({"reboot": [[3, 0]], "heartbeat_resume": [[0, 1]]}, {"nonsense": 1}, [1, 2]):
        bad = _FakeQuery(request)
        on_query(bad)
        assert bad.replies[0][1]["ok"] is False and bad.replies[0][1]["error"]
    assert rig.sim.faults()["heartbeat_stopped"] == [[0, 1]]
    assert svc.stats.events == {"fault_request": 1} and svc.stats.rejected == {"fault_request": 3}


def test_the_projects_canopen_master_starts_moves_and_sees_a_fault():
    """robot_bridge.canopen402.master against the simulated drives, both on one virtual bus."""
    from robot_bridge.bus import open_bus
    from robot_bridge.canopen402.master import CanopenMaster

    robot, channel = paper_demo(1), f"drive-sim-{uuid.uuid4().hex}"
    bus, sim_bus = open_bus("virtual", channel), can.Bus(interface="virtual", channel=channel)
    sim = SimulatedDrives(robot, Settings(), sim_bus)
    positions, stop = {}, threading.Event()
    master = CanopenMaster(bus, robot_drives(robot), 0.01, 0.1, sdo_timeout_s=3.0,
                           on_position=lambda key, metres, t: positions.__setitem__(key, metres))

    def receive():
        while not stop.is_set():
            got = bus.recv(0.05)
            if got is not None:
                master.notify(*got)
    rx = threading.Thread(target=receive, daemon=True)
    rx.start()
    try:
        master.start(TIMEOUT_S, TIMEOUT_S)
        assert set(master.detail()["drives"].values()) == {State.OPERATION_ENABLED.value}
        joint = master._by_key[(0, 2)].joint
        end = time.monotonic() + TIMEOUT_S
        while time.monotonic() < end and not positions.get((0, 2), 0.0) > 0.002:
            master.set_target((0, 2), joint.counts(0.003))
            master.cycle()
            time.sleep(0.01)
        assert positions[(0, 2)] > 0.002
        sim.set_faults(drive_fault=[[0, 4]])
        end = time.monotonic() + TIMEOUT_S
        while time.monotonic() < end and not master.status():
            master.cycle()
            time.sleep(0.01)
        assert master.status() == ["fault:S0J4"]
    finally:
        stop.set()
        rx.join(TIMEOUT_S)
        sim.close()
        sim_bus.shutdown()
        bus.close()


# (index, sub, data type, access, PDO-mappable, default at node 7) of the shipped EDS.
U8, I8, U16, U32, I32 = 0x05, 0x02, 0x06, 0x07, 0x04
EDS_OBJECTS = [
    (0x1000, 0, U32, "ro", False, 0x00020192), (0x1001, 0, U8, "ro", True, 0),
    (0x1016, 1, U32, "rw", False, 0), (0x1017, 0, U16, "rw", False, 100),
    (0x1018, 1, U32, "ro", False, 0), (0x1018, 4, U32, "ro", False, 7),
    (0x1400, 1, U32, "rw", False, 0x207), (0x1400, 2, U8, "rw", False, 1),
    (0x1600, 0, U8, "rw", False, 2), (0x1600, 1, U32, "rw", False, 0x60400010),
    (0x1600, 2, U32, "rw", False, 0x607A0020), (0x1600, 8, U32, "rw", False, 0),
    (0x1800, 1, U32, "rw", False, 0x187), (0x1800, 2, U8, "rw", False, 1),
    (0x1800, 3, U16, "rw", False, 0), (0x1800, 5, U16, "rw", False, 0),
    (0x1A00, 0, U8, "rw", False, 2), (0x1A00, 1, U32, "rw", False, 0x60410010),
    (0x1A00, 2, U32, "rw", False, 0x60640020), (0x1A00, 8, U32, "rw", False, 0),
    (0x6040, 0, U16, "rw", True, 0), (0x6041, 0, U16, "ro", True, 0x0040),
    (0x6060, 0, I8, "rw", True, 8), (0x6061, 0, I8, "ro", True, 8),
    (0x6064, 0, I32, "ro", True, 0), (0x6065, 0, U32, "rw", False, 20000),
    (0x607A, 0, I32, "rw", True, 0), (0x60C2, 1, U8, "rw", False, 10), (0x60C2, 2, I8, "rw", False, -3),
]


def test_the_eds_loads_with_the_documented_objects():
    od = canopen.import_od(eds_path(), 7)
    for index, sub, data_type, access, mappable, default in EDS_OBJECTS:
        obj = od[index] if isinstance(od[index], canopen.objectdictionary.ODVariable) else od[index][sub]
        assert (obj.data_type, obj.access_type, obj.pdo_mappable, obj.default) == \
            (data_type, access, mappable, default), hex(index)
    assert isinstance(od[0x1016], canopen.objectdictionary.ODArray)
    assert all(isinstance(od[i], canopen.objectdictionary.ODRecord) for i in (0x1018, 0x1400, 0x1600, 0x1800,
                                                                              0x1A00, 0x60C2))
