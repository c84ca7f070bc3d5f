"""Issue 13's friction with the command line, as a user meets it: real processes unless noted.

One meaning per option (--robot-file FILE, --robot NAME, --segments a selection, counts as
--segment-count), the old spellings deprecated but working, errors from the subcommand's own
parser, plain help, status without a router, goto's --joints that do not sum to zero, and
simulate's default segments from the robot file.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cli import main as cli_main

CLARKE = [sys.executable, "-m", "cli.main"]
ROOT = Path(__file__).resolve().parents[2]
MARKUP = ("``", "`", ":func:", ":mod:", ":class:", ":meth:", ":math:", ":data:")


def clean_env(**extra) -> dict:
    """The environment without the caller's CLARKE_ settings, plus ``extra``."""
    return {**{k: v for k, v in os.environ.items() if not k.startswith("CLARKE_")}, **extra}


def run(*args, timeout=120, **env):
    return subprocess.run([*CLARKE, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env=clean_env(**env))


def dead_endpoint() -> str:
    """A loopback endpoint where nothing listens (a port that was free a moment ago)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def deprecations(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if "is deprecated" in line]


# ------------------------------------------------------------------------------ help and errors
def test_top_level_help_is_plain_text():
    proc = run("--help")
    assert proc.returncode == 0
    for mark in MARKUP:
        assert mark not in proc.stdout, (mark, proc.stdout)
    assert "clarke <subcommand> --help" in " ".join(proc.stdout.split())


def test_every_subcommand_help_is_plain_text(capsys):
    """In-process, for speed: every subcommand's --help (descriptions from the cmd_* docstrings) has no markup."""
    for name in cli_main._subparsers(cli_main.build_parser()):
        with pytest.raises(SystemExit):
            cli_main.main([name, "--help"])
        text = capsys.readouterr().out
        assert text.startswith(f"usage: clarke {name}"), name
        for mark in MARKUP:
            assert mark not in text, (name, mark, text)


def test_an_unknown_option_is_reported_by_the_subcommand_with_a_hint():
    """`clarke demo --segments 0`: the demo's parser says it (its usage, exit 2) and why the demo has none."""
    proc = run("demo", "--out", "/tmp/never-written", "--segments", "0")
    assert proc.returncode == 2
    assert proc.stderr.startswith("usage: clarke demo"), proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("clarke demo: error: unrecognized arguments: --segments 0"), last
    assert "every segment of its robot file" in last and "--robot-file" in last
    other = run("simulate", "--out", "/tmp/never-written", "--wait", "1")
    assert other.returncode == 2 and "clarke simulate: error: unrecognized arguments: --wait 1" in other.stderr
    assert "--wait is an option of clarke status, health" in other.stderr


# ------------------------------------------------------------------------------ one meaning per option
@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--out", "/tmp/never-written", "--robot", "/nonexistent.toml"], "cannot read robot file"),
    (["demo", "--out", "/tmp/never-written", "--robot", "/nonexistent.toml"], "cannot read robot file"),
    (["simulate", "--out", "/tmp/never-written", "--segments", "0"], "segments must be a positive integer"),
])
def test_old_spellings_still_work_and_say_once_that_they_are_deprecated(argv, needle):
    """--robot FILE (demo, simulate) and --segments N (simulate) act as before, with one deprecation line."""
    proc = run(*argv)
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
    lines = deprecations(proc.stderr)
    old = argv[-2]
    new = {"--robot": "--robot-file", "--segments": "--segment-count"}[old]
    assert len(lines) == 1 and f"warning: {old} " in lines[0] and f"use {new} " in lines[0], proc.stderr


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--out", "/tmp/never-written", "--robot-file", "/nonexistent.toml"], "cannot read robot file"),
    (["demo", "--out", "/tmp/never-written", "--robot-file", "/nonexistent.toml"], "cannot read robot file"),
    (["simulate", "--out", "/tmp/never-written", "--segment-count", "0"], "segments must be a positive integer"),
])
def test_new_spellings_say_nothing_deprecated(argv, needle):
    proc = run(*argv)
    assert proc.returncode == 2 and needle in proc.stderr and not deprecations(proc.stderr), proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_bench_net_counts_are_segment_counts(capsys):
    """In-process parse: --segment-counts; the old --segments still sets it, with one line on stderr."""
    parser = cli_main.build_parser()
    assert parser.parse_args(["bench-net"]).segment_counts == "1,2,4,8,12"
    assert parser.parse_args(["bench-net", "--segment-counts", "1,4"]).segment_counts == "1,4"
    assert parser.parse_args(["bench-net", "--only", "1khz"]).only == "1khz"
    assert capsys.readouterr().err == ""
    assert parser.parse_args(["bench-net", "--segments", "2,8"]).segment_counts == "2,8"
    assert len(deprecations(capsys.readouterr().err)) == 1


def test_robot_means_a_name_and_segments_a_selection_in_the_service_commands():
    """run/status/goto/health keep --robot NAME and --segments SELECTION; demo/simulate take --robot-file."""
    subs = cli_main._subparsers(cli_main.build_parser())
    for name in ("run", "status", "health", "goto", "reset-faults"):
        acts = subs[name]._option_string_actions
        assert acts["--robot"].dest == "robot" and acts["--segments"].dest == "segments"
        assert acts["--robot-file"].dest == "robot_file"
    for name in ("demo", "simulate"):
        assert subs[name]._option_string_actions["--robot-file"].dest == "robot_file"
        assert "deprecated" in subs[name]._option_string_actions["--robot"].help


# ------------------------------------------------------------------------------ status and goto
@pytest.mark.parametrize("json_flag", [[], ["--json"]])
def test_status_without_a_router_says_it_cannot_reach_the_endpoint(json_flag):
    endpoint = dead_endpoint()
    proc = run("status", "--connect", endpoint, "--wait", "0.2", *json_flag, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr.startswith(f"clarke status: error: cannot reach {endpoint} (zenoh_connect, peer mode)"), \
        proc.stderr
    assert proc.stdout == ""


def test_zenohs_own_log_lines_go_to_stderr_and_leave_gotos_json_whole():
    """Zenoh's Rust logger writes to file descriptor 1: with RUST_LOG=debug goto's stdout is still one JSON reply."""
    proc = run("goto", "--joints", "0", "0.001", "0", "0", "0", "0", "--project", "--timeout", "0.3",
               "--connect", dead_endpoint(), timeout=60, RUST_LOG="debug")
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert json.loads(proc.stdout)["ok"] is False, proc.stdout[:2000]
    assert "DEBUG" in proc.stderr and "zenoh" in proc.stderr   # the log lines are there, on stderr


@pytest.mark.parametrize("closed", [">&-", "2>&-"], ids=["stdout", "stderr"])
def test_a_service_runs_with_stdout_or_stderr_closed(closed):
    """Keeping stdout for the output needs both descriptors; with one closed `clarke run` starts and stops as before."""
    proc = subprocess.Popen(["sh", "-c", f"exec {sys.executable} -m cli.main run router {closed}"], cwd=ROOT,
                            env=clean_env(CLARKE_ZENOH_CONNECT=dead_endpoint()), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)
    assert proc.poll() is None, proc.communicate()[1][-2000:]
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err[-2000:]
    assert "Traceback" not in (err or "")


def test_goto_refuses_joints_that_do_not_sum_to_zero():
    proc = run("goto", "--joints", "0", "0.001", "0", "0", "0", "0", "--connect", dead_endpoint(), timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "clarke goto: error: --joints for segment 0" in proc.stderr and "sum to 0.001 m, not 0" in proc.stderr
    assert "--project" in proc.stderr


def test_goto_project_moves_the_joints_and_says_so():
    """With --project the goal goes out (here nobody answers: exit 1) after a line on stderr naming the sum."""
    proc = run("goto", "--joints", "0", "0.001", "0", "0", "0", "0", "--project", "--timeout", "0.3",
               "--connect", dead_endpoint(), timeout=60)
    assert "goto: --joints for segment 0 sum to 0.001 m, not 0: projected to" in proc.stderr, proc.stderr
    assert proc.returncode == 1 and json.loads(proc.stdout)["ok"] is False


# ------------------------------------------------------------------------------ simulate's segments
SIX = '[robot]\nname = "six"\n' + '[[segments]]\nn = 5\nlength_m = 0.05\ndistance_m = 0.01\n' * 6


def test_simulate_takes_the_robot_files_segments(tmp_path):
    """A six-segment robot file simulates six segments without any count; --segment-count 2 takes its first two."""
    robot = tmp_path / "six.toml"
    robot.write_text(SIX)
    proc = run("simulate", "--robot-file", str(robot), "--out", str(tmp_path / "all"), "--settle", "0.2")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "all" / "summary.json").read_text())
    assert summary["overall"]["segments"] == 6 and len(summary["segments"]) == 6
    assert "planned 6 segments" in proc.stdout
    proc = run("simulate", "--robot-file", str(robot), "--segment-count", "2", "--out", str(tmp_path / "two"),
               "--settle", "0.2")
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "two" / "summary.json").read_text())["overall"]["segments"] == 2
