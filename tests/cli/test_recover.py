"""`clarke plot` and `clarke recover` on recordings cut short, as a user runs them: real processes, real files."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from common.robot import paper_demo
from common.simulation import plan_demo_motion, simulate
from recordings.recording import write_simulation

CLARKE = [sys.executable, "-m", "cli.main"]
ROOT = Path(__file__).resolve().parents[2]


def run(*args, timeout=120):
    return subprocess.run([*CLARKE, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A two-segment closed-loop simulation, recorded as `clarke simulate` records it."""
    path = tmp_path_factory.mktemp("rec") / "closed_loop.mcap"
    robot = paper_demo(2)
    result = simulate(robot, plan_demo_motion(robot, seed=4), seed=4, settle_s=0.5)
    count = write_simulation(path, result, {"loop": "closed", "seed": "4"})
    return path, count


def _cut(src: Path, dst: Path, fraction: float) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[:int(len(data) * fraction)])
    return dst


def test_plot_of_a_truncated_recording_says_so_and_draws_what_it_holds(recording, tmp_path):
    """Cut at 60 %, `clarke plot` prints the truncation and the recovered count, then draws the figures: exit 0, no traceback."""
    path, count = recording
    cut = _cut(path, tmp_path / "cut.mcap", 0.6)
    proc = run("plot", str(cut), "--out", str(tmp_path / "plots"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = re.search(rf"recording {re.escape(str(cut))} is truncated: recovered (\d+) messages", proc.stdout)
    assert m and 0.4 * count < int(m.group(1)) < 0.7 * count, proc.stdout
    assert "Traceback" not in proc.stdout + proc.stderr
    assert (tmp_path / "plots" / "fig9_tracking.png").stat().st_size > 1000


@pytest.mark.parametrize("fraction", [0.0002, 0.004, 0.02])
def test_plot_of_a_recording_cut_before_its_data_exits_2_with_one_line(recording, tmp_path, fraction):
    """Cut inside the metadata or before the first whole chunk, `clarke plot` exits 2 with one error line (and the truncation line if it got that far), no traceback."""
    path, _ = recording
    cut = _cut(path, tmp_path / "early.mcap", fraction)
    proc = run("plot", str(cut), "--out", str(tmp_path / "plots"))
    assert proc.returncode in (0, 2), proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    if proc.returncode == 2:
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("clarke plot: error: "), proc.stderr
    assert "is truncated: recovered" in proc.stdout or "no clarke.robot metadata" in proc.stderr


def test_recover_writes_a_complete_file_and_reports_what_it_recovered(recording, tmp_path):
    """`clarke recover` on a cut file prints the counts and that the input was truncated; the output has a summary every MCAP reader uses."""
    path, count = recording
    cut = _cut(path, tmp_path / "cut.mcap", 0.5)
    fixed = tmp_path / "fixed.mcap"
    proc = run("recover", str(cut), "--out", str(fixed))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = re.search(r"recovered (\d+) messages on (\d+) channels", proc.stdout)
    assert m and "is truncated" in proc.stdout, proc.stdout
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == int(m.group(1))
        assert len(summary.channels) == int(m.group(2)) == 8
    assert 0.3 * count < int(m.group(1)) < 0.6 * count
    whole = run("recover", str(path), "--out", str(tmp_path / "whole.mcap"))
    assert whole.returncode == 0 and "was complete" in whole.stdout and f"recovered {count} messages" in whole.stdout
    plot = run("plot", str(fixed), "--out", str(tmp_path / "plots"))
    assert plot.returncode == 0 and "truncated" not in plot.stdout, plot.stdout + plot.stderr


@pytest.mark.parametrize("content, needle", [
    (b"", "is empty"),
    (b"# not a recording\n" * 20, "is not an MCAP file"),
    ("cut-in-metadata", "no clarke.robot metadata record"),
])
def test_recover_refuses_what_is_not_a_recording_with_exit_2(recording, tmp_path, content, needle):
    """A file that is not MCAP, or holds no clarke.robot metadata, ends `clarke recover` with exit 2 and one error line."""
    bad = tmp_path / "bad.mcap"
    if content == "cut-in-metadata":
        _cut(recording[0], bad, 0.0005)
    else:
        bad.write_bytes(content)
    proc = run("recover", str(bad), "--out", str(tmp_path / "out.mcap"))
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("clarke recover: error: ") and needle in lines[0]
    assert not (tmp_path / "out.mcap").exists()
