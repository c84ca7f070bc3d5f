"""`clarke simulate` and `clarke plot` as a user runs them: real processes, real files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import msgpack
import pytest
from mcap.reader import make_reader

CLARKE = [sys.executable, "-m", "cli.main"]
ROOT = Path(__file__).resolve().parents[2]


def run(*args, timeout=120):
    return subprocess.run([*CLARKE, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    proc = run("simulate", "--out", str(out), "--seed", "3")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out, proc.stdout, json.loads((out / "summary.json").read_text())


def test_simulate_writes_recordings_figures_and_summary(sim):
    """One command leaves both recordings, the three figures and the summary in the folder."""
    out, _, _ = sim
    for name in ("closed_loop.mcap", "open_loop.mcap", "fig8_clarke.png", "fig9_tracking.png",
                 "fig10_sequence.png", "summary.json"):
        assert (out / name).stat().st_size > 1000, name
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_meets_the_papers_limits_and_tracking(sim):
    """Four synchronized segments stay within v_max and a_max, converge under 0.1 mm, and the closed loop tracks at least 3x better than the open loop."""
    _, stdout, summary = sim
    o = summary["overall"]
    assert o["segments"] == 4 and o["synchronized"] and o["all_within_limits"]
    durations = {e["duration_s"] for e in summary["segments"]}
    assert len(durations) == 1 and durations.pop() == pytest.approx(max(e["own_duration_s"] for e in summary["segments"]))
    for e in summary["segments"]:
        assert e["peak_joint_velocity_m_s"] <= 0.01 * (1 + 1e-9)
        assert e["peak_joint_acceleration_m_s2"] <= 0.01 * (1 + 1e-9)
        assert e["closed_loop"]["final_m"] < 1e-4
        assert e["closed_loop_true"]["final_m"] < 1e-4
        assert abs(e["displacement_residual_desired_m"]) < 1e-15
    assert o["rms_open_over_closed_all_joints_true"] >= 3.0
    assert o["real_time_factor"] > 10  # the benchmark reports the figure; this only catches a collapse
    assert "synchronized" in stdout and "summary.json" in stdout


def test_recording_is_readable_with_plain_mcap_and_msgpack(sim):
    """Every topic is clarke/<robot>/<segment>/<kind> with msgpack maps carrying the documented fields and int stamps equal to the log time."""
    out, _, _ = sim
    fields = {"goal": {"position"}, "desired": {"position", "velocity", "acceleration"},
              "command": {"position"}, "measured": {"position", "joints"}}
    seen = set()
    with open(out / "closed_loop.mcap", "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            assert channel.message_encoding == "msgpack"
            root, robot, segment, kind = channel.topic.split("/")
            assert (root, robot) == ("clarke", "demo") and segment in "0123"
            msg = msgpack.unpackb(message.data)
            assert fields[kind] <= set(msg) and msg["v"] == 1
            assert isinstance(msg["stamp"], int) and msg["stamp"] == message.log_time
            assert all(len(msg[k]) == 2 for k in fields[kind] - {"joints"})
            if kind == "measured":
                assert len(msg["joints"]) == 5
            seen.add((segment, kind))
    assert len(seen) == 16


def test_simulation_is_deterministic_for_a_seed(sim, tmp_path):
    """The same seed gives the same recording content and summary; another seed does not."""
    out, _, summary = sim
    again = run("simulate", "--out", str(tmp_path / "a"), "--seed", "3")
    other = run("simulate", "--out", str(tmp_path / "b"), "--seed", "4")
    assert again.returncode == 0 and other.returncode == 0
    s2 = json.loads((tmp_path / "a" / "summary.json").read_text())
    s3 = json.loads((tmp_path / "b" / "summary.json").read_text())
    for s in (summary, s2, s3):
        s["overall"].pop("real_time_factor")
    assert s2 == summary
    assert s3["segments"][0]["goal_clarke_m"] != summary["segments"][0]["goal_clarke_m"]

    def payloads(p):
        with open(p, "rb") as f:
            return [m.data for _, _, m in make_reader(f).iter_messages()]
    assert payloads(out / "closed_loop.mcap") == payloads(tmp_path / "a" / "closed_loop.mcap")


def test_plot_redraws_figures_and_summary_from_a_recording(sim, tmp_path):
    """`clarke plot` on the recordings gives the figures and the same limit figures as the simulation."""
    out, _, summary = sim
    proc = run("plot", str(out / "closed_loop.mcap"), "--open-loop", str(out / "open_loop.mcap"),
               "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    for name in ("fig8_clarke.png", "fig9_tracking.png", "fig10_sequence.png"):
        assert (tmp_path / name).stat().st_size > 1000
    replot = json.loads((tmp_path / "summary.json").read_text())
    for a, b in zip(replot["segments"], summary["segments"]):
        assert a["peak_joint_velocity_m_s"] == b["peak_joint_velocity_m_s"]
        assert a["closed_loop"] == b["closed_loop"] and a["open_loop"] == b["open_loop"]


def test_exact_mode_is_shorter_than_paper_mode(tmp_path):
    """The exact mode's synchronized motion is shorter than the paper mode's for the same goals, and still within limits."""
    res = {}
    for mode in ("paper", "exact"):
        proc = run("simulate", "--out", str(tmp_path / mode), "--seed", "5", "--mode", mode)
        assert proc.returncode == 0, proc.stderr
        res[mode] = json.loads((tmp_path / mode / "summary.json").read_text())
    assert res["exact"]["overall"]["all_within_limits"]
    assert res["exact"]["overall"]["duration_s"] < 0.85 * res["paper"]["overall"]["duration_s"]
    peak = max(max(e["peak_joint_velocity_analytic_m_s"] / 0.01, e["peak_joint_acceleration_analytic_m_s2"] / 0.01)
               for e in res["exact"]["segments"])
    assert peak == pytest.approx(1.0, rel=5e-3)


@pytest.mark.parametrize("args, needle", [
    (["simulate", "--out", "/tmp/x", "--segment-count", "0"], "segments must be a positive integer"),
    (["plot", "/nonexistent.mcap", "--out", "/tmp/x"], "no such recording"),
    (["simulate", "--out", "/tmp/x", "--robot-file", "/nonexistent.toml"], "cannot read robot file"),
])
def test_bad_input_gives_a_clear_error_and_exit_code_2(args, needle):
    """A wrong argument ends the command with exit code 2 and a message naming the problem, not a traceback."""
    proc = run(*args)
    assert proc.returncode == 2 and needle in proc.stderr and "Traceback" not in proc.stderr


def test_dbc_command_writes_the_shipped_database_and_variants(tmp_path):
    """`clarke dbc` prints the shipped demo.dbc for the paper robot and a loadable FD / robot-id variant."""
    import cantools

    proc = run("dbc")
    assert proc.returncode == 0 and proc.stdout == (ROOT / "robot_bridge" / "data" / "demo.dbc").read_text()
    out = tmp_path / "fd.dbc"
    assert run("dbc", "--fd", "--robot-id", "3", "--out", str(out)).returncode == 0
    db = cantools.database.load_file(str(out))
    commands = [m for m in db.messages if m.name.startswith("CMD_")]
    assert len(commands) == 4 and all(m.is_fd and m.is_extended_frame for m in commands)
    assert all(m.frame_id >> 16 == 3 for m in db.messages)
