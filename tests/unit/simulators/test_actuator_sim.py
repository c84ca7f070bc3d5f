"""The simulated actuator bus (simulators/actuator_sim.py) on python-can's virtual bus.

Most tests drive :meth:`SimulatedActuators.tick` with a fake monotonic clock, so a stall of
the process is exact and the expected frames can be counted; one runs the real loop with a
stall injected into it.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from can_support import unpack_command
from common.config import Settings
from common.errors import ValidationError
from common.robot import paper_demo
from robot_bridge import clarke_can as cp
from simulators.actuator_sim import MAX_DELAY_S, MAX_DELAYED_FRAMES, SimulatedActuators
from robot_bridge.bus import open_bus

ROBOT = paper_demo()
NODES = [(s, j) for s in range(4) for j in range(5)]
STEP_S, FEEDBACK_S, HEARTBEAT_S = 0.001, 0.01, 0.1
_channel = itertools.count()


@pytest.fixture
def rig():
    """A simulated bus, a listener and a sender standing in for the bridge, on a fresh virtual channel."""
    channel = f"actuator-sim-test-{next(_channel)}"
    buses = [open_bus("virtual", channel) for _ in range(3)]
    made = []

    def make(**settings):
        sim = SimulatedActuators(ROBOT, replace(Settings(), can_channel=channel, **settings), buses[0])
        made.append(sim)
        return sim

    yield make, buses[1], buses[2]
    for bus in buses:
        bus.close()


class Recorder:
    """Frames seen by a listener, stamped with the fake time of the tick that sent them."""

    def __init__(self, listener):
        self.listener = listener
        self.frames: list[tuple[float, cp.Frame]] = []

    def drain(self, now_s: float) -> None:
        while (got := self.listener.recv(0.0)) is not None:
            self.frames.append((now_s, got[0]))

    def times(self, kind) -> dict[tuple[int, int], np.ndarray]:
        out: dict[tuple[int, int], list[float]] = {}
        for t, frame in self.frames:
            k, s, j, _ = cp.parse_id(frame.arbitration_id, frame.is_extended_id)
            if k == kind:
                out.setdefault((s, j), []).append(t)
        return {node: np.array(v) for node, v in out.items()}


def drive(sim, recorder, t0: float, t1: float, origin_s: float = 100.0):
    """Tick every STEP_S from ``origin_s + t0`` to ``origin_s + t1`` (inclusive) of fake time."""
    for k in range(round(t0 / STEP_S), round(t1 / STEP_S) + 1):
        now = origin_s + k * STEP_S
        sim.tick(now)
        recorder.drain(now)


def test_on_time_ticks_send_every_heartbeat_and_feedback_on_its_period(rig):
    """Ticking every step for 1 s, each node sends a heartbeat every 100 ms and feedback every 10 ms, none missed."""
    make, listener, _ = rig
    sim, rec = make(), Recorder(listener)
    drive(sim, rec, 0.0, 1.0)
    heartbeats, feedback = rec.times(cp.Kind.HEARTBEAT), rec.times(cp.Kind.FEEDBACK)
    assert sorted(heartbeats) == NODES and sorted(feedback) == NODES
    for node in NODES:
        np.testing.assert_allclose(np.diff(heartbeats[node]), HEARTBEAT_S, atol=1e-9)
        np.testing.assert_allclose(np.diff(feedback[node]), FEEDBACK_S, atol=1e-9)
        assert len(heartbeats[node]) == 11 and len(feedback[node]) == 101
    assert sim.counts["heartbeats_missed"] == sim.counts["feedback_missed"] == 0
    assert sim.steps_done == 1000


@pytest.mark.parametrize("robot_id", [None, 7])
def test_the_frames_are_those_of_the_protocols_packers(rig, robot_id):
    """Feedback (saturating values included) and heartbeats over a full counter cycle equal pack_feedback / pack_heartbeat frame for frame."""
    make, listener, _ = rig
    sim = make(can_robot_id=-1 if robot_id is None else robot_id, heartbeat_period_s=FEEDBACK_S)
    rec = Recorder(listener)
    rng = np.random.default_rng(5)
    reference = cp.AliveCounters()
    expected = []
    for k in range(16):                               # feedback and heartbeat every 10 ms: 16 > 15 counter values
        for s, node in sim.nodes.items():
            node.noise_amplitude_m = 0.0
            node.position_m[:] = rng.uniform(-0.04, 0.04, 5)      # beyond +-32.767 mm saturates
            sim.targets[s][:] = node.position_m                   # held: stepping keeps them
        positions = {s: node.position_m.copy() for s, node in sim.nodes.items()}
        sim.tick(100.0 + 0.01 * k)
        rec.drain(0.0)
        expected += [cp.pack_feedback(s, j, float(positions[s][j]), 0, reference, robot_id=robot_id)
                     for s in range(4) for j in range(5)]
        expected += [cp.pack_heartbeat(s, j, cp.NodeState.OPERATIONAL, reference, robot_id=robot_id)
                     for s in range(4) for j in range(5)]
    got = [frame for _, frame in rec.frames]
    assert len(got) == len(expected)
    assert sorted(got, key=lambda f: f.arbitration_id) == sorted(expected, key=lambda f: f.arbitration_id)
    assert any(cp.decode(f).status & cp.FeedbackStatus.SATURATED for f in got if len(f.data) == 4)


def test_a_stall_sends_one_heartbeat_per_node_on_resumption_and_counts_the_missed_periods(rig):
    """After a 350 ms stall every heartbeat interval is within 1.5 periods except the one across the stall, one frame per node resumes, the rest is counted."""
    make, listener, _ = rig
    sim, rec = make(), Recorder(listener)
    origin = 100.0
    drive(sim, rec, 0.0, 0.550, origin)
    drive(sim, rec, 0.900, 1.500, origin)          # nothing ran in (0.550, 0.900): a 350 ms stall
    stall = (origin + 0.550, origin + 0.900)
    for node, t in rec.times(cp.Kind.HEARTBEAT).items():
        intervals = np.diff(t)
        across = (t[:-1] <= stall[0]) & (t[1:] >= stall[1])
        assert across.sum() == 1, node
        assert (intervals[~across] <= 1.5 * HEARTBEAT_S + 1e-9).all(), (node, intervals.max())
        # Exactly one heartbeat at the resumption tick, none in a burst after it.
        assert np.sum(np.isclose(t, stall[1])) == 1 and np.sum((t > stall[0]) & (t < stall[1] + 0.099)) == 1
    for node, t in rec.times(cp.Kind.FEEDBACK).items():
        intervals = np.diff(t)
        across = (t[:-1] <= stall[0]) & (t[1:] >= stall[1])
        assert across.sum() == 1 and (intervals[~across] <= 1.5 * FEEDBACK_S + 1e-9).all(), node
    # Due during the stall and not sent: heartbeats at 0.6, 0.7, 0.8 s; feedback at 0.56 .. 0.89 s.
    assert sim.counts["heartbeats_missed"] == 3
    assert sim.counts["feedback_missed"] == 34
    assert sim.steps_done == 1500                  # simulated time is real time, stall included


def test_after_a_stall_the_nodes_are_where_the_pt1_would_be_in_real_time(rig):
    """A held target through a 350 ms stall: every joint equals u + (y0 - u) exp(-t/T1) at the true elapsed time."""
    make, listener, bridge = rig
    sim, rec = make(), Recorder(listener)
    origin, t1 = 100.0, ROBOT.plant.time_constant_s
    targets = {s: ROBOT.segments[s].layout.joints_from_clarke([0.004 - 0.001 * s, -0.002]) for s in range(4)}
    counters = cp.AliveCounters()
    drive(sim, rec, 0.0, 0.100, origin)
    for s, u in targets.items():
        for frame in cp.pack_command(s, u, counters)[0]:
            bridge.send(frame)
    drive(sim, rec, 0.101, 0.101, origin)          # takes the command, effective from this tick
    u_at = {s: unpack_command(cp.pack_command(s, u, 0)[0], n=5) for s, u in targets.items()}  # fixed point
    drive(sim, rec, 0.451, 0.460, origin)          # stalled for 350 ms after the command
    elapsed = 0.460 - 0.101
    assert sim.steps_done == round(0.460 / STEP_S)
    for s in range(4):
        expected = u_at[s] * (1.0 - math.exp(-elapsed / t1))       # y0 = 0 (straight)
        np.testing.assert_allclose(sim.nodes[s].position_m, expected, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(sim.targets[s], u_at[s], rtol=0, atol=1e-12)


def test_a_late_pass_applies_commands_from_their_receive_stamp(rig):
    """A pass 200 ms after a command arrived: the nodes moved toward it from its arrival, as if they had run all along."""
    make, listener, bridge = rig
    sim, t1 = make(), ROBOT.plant.time_constant_s
    sim.tick(100.0, wall_now_s=1.0e9)
    Recorder(listener).drain(100.0)                # the first feedback and heartbeats
    u = ROBOT.segments[0].layout.joints_from_clarke([0.003, 0.001])
    for frame in cp.pack_command(0, u, cp.AliveCounters())[0]:
        bridge.send(frame)
    stamps = [got[1] for got in iter(lambda: listener.recv(0.0), None)]
    assert len(stamps) == 2
    # The pass at 100.300 s (monotonic) sees the realtime clock 200 ms after the last frame arrived.
    sim.tick(100.300, wall_now_s=max(stamps) + 0.200)
    u_at = unpack_command(cp.pack_command(0, u, 0)[0], n=5)
    arrived_step = math.ceil(round((0.300 - (max(stamps) + 0.200 - min(stamps))) / STEP_S, 6))
    expected = u_at * (1.0 - math.exp(-(300 - arrived_step) * STEP_S / t1))
    np.testing.assert_allclose(sim.nodes[0].position_m, expected, rtol=1e-9)
    np.testing.assert_array_equal(sim.nodes[1].position_m, 0.0)


def test_fault_limits_are_the_documented_ones():
    """The bounds the docs state: delays up to 1 s, at most 4096 delayed frames."""
    assert MAX_DELAY_S == 1.0 and MAX_DELAYED_FRAMES == 4096


BAD_FAULTS = [
    ("drop_prob", 5), ("drop_prob", -0.1), ("drop_prob", float("nan")), ("drop_prob", True), ("drop_prob", "0.5"),
    ("corrupt_prob", -3), ("corrupt_prob", float("inf")), ("corrupt_prob", 1.0000001),
    ("delay_s", float("nan")), ("delay_s", 1e9), ("delay_s", -0.001), ("delay_s", float("inf")),
    ("delay_s", MAX_DELAY_S + 1e-9), ("delay_s", [0.1]),
    ("silence", [[9, 0]]), ("silence", [[0, 5]]), ("silence", [[-1, 0]]), ("silence", [[0]]), ("silence", [[1, 2, 3]]),
    ("silence", [["1", "2"]]), ("silence", [[1.0, 2]]), ("silence", [[True, 1]]), ("silence", "1:3"),
    ("silence", {"1": 3}), ("unsilence", [[4, 0]]), ("unsilence", [[0, 1], [2, 99]]),
]


@pytest.mark.parametrize("field, value", BAD_FAULTS, ids=repr)
def test_a_bad_fault_request_raises_naming_the_field_and_changes_nothing(rig, field, value):
    """Any one bad field makes the whole request fail with a ValueError naming it, and no fault changes, not even the good fields."""
    make, _, _ = rig
    sim = make(sim_silence="1:3", sim_drop_prob=0.1)
    before = sim.snapshot()["faults"]
    good = {"silence": [[0, 0]], "unsilence": [[1, 3]], "drop_prob": 0.5, "corrupt_prob": 0.5, "delay_s": 0.2}
    request = {**good, field: value}
    with pytest.raises(ValueError) as info:
        sim.set_faults(**request)
    assert isinstance(info.value, ValidationError)
    assert field in str(info.value)
    assert sim.snapshot()["faults"] == before


def test_good_fault_requests_apply_whole_and_report_the_faults_in_force(rig):
    """Boundary values are accepted; silence then unsilence of the same request both apply."""
    make, _, _ = rig
    sim = make()
    got = sim.set_faults(silence=[[3, 4], (0, 0)], drop_prob=1, corrupt_prob=0.0, delay_s=MAX_DELAY_S)
    assert got == {"silenced": [[0, 0], [3, 4]], "drop_prob": 1.0, "corrupt_prob": 0.0, "delay_s": 1.0}
    got = sim.set_faults(unsilence=[[3, 4]], delay_s=0)
    assert got == {"silenced": [[0, 0]], "drop_prob": 1.0, "corrupt_prob": 0.0, "delay_s": 0.0}
    assert sim.snapshot()["faults"] == got


@pytest.mark.parametrize("settings, fragment", [
    (dict(sim_delay_s=-1.0), "sim_delay_s"), (dict(sim_delay_s=float("nan")), "sim_delay_s"),
    (dict(sim_delay_s=5.0), "sim_delay_s"), (dict(sim_drop_prob=2.0), "sim_drop_prob"),
    (dict(sim_silence="abc"), "sim_silence"), (dict(sim_silence="1"), "sim_silence"),
    (dict(sim_silence="7:0"), "sim_silence"),
], ids=repr)
def test_bad_fault_settings_are_refused_at_start_naming_the_setting(rig, settings, fragment):
    """Start-up faults go through the same checks; the error names the setting."""
    make, _, _ = rig
    with pytest.raises(ValidationError, match=fragment):
        make(**settings)


def test_the_delayed_frame_queue_is_bounded_and_drops_beyond_it_are_counted(rig):
    """Feedback every 1 ms of 20 nodes delayed by 1 s: at most MAX_DELAYED_FRAMES wait, the rest is dropped and counted, the kept ones go out on time."""
    make, listener, _ = rig
    sim, rec = make(sim_feedback_period_s=0.001), Recorder(listener)
    sim.set_faults(delay_s=1.0)
    drive(sim, rec, 0.0, 0.299)                     # 300 ticks x 20 frames = 6000 frames delayed
    assert len(sim.delayed) == MAX_DELAYED_FRAMES == sim.snapshot()["delayed_frames"]
    assert sim.counts["delayed_dropped"] == 6000 - MAX_DELAYED_FRAMES
    assert rec.times(cp.Kind.FEEDBACK) == {}
    sim.set_faults(delay_s=0.0)
    drive(sim, rec, 0.300, 1.300)
    assert len(sim.delayed) == 0
    kept = sum(len(v) for v in rec.times(cp.Kind.FEEDBACK).values()) - 20 * 1001   # minus the undelayed ones
    assert kept == MAX_DELAYED_FRAMES


def test_snapshot_is_plain_data_a_stats_message_can_carry(rig):
    """snapshot() gives the counts, faults, queue length and simulated time as msgpack-able plain values."""
    import msgpack

    make, listener, _ = rig
    sim, rec = make(), Recorder(listener)
    drive(sim, rec, 0.0, 0.01)
    drive(sim, rec, 0.2, 0.2)
    snap = sim.snapshot()
    assert msgpack.unpackb(msgpack.packb(snap)) == snap
    assert snap["counts"]["heartbeats_missed"] == 1 and snap["counts"]["feedback_missed"] == 18
    assert snap["sim_time_s"] == pytest.approx(0.2)


class _LateWake(threading.Event):
    """A stop event whose first wait after ``after_s`` returns ``stall_s`` late: the thread was not scheduled."""

    def __init__(self, after_s: float, stall_s: float):
        super().__init__()
        self.at, self.stall_s = time.monotonic() + after_s, stall_s
        self.stalled: tuple[float, float] | None = None     # CLOCK_REALTIME, as frame stamps

    def wait(self, timeout=None):
        stopped = super().wait(timeout)
        if self.stalled is None and time.monotonic() >= self.at:
            t0 = time.time()
            time.sleep(self.stall_s)
            self.stalled = (t0, time.time())
        return stopped


def test_the_real_loop_keeps_its_heartbeat_schedule_through_a_stall(rig):
    """run() with a 350 ms stall: every heartbeat slot is sent once except those inside the stall, which are counted, and one heartbeat per node resumes.

    A slot is a heartbeat period of the sim's grid; a frame belongs to the slot its send
    time falls in. This holds under any scheduling jitter below one period, so the test
    does not depend on how busy the host is (the exact 1.5-period bound is checked on the
    fake clock above and over real processes in tests/integration/test_idle_schedule.py).
    """
    make, listener, _ = rig
    sim = make()
    stop = stalling = _LateWake(after_s=0.5, stall_s=0.35)
    snapshots = []
    wall_minus_mono = time.time() - time.monotonic()
    thread = threading.Thread(target=sim.run, args=(stop, snapshots.append))
    thread.start()
    try:
        time.sleep(1.4)
    finally:
        stop.set()
        thread.join(timeout=2)
    assert not thread.is_alive()
    slots: dict[tuple[int, int], list[int]] = {}
    for frame, stamp in iter(lambda: listener.recv(0.0), None):
        kind, s, j, _ = cp.parse_id(frame.arbitration_id, frame.is_extended_id)
        if kind == cp.Kind.HEARTBEAT:
            slot = math.floor((stamp - wall_minus_mono - sim.origin_s) / HEARTBEAT_S + 1e-3)
            slots.setdefault((s, j), []).append(slot)
    assert stalling.stalled is not None and sorted(slots) == NODES
    # The stall began at the wake-up for a due time at most one period before its start.
    stall = [(t - wall_minus_mono - sim.origin_s) / HEARTBEAT_S for t in stalling.stalled]
    resumed = math.floor(stall[1])
    missed = sim.counts["heartbeats_missed"]
    assert 3 <= missed <= 4                               # 350 ms pass over 3 or 4 due times
    for node, got in slots.items():
        assert got == sorted(set(got)), (node, got)       # never two heartbeats in one slot
        assert set(range(got[-1] + 1)) - set(got) == set(range(resumed - missed, resumed)), (node, got)
        assert resumed in got and resumed - missed >= stall[0] - 1, (node, got, stall)
    assert sim.counts["late_wakeups"] >= 1 and sim.snapshot()["max_lateness_s"] >= 0.3
    assert snapshots and snapshots[-1]["counts"]["heartbeats_missed"] == missed
