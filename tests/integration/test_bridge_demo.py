"""The robot bridge and the networked demo as real processes over Zenoh, with a real bus log."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import cantools
import can
import msgpack
import numpy as np
import pytest

from common import keys
from common.config import Settings
from common.robot import paper_demo
from robot_bridge import clarke_can as cp

from zenoh_harness import ROOT, wait_for

pytestmark = pytest.mark.integration
ROBOT = paper_demo()
FW = ROBOT.framework
DBC = ROOT / "robot_bridge" / "data" / "demo.dbc"
RATE_LIMIT = Settings().rate_limit_factor * FW.v_max_m_s


def k(segment, kind):
    return keys.segment_key("demo", segment, kind)


def command_frames(log_path: Path):
    """(time, segment, joint targets) for every complete set of command frames in a candump log."""
    pending: dict[int, dict[int, tuple[float, cp.CommandFrame]]] = {}
    out = []
    for msg in can.CanutilsLogReader(str(log_path)):
        frame = cp.Frame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_fd)
        kind = cp.parse_id(frame.arbitration_id, frame.is_extended_id)[0]
        if kind != cp.Kind.COMMAND:
            continue
        cmd = cp.decode(frame)
        pending.setdefault(cmd.segment, {})[cmd.frame_index] = (msg.timestamp, cmd)
        if len(pending[cmd.segment]) == 2:            # five joints: frames 0 and 1
            parts = [pending[cmd.segment][i][1] for i in (0, 1)]
            out.append((msg.timestamp, cmd.segment, np.array(parts[0].targets_m + parts[1].targets_m)))
            pending[cmd.segment] = {}
    return out


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    proc = subprocess.run([sys.executable, "-m", "cli.main", "demo", "--out", str(out), "--seed", "1", "--settle", "1.5"],
                          cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, proc.stdout, json.loads((out / "summary.json").read_text())


def test_demo_runs_every_service_as_a_process_and_reaches_the_goals_within_limits(demo):
    """`clarke demo` drives four synchronized segments through the bridge and its simulated bus to their goals, within v_max and a_max."""
    out, stdout, summary = demo
    o = summary["overall"]
    assert o["segments"] == 4 and o["synchronized"] and o["all_within_limits"]
    for e in summary["segments"]:
        assert e["closed_loop"]["final_m"] < 1e-4, e
        assert e["peak_joint_velocity_m_s"] <= FW.v_max_m_s * (1 + 1e-9)
    for name in ("recording.mcap", "bus.log", "fig8_clarke.png", "fig9_tracking.png", "fig10_sequence.png",
                 "open_loop_model.mcap"):
        assert (out / name).stat().st_size > 1000, name
    for name in ("router", "recorder", "bridge", "controller", "trajectory", "planner"):   # README's output table
        assert (out / f"{name}.log").is_file(), name
    assert "stopped every service" in stdout and "moving:" in stdout
    assert o["rejected_in_recording"] == {}


def test_the_demos_foxglove_recording_decodes_fully_and_draws_the_recorded_robot(demo):
    """recording.foxglove.mcap: every channel has a schema, every message decodes, every scene's
    measured tip is the kinematics of the recorded measured state within 0.1 mm."""
    from mcap.reader import make_reader

    from common.kinematics import chain_shape
    from foxglove_decode import decoder
    from recordings.recording import read_recording

    out, _, _ = demo
    rec = read_recording(out / "recording.mcap")
    streams = [rec.stream(s, "measured") for s in range(len(ROBOT.segments))]
    d = [seg.reference_distance_m for seg in ROBOT.segments]
    length = [seg.length_m for seg in ROBOT.segments]
    with open(out / "recording.foxglove.mcap", "rb") as f:
        reader = make_reader(f)
        info = reader.get_summary()
        assert all(ch.schema_id for ch in info.channels.values())
        decoders = {cid: decoder(info.schemas[ch.schema_id].name, info.schemas[ch.schema_id].encoding,
                                 info.schemas[ch.schema_id].data) for cid, ch in info.channels.items()}
        scenes = status = 0
        for _, ch, m in reader.iter_messages():
            msg = decoders[ch.id](m.data)
            status += ch.topic == "/status"
            if ch.topic != "/scene":
                continue
            rho = np.zeros((len(streams), 2))
            for s, st in enumerate(streams):
                i = np.searchsorted(st.stamp_ns, m.log_time, side="right") - 1
                rho[s] = st["position"][max(i, 0)] if i >= 0 else 0.0
            points, _ = chain_shape(rho, d, length, 20)
            tips = {e["id"]: e["lines"][0]["points"][-1] for e in msg["entities"] if e["id"].startswith("measured/")}
            for s in range(len(streams)):
                tip = tips[f"measured/S{s}"]
                assert np.abs([tip.get("x", 0.0), tip.get("y", 0.0), tip.get("z", 0.0)] - points[s][-1]).max() < 1e-4
            scenes += 1
    assert scenes > 100 and status > 0, (scenes, status)


def test_demo_progress_separates_motion_and_settling(demo):
    """Issue 13: the progress says which seconds are the motion and which the settling after it."""
    _, stdout, _ = demo
    assert "s of motion (then 1.5 s settle)" in stdout and "settling:" in stdout, stdout
    assert "recording the motion, then 1.5 s of settling" in stdout


def _recorded(out: Path):
    """Joint values implied by the recorded commands, per segment; the first and last command
    stamps [s]; the bridge's last stats; the commands the recorder missed (sequence gaps)."""
    from mcap.reader import make_reader

    commands = {s: [] for s in range(4)}
    first_stamp, last_stamp, bridge_stats = None, None, None
    last_seq, missed = {}, 0
    with open(out / "recording.mcap", "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if "/stats/bridge/" in channel.topic:
                bridge_stats = msgpack.unpackb(message.data)
            elif channel.topic.endswith("/command"):
                seg = int(channel.topic.split("/")[2])
                msg = msgpack.unpackb(message.data)
                first_stamp = msg["stamp"] if first_stamp is None else first_stamp
                last_stamp = msg["stamp"]
                if seg in last_seq and msg["seq"] > last_seq[seg] + 1:
                    missed += msg["seq"] - last_seq[seg] - 1
                last_seq[seg] = msg["seq"]
                commands[seg].append(ROBOT.segments[seg].layout.joints_from_clarke(msg["position"]))
    return ({s: np.array(v) for s, v in commands.items()}, first_stamp * 1e-9, last_stamp * 1e-9, bridge_stats,
            missed)


def test_the_bus_log_decodes_with_cantools_into_the_joints_the_recorded_commands_imply(demo):
    """Command frames in the candump log decode (cantools + shipped DBC) to D @ command of recorded commands, within 1 um."""
    out, _, _ = demo
    db = cantools.database.load_file(str(DBC))
    implied, first_stamp_s, last_stamp_s, bridge_stats, missed = _recorded(out)
    clamped = sum(v for k, v in bridge_stats["events"].items() if k.startswith("clamped_"))
    judged_until_s = min(last_stamp_s, bridge_stats["stamp"] * 1e-9)
    matched = unmatched = 0
    previous = {}
    for msg in can.CanutilsLogReader(str(out / "bus.log")):
        kind, seg, index, _ = cp.parse_id(msg.arbitration_id, msg.is_extended_id)
        # Judged: frames while the recorder listened, up to the bridge's last recorded stats: its
        # clamp count says nothing of later frames (a frame set clamped 0.2 s after the last stats
        # was once taken for an unexplained one).
        if kind != cp.Kind.COMMAND or not first_stamp_s + 0.05 <= msg.timestamp <= judged_until_s:
            continue
        decoded = db.decode_message(msg.arbitration_id, bytes(msg.data))
        names = [f"Target_J{3 * index + i}" for i in range(3) if f"Target_J{3 * index + i}" in decoded]
        values = np.array([decoded[name] for name in names])
        cols = implied[seg][:, 3 * index:3 * index + len(values)]
        held = msg.arbitration_id in previous and np.array_equal(previous[msg.arbitration_id], values)
        previous[msg.arbitration_id] = values
        if np.abs(cols - values).max(axis=1).min() <= 0.5e-6 + 1e-12:
            matched += 1
        elif not held:                  # a hold re-sends the last (possibly clamped) target
            unmatched += 1
    assert matched > 3000
    # Only frames the bridge reported as clamped differ, and the two frames of each command the
    # recorder did not receive (Zenoh drops to a congested subscriber; counted from its seq gaps).
    assert unmatched <= 2 * clamped + 2 * missed, (unmatched, clamped, missed)
    feedback = [m for m in can.CanutilsLogReader(str(out / "bus.log"))
                if cp.parse_id(m.arbitration_id, False)[0] == cp.Kind.FEEDBACK]
    decoded = db.decode_message(feedback[-1].arbitration_id, bytes(feedback[-1].data))
    assert abs(decoded["Position"]) < 0.033 and "CRC" in decoded and "Counter" in decoded


def _assert_rate_limited(sets):
    """No joint target moves more than r * dt between consecutive frame sets of a segment (so over no window)."""
    for s in range(4):
        mine = [(t, j) for t, seg, j in sets if seg == s]
        t = np.array([x[0] for x in mine])
        j = np.array([x[1] for x in mine])
        step = np.abs(np.diff(j, axis=0)).max(axis=1)
        allowed = RATE_LIMIT * (np.diff(t) + 0.2e-3) + 2e-6   # wall-clock log vs the bridge's monotonic clock
        assert (step <= allowed).all(), (s, (step / allowed).max())


def test_no_command_frame_in_the_demo_exceeds_the_rate_limit(demo):
    """Between consecutive command frame sets of a segment no joint target moves faster than the bridge's rate limit."""
    out, _, _ = demo
    _assert_rate_limited(command_frames(out / "bus.log"))


# realtime_priority > 0 also moves the bridge's and controller's event callbacks onto Zenoh's receiving threads
@pytest.mark.parametrize("realtime_priority", ["0", "10"], ids=["normal", "realtime"])
def test_a_killed_controller_makes_the_bridge_hold_and_no_frame_exceeds_the_rate_limit(net, bus, tmp_path,
                                                                                       realtime_priority):
    """kill -9 of the controller mid-motion: within command_timeout_s the bridge re-sends its last target (status holding), never jumping."""
    bus.subscribe("clarke/demo/**")
    log = tmp_path / "bus.log"
    rt = {"realtime_priority": realtime_priority}
    net.start("bridge", bus_log=str(log), command_timeout_s="0.1", **rt)
    ctl = net.start("controller", **rt)
    net.start("trajectory", **rt)
    net.start("planner", **rt)
    wait_for(lambda: all(bus.get(k(s, "command")) for s in range(4)), 20, "commands")
    proc = net.run_cli("goto", "--bend", "0", "1.5", "0.3", "--bend", "1", "1.0", "2.0", "--bend", "2", "1.2", "-1.0",
                       "--bend", "3", "0.8", "3.0")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    time.sleep(2.0)                                        # mid-motion
    ctl.send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    st = wait_for(lambda: (s := bus.stats("demo", "bridge")) and s["status"].startswith("holding") and s, 3, "holding")
    assert time.monotonic() - t_kill < 0.1 + 2 * 0.25 + 0.3     # timeout + stats period slack
    assert st["events"]["hold"] >= 4
    time.sleep(0.5)
    held = [x for x in command_frames(log) if x[0] > time.time() - 0.3]
    assert held, "hold frames are being sent"
    for s in range(4):
        mine = [j for _, seg, j in held if seg == s]
        assert np.abs(np.array(mine) - mine[-1]).max() < 1e-9    # the same target, held
    _assert_rate_limited(command_frames(log))


def test_a_silenced_actuator_is_reported_by_the_bridge(net, bus):
    """Silencing node S2J4 through the simulated bus's fault query shows it as silent in the bridge's stats and clarke status."""
    bus.subscribe("clarke/demo/**")
    net.start("bridge")
    wait_for(lambda: (s := bus.stats("demo", "bridge")) and s["status"] == "ok", 20, "bridge ok")
    replies = [msgpack.unpackb(r.ok.payload.to_bytes()) for r in
               bus.session.get(keys.actuator_faults_key("demo"), payload=msgpack.packb({"silence": [[2, 4]]}), timeout=3)
               if r.ok is not None]
    assert replies and replies[0]["ok"] and [2, 4] in replies[0]["silenced"]
    st = wait_for(lambda: (s := bus.stats("demo", "bridge")) and "silent:S2J4" in s["status"] and s, 3, "silent node")
    assert st["detail"]["silent_nodes"] == ["S2J4"]
    table = net.run_cli("status", "--wait", "0.6").stdout
    assert "silent:S2J4" in table
