"""The limits of robot files, options and recording metadata (common/limits.py, cli/options.py; docs/robot-file.md)."""

from __future__ import annotations

import argparse
import json
import os
import threading
from pathlib import Path

import pytest

from cli.options import OPTIONS, check_options
from common import limits
from common.errors import ConfigError
from common.robot import load_robot, paper_demo, parse_toml, robot_from_dict
from recordings.recording import robot_from_metadata

ROOT = Path(__file__).resolve().parents[3]
SHIPPED = sorted([*ROOT.glob("examples/robots/*.toml"), *ROOT.glob("common/data/*.toml")])


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_robot_file_is_within_the_limits(path):
    """The limits reject none of the shipped robot files."""
    robot = load_robot(path)
    assert 1 <= len(robot.segments) <= limits.MAX_SEGMENTS
    assert path.stat().st_size < limits.MAX_ROBOT_FILE_BYTES


def _robot(segments: int = 1, n: int = 3) -> dict:
    data = paper_demo().to_dict()
    data["segments"] = [{"n": n, "length_m": 0.07, "distance_m": 0.01}] * segments
    return data


def test_the_largest_robot_is_accepted_and_one_more_segment_or_joint_is_refused():
    """64 segments of 64 joints is a robot; 65 segments or 65 joints is an error naming the count."""
    assert len(robot_from_dict(_robot(64, 64)).segments) == 64
    with pytest.raises(ConfigError, match=r"at most 64 \[\[segments\]\], got 65"):
        robot_from_dict(_robot(65))
    with pytest.raises(ConfigError, match="segment 0: n must be at most 64 .*got 65"):
        robot_from_dict(_robot(1, 65))
    with pytest.raises(ConfigError, match="segments must be at most 64, got 65"):
        paper_demo().with_segment_count(65)


def test_t_user_s_is_bounded_by_an_hour():
    """framework.t_user_s = 3600 s is accepted, 3600.5 s refused naming the parameter."""
    data = _robot()
    data["framework"]["t_user_s"] = 3600.0
    robot_from_dict(data)
    data["framework"]["t_user_s"] = 3600.5
    with pytest.raises(ConfigError, match="framework.t_user_s must be <= 3600"):
        robot_from_dict(data)


def test_a_fifo_is_refused_without_blocking(tmp_path):
    """Reading a FIFO as a robot file returns an error at once (no writer ever opens it)."""
    fifo = tmp_path / "robot.toml"
    os.mkfifo(fifo)
    result = {}

    def read():
        try:
            load_robot(fifo)
        except ConfigError as exc:
            result["error"] = str(exc)
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(5.0)
    assert not reader.is_alive(), "reading a FIFO blocked"
    assert "is a FIFO (named pipe), not a regular file" in result["error"]


def test_a_device_a_folder_and_a_big_file_are_refused(tmp_path):
    """/dev/zero, a folder and a file one byte over the limit are refused by kind and size."""
    with pytest.raises(ConfigError, match="/dev/zero is a character device, not a regular file"):
        load_robot("/dev/zero")
    with pytest.raises(ConfigError, match="is a directory, not a regular file"):
        load_robot(tmp_path)
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (limits.MAX_ROBOT_FILE_BYTES + 1))
    with pytest.raises(ConfigError, match="larger than 1 MiB"):
        load_robot(big)
    big.write_bytes(b"#" * (limits.MAX_ROBOT_FILE_BYTES - 1) + b"\n")   # exactly at the limit: read, then no segments
    with pytest.raises(ConfigError, match="at least one"):
        load_robot(big)


def test_text_that_is_not_utf8_names_the_byte(tmp_path):
    """UTF-16 is named as such; Latin-1 names the offset of the first bad byte."""
    path = tmp_path / "r.toml"
    path.write_bytes("[robot]\n".encode("utf-16"))
    with pytest.raises(ConfigError, match="not UTF-8 text \\(it looks like UTF-16\\): byte 0xff at offset 0"):
        load_robot(path)
    path.write_bytes(b"# M\xfcller\n")
    with pytest.raises(ConfigError, match="byte 0xfc at offset 3"):
        load_robot(path)


@pytest.mark.parametrize("depth", [9, 50, 100_000])
def test_nesting_deeper_than_the_limit_is_refused(depth):
    """Arrays nested 9, 50 or 100000 deep (past the parser's recursion limit) get the same error."""
    text = "x = " + "[" * depth + "]" * depth + "\n"
    with pytest.raises(ConfigError, match="nested more than 8 deep"):
        parse_toml(text, "f.toml")


def test_nesting_depth_is_measured_without_recursion():
    """nesting_depth counts dicts and lists iteratively and stops early."""
    deep: list = []
    for _ in range(100_000):
        deep = [deep]
    assert limits.nesting_depth(deep) == limits.MAX_NESTING + 1
    assert limits.nesting_depth({"a": [1, {"b": []}]}) == 4
    assert limits.nesting_depth(3) == 0


@pytest.mark.parametrize("description, fragment", [
    (json.dumps(_robot(65)), "at most 64 [[segments]], got 65"),
    (json.dumps(_robot(1, 10**6)), "segment 0: n must be at most 64"),
    ("[" * 100_000 + "]" * 100_000, "nested more than 8 deep"),
    ("[1, 2]", "a robot description must be a table"),
    ("{", "no valid 'description' JSON"),
    (json.dumps(_robot()) + " " * limits.MAX_ROBOT_FILE_BYTES, "more than 1 MiB"),
])
def test_recording_metadata_is_checked_as_a_robot_file(description, fragment):
    """A clarke.robot record is refused with the robot file's limits, the error naming the recording's metadata."""
    with pytest.raises(ConfigError) as info:
        robot_from_metadata({"description": description}, Path("rec.mcap"))
    assert str(info.value).startswith("rec.mcap metadata: ") and fragment in str(info.value), str(info.value)


def test_check_simulated_samples_names_the_product():
    """The bound holds for samples x segments; one more is refused."""
    limits.check_simulated_samples(250_000, 4, "why")
    with pytest.raises(ConfigError, match="250001 samples x 4 segments = 1000004"):
        limits.check_simulated_samples(250_001, 4, "why")


@pytest.mark.parametrize("command, flag, dest", [(c, f, d) for c, table in OPTIONS.items() for f, d in table])
def test_every_numeric_option_refuses_nan_and_a_huge_value(command, flag, dest):
    """Each option's check refuses NaN (floats) or a huge integer, naming the flag."""
    for bad in (float("nan"), 10**12):
        args = argparse.Namespace(**{dest: str(bad) if dest == "segment_counts" else bad})
        with pytest.raises(ConfigError, match=f"^{flag}"):
            check_options(command, args)


def test_the_options_defaults_pass():
    """Every subcommand's default values pass check_options."""
    from cli.main import build_parser
    from cli.options import _subparsers

    parser = build_parser()
    for command, sub in _subparsers(parser).items():
        defaults = {a.dest: a.default for a in sub._actions if a.default is not argparse.SUPPRESS}
        check_options(command, argparse.Namespace(**defaults))
