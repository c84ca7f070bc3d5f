"""`clarke simulate --joint-bias-m`: a constant joint bias in the offline plant, as a user runs it (real processes, real files)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

CLARKE = [sys.executable, "-m", "cli.main"]
ROOT = Path(__file__).resolve().parents[2]


def run(*args, timeout=120):
    return subprocess.run([*CLARKE, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("value, needle", [
    ("nan", "finite numbers of metres with |b| <= 0.01 m, got nan"),
    ("inf", "got inf"),
    ("0.0101", "|b| <= 0.01 m, got 0.0101"),
    ("-0.02", "got -0.02"),
    ("0.001,0.002", "one number (joint 0 of every segment) or one per joint of the robot (20 = 5 + 5 + 5 + 5), got 2"),
    ("half a mm", "numbers of metres separated by commas"),
])
def test_a_bad_bias_is_one_line_naming_the_flag_exit_2_and_nothing_written(tmp_path, value, needle):
    """Non-finite, beyond 10 mm, the wrong count or not a number: exit 2, one stderr line naming --joint-bias-m, no output folder."""
    out = tmp_path / "out"
    proc = run("simulate", "--out", str(out), f"--joint-bias-m={value}")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith("clarke simulate: error: --joint-bias-m ") and needle in lines[0], lines[0]
    assert not out.exists()


def test_the_bias_is_on_joint_0_of_every_segment_recorded_and_in_the_plant(tmp_path):
    """--joint-bias-m 0.0005 on a one-segment run: the run info holds every joint's bias, and the noise-free final error
    holds the bias's part outside the decoder's image, (I - DE) b = 0.3 mm on joint 0 (n = 5), which no controller removes."""
    out = tmp_path / "bias"
    proc = run("simulate", "--out", str(out), "--segment-count", "1", "--settle", "1", "--joint-bias-m", "0.0005")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "joint bias on 1 joints, |b| <= 0.5 mm" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert [float(x) for x in summary["run"]["joint_bias_m"].split(",")] == [0.0005, 0.0, 0.0, 0.0, 0.0]
    true_final = summary["segments"][0]["closed_loop_true"]["final_m"]
    # 0.3 mm + P's share of E b on joint 0 (0.2 mm / 11 = 0.018 mm) + the noise's trace; without bias about 0.01 mm
    assert 0.29e-3 < true_final < 0.34e-3
