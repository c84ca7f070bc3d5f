"""Absurd robot files, options and recording metadata are refused at once (issue 26, finding 5).

Each case runs the real ``clarke`` command (``python -m cli.main``) as its own process, as a
user would, and must end within :data:`CASE_TIMEOUT_S` with exit 2 and exactly one stderr
line ``clarke <command>: error: ...`` naming the bad value or file, no traceback. A case still
running at the timeout is a hang (the process group is killed); exit 0 is a bad value accepted
silently. The limits are tabulated in docs/robot-file.md.

The table: robot files of every absurd kind (deep nesting, not UTF-8, UTF-16, huge joint and
segment counts, durations of years, a FIFO, ``/dev/zero``, a folder, a file over the size
limit) for every command that takes a robot file (``--robot-file`` or ``CLARKE_ROBOT_FILE``);
out-of-range options (seed, settle time, segment count, waits and timeouts, scene period, robot
id); ``clarke demo`` given CANopen by ``CLARKE_BUS_PROTOCOL`` or ``[services] bus_protocol``
(a robot whose drive table the CANopen check refuses: refused only if the demo honours the
setting); recordings whose ``clarke.robot`` metadata is absurd, for ``recover``, ``plot`` and
``export``.

Safety: every process runs under an address-space limit (:data:`MEMORY_LIMIT_BYTES`), so a
case that tries to allocate terabytes fails at once instead of taking the machine's memory.
Network: loopback only; every process connects to a loopback port where nothing listens.
All cases run at once on a thread pool; :func:`test_outcome_counts` prints the counts.
"""

from __future__ import annotations

import json
import os
import re
import resource
import socket
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from clarke_process import clarke_env, run_clarke

ROOT = Path(__file__).resolve().parents[2]
CASE_TIMEOUT_S = 10.0   # a refused input exits in 1-3 s (demo and plot import more); longer is a hang
WORKERS = 6
MEMORY_LIMIT_BYTES = 4 << 30   # RLIMIT_AS of every case: a TiB allocation fails at once
PAPER = (ROOT / "common/data/paper_demo.toml").read_text()
HEAD = PAPER.split("[[segments]]")[0]           # [robot], [framework], [plant]
SEGMENT = "n = 5\nlength_m = 0.07\ndistance_m = 0.01\n"


# ------------------------------------------------------------------------------ robot files

def framework(key: str, value: str) -> bytes:
    """The paper robot with ``framework.<key> = <value>``."""
    text, count = re.subn(rf"^{key} = .*$", f"{key} = {value}", PAPER, flags=re.M)
    assert count == 1, key
    return text.encode()


def segments(*tables: str) -> bytes:
    """The paper robot's head with these ``[[segments]]`` tables."""
    return (HEAD + "".join(f"[[segments]]\n{t}\n" for t in tables)).encode()


def inline_segments(count: int) -> bytes:
    """``count`` segments as one inline array (small per segment, to reach a count inside the size limit)."""
    return ("segments = [" + ", ".join(["{n = 3, length_m = 0.07}"] * count) + "]\n" + HEAD).encode()


def nested(depth: int) -> bytes:
    """A segment whose ``psi_rad`` is an array nested ``depth`` deep."""
    return segments(SEGMENT + "psi_rad = " + "[" * depth + "0" + "]" * depth)


def _fifo(folder: Path) -> str:
    path = folder / "robot.fifo"
    os.mkfifo(path)
    return str(path)


def _folder(folder: Path) -> str:
    path = folder / "robot.toml"
    path.mkdir()
    return str(path)


def _bytes(content: bytes):
    def make(folder: Path) -> str:
        path = folder / "robot.toml"
        path.write_bytes(content)
        return str(path)
    return make


#: Robot files: id -> (how to make it, words the error must name; "{robot}" is its path).
ROBOT_FILES = {
    "nesting-100000": (_bytes(nested(100_000)), ["{robot}", "nested"]),
    "latin-1": (_bytes(PAPER.replace("# The robot", "# Der Roboter f\u00fcr M\u00fcller").encode("latin-1")),
                ["{robot}", "UTF-8"]),
    "utf-16": (_bytes(PAPER.encode("utf-16")), ["{robot}", "UTF-8"]),
    "n-2^63": (_bytes(segments(f"n = {2**63}\nlength_m = 0.07\n")), ["segment 0", "n", str(2**63)]),
    "n-10^6": (_bytes(segments("n = 1000000\nlength_m = 0.07\n")), ["segment 0", "n", "1000000"]),
    "n-65": (_bytes(segments("n = 65\nlength_m = 0.07\n")), ["segment 0", "n", "65"]),
    "segments-65": (_bytes(segments(*[SEGMENT] * 65)), ["segments", "65"]),
    "segments-5000": (_bytes(inline_segments(5000)), ["segments", "5000"]),
    "t_user-1e9": (_bytes(framework("t_user_s", "1e9")), ["t_user_s", "1000000000"]),
    "t_user-3601": (_bytes(framework("t_user_s", "3601.0")), ["t_user_s", "3601"]),
    "size-2MiB": (_bytes(PAPER.encode() + b"#" * (2 << 20) + b"\n"), ["{robot}", "MiB"]),
    "fifo": (_fifo, ["{robot}", "FIFO", "regular file"]),
    "dev-zero": (lambda folder: "/dev/zero", ["/dev/zero", "regular file"]),
    "folder": (_folder, ["{robot}", "directory"]),
}
#: The robot-file cases that every command gets; simulate, demo and run bridge get all of them.
COMMON_FILES = ("nesting-100000", "utf-16", "n-2^63", "fifo", "dev-zero")

#: Commands that take a robot file, with their arguments before ``--robot-file``.
FILE_COMMANDS = {
    "simulate": ("simulate", "--out", "{tmp}/out"),
    "demo": ("demo", "--out", "{tmp}/out"),
    "run-bridge": ("run", "bridge"),
    "run-planner": ("run", "planner"),
    "dbc": ("dbc",),
    "status": ("status",),
    "health": ("health", "--service", "bridge"),
    "goto": ("goto", "--clarke", "0", "0.001", "0"),
    "reset-faults": ("reset-faults",),
}
FULL_COMMANDS = ("simulate", "demo", "run-bridge")


@dataclass(frozen=True)
class Case:
    """One absurd input: the command line, environment, an optional robot file or recording, the words the error names."""

    id: str
    argv: tuple[str, ...]
    names: tuple[str, ...]
    env: dict = field(default_factory=dict)
    robot: object = None          # folder -> path of the robot file; appended as --robot-file unless in env
    recording: object = None      # folder -> path of the recording; "{recording}" in argv


def _file_cases() -> list[Case]:
    out = []
    for command, argv in FILE_COMMANDS.items():
        for file_id in ROBOT_FILES if command in FULL_COMMANDS else COMMON_FILES:
            make, names = ROBOT_FILES[file_id]
            out.append(Case(f"{command}:{file_id}", (*argv, "--robot-file", "{robot}"), tuple(names), robot=make))
    for command in ("run-bridge", "demo", "simulate"):
        out.append(Case(f"{command}:env-fifo", FILE_COMMANDS[command], ("{robot}", "FIFO"),
                        env={"CLARKE_ROBOT_FILE": "{robot}"}, robot=_fifo))
    return out


SAMPLES = framework("sample_time_s", "0.0001").replace(b"t_user_s = 0.0", b"t_user_s = 3600.0")
OPTION_CASES = [
    Case("simulate:--seed=-1", ("simulate", "--out", "{tmp}/out", "--seed", "-1"), ("--seed", "-1")),
    Case("simulate:--seed=2^32", ("simulate", "--out", "{tmp}/out", "--seed", str(2**32)), ("--seed", str(2**32))),
    Case("simulate:--settle=nan", ("simulate", "--out", "{tmp}/out", "--settle", "nan"), ("--settle", "nan")),
    Case("simulate:--settle=inf", ("simulate", "--out", "{tmp}/out", "--settle", "inf"), ("--settle", "inf")),
    Case("simulate:--settle=-5", ("simulate", "--out", "{tmp}/out", "--settle", "-5"), ("--settle", "-5")),
    Case("simulate:--settle=1e9", ("simulate", "--out", "{tmp}/out", "--settle", "1e9"), ("--settle", "1000000000")),
    Case("simulate:--segment-count=100000", ("simulate", "--out", "{tmp}/out", "--segment-count", "100000"),
         ("--segment-count", "100000")),
    Case("simulate:samples-bound", ("simulate", "--out", "{tmp}/out", "--robot-file", "{robot}"),
         ("samples", "sample_time_s"), robot=_bytes(SAMPLES)),
    Case("demo:--seed=-1", ("demo", "--out", "{tmp}/out", "--seed", "-1"), ("--seed", "-1")),
    Case("demo:--seed=2^32", ("demo", "--out", "{tmp}/out", "--seed", str(2**32)), ("--seed", str(2**32))),
    Case("demo:--settle=nan", ("demo", "--out", "{tmp}/out", "--settle", "nan"), ("--settle", "nan")),
    Case("demo:--settle=inf", ("demo", "--out", "{tmp}/out", "--settle", "inf"), ("--settle", "inf")),
    Case("demo:--settle=-5", ("demo", "--out", "{tmp}/out", "--settle", "-5"), ("--settle", "-5")),
    Case("demo:--settle=1e9", ("demo", "--out", "{tmp}/out", "--settle", "1e9"), ("--settle", "1000000000")),
    Case("demo:samples-bound", ("demo", "--out", "{tmp}/out", "--robot-file", "{robot}"),
         ("samples", "sample_time_s"), robot=_bytes(SAMPLES)),
    Case("demo:--viewer-wait=nan", ("demo", "--out", "{tmp}/out", "--viewer", "--viewer-wait", "nan"),
         ("--viewer-wait", "nan")),
    Case("demo:--viewer-wait=1e9", ("demo", "--out", "{tmp}/out", "--viewer", "--viewer-wait", "1e9"),
         ("--viewer-wait", "1000000000")),
    Case("demo:--viewer-port=70000", ("demo", "--out", "{tmp}/out", "--viewer", "--viewer-port", "70000"),
         ("--viewer-port", "70000")),
    Case("status:--wait=nan", ("status", "--wait", "nan"), ("--wait", "nan")),
    Case("status:--wait=-1", ("status", "--wait", "-1"), ("--wait", "-1")),
    Case("status:--wait=1e9", ("status", "--wait", "1e9"), ("--wait", "1000000000")),
    Case("health:--wait=inf", ("health", "--service", "bridge", "--wait", "inf"), ("--wait", "inf")),
    Case("health:--wait=-1", ("health", "--service", "bridge", "--wait", "-1"), ("--wait", "-1")),
    Case("health:--pid=-1", ("health", "--pid", "-1"), ("--pid", "-1")),
    Case("goto:--timeout=nan", ("goto", "--clarke", "0", "0.001", "0", "--timeout", "nan"), ("--timeout", "nan")),
    Case("goto:--timeout=inf", ("goto", "--clarke", "0", "0.001", "0", "--timeout", "inf"), ("--timeout", "inf")),
    Case("goto:--timeout=-1", ("goto", "--clarke", "0", "0.001", "0", "--timeout", "-1"), ("--timeout", "-1")),
    Case("reset-faults:--timeout=nan", ("reset-faults", "--timeout", "nan"), ("--timeout", "nan")),
    Case("reset-faults:--timeout=1e9", ("reset-faults", "--timeout", "1e9"), ("--timeout", "1000000000")),
    Case("dbc:--robot-id=300", ("dbc", "--robot-id", "300"), ("--robot-id", "300")),
    Case("dbc:--robot-id=-5", ("dbc", "--robot-id", "-5"), ("--robot-id", "-5")),
    Case("export:--scene-period=nan", ("export", "{recording}", "--foxglove", "{tmp}/f.mcap", "--scene-period", "nan"),
         ("--scene-period", "nan"), recording="good"),
    Case("export:--scene-period=0", ("export", "{recording}", "--foxglove", "{tmp}/f.mcap", "--scene-period", "0"),
         ("--scene-period", "0"), recording="good"),
    Case("export:--scene-period=-1", ("export", "{recording}", "--foxglove", "{tmp}/f.mcap", "--scene-period", "-1"),
         ("--scene-period", "-1"), recording="good"),
]

# A robot the clarke protocol carries but the CANopen check refuses (node id 127 is the bridge's own).
NODE_127 = segments("n = 3\nlength_m = 0.07\ndistance_m = 0.01\n[segments.drives]\nnode_ids = [1, 2, 127]\n")
BUS_PROTOCOL_CASES = [
    Case("demo:env-bus_protocol", ("demo", "--out", "{tmp}/out", "--robot-file", "{robot}"), ("127",),
         env={"CLARKE_BUS_PROTOCOL": "canopen"}, robot=_bytes(NODE_127)),
    Case("demo:file-bus_protocol", ("demo", "--out", "{tmp}/out", "--robot-file", "{robot}"), ("127",),
         robot=_bytes(NODE_127 + b'\n[services]\nbus_protocol = "canopen"\n')),
    Case("run-bridge:env-bus_protocol", ("run", "bridge", "--robot-file", "{robot}"), ("127",),
         env={"CLARKE_BUS_PROTOCOL": "canopen"}, robot=_bytes(NODE_127)),
]


# ------------------------------------------------------------------------------ recordings

def _paper_description(**framework_values) -> dict:
    data = json.loads(json.dumps({"robot": {"name": "demo"}, "framework": {}, "plant": {},
                                  "segments": [{"n": 5, "length_m": 0.07, "distance_m": 0.01}] * 4}))
    data["framework"].update(framework_values)
    return data


#: clarke.robot descriptions (the JSON text): id -> (text, words the error names).
DESCRIPTIONS = {
    "segments-10^6": (json.dumps({**_paper_description(), "segments": [{"n": 5, "length_m": 0.07}] * 10**6}),
                      ["metadata"]),
    "segments-65": (json.dumps({**_paper_description(), "segments": [{"n": 5, "length_m": 0.07}] * 65}),
                    ["metadata", "segments", "65"]),
    "n-10^6": (json.dumps({**_paper_description(), "segments": [{"n": 10**6, "length_m": 0.07}]}),
               ["metadata", "segment 0", "1000000"]),
    "t_user-1e9": (json.dumps(_paper_description(t_user_s=1e9)), ["metadata", "t_user_s", "1000000000"]),
    "nesting-100000": ("[" * 100_000 + "]" * 100_000, ["metadata", "nested"]),
    "not-a-table": ("[1, 2, 3]", ["metadata", "description"]),
}


def _write_recording(path: Path, description: str | None) -> str:
    """A small MCAP recording: the robot metadata (``description`` JSON text), a run record and one goal message."""
    from mcap.writer import Writer

    from common import schema

    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="test_absurd_inputs")
        writer.add_metadata("clarke.robot", {"description": description or json.dumps(_paper_description())})
        writer.add_metadata("clarke.run", {"loop": "closed"})
        channel = writer.register_channel("clarke/demo/0/goal", "msgpack", 0)
        payload = schema.encode("goal", 0, 1_000_000_000, position=[0.001, 0.0], start_stamp=1_000_000_000,
                                duration=1.0)
        writer.add_message(channel, 1_000_000_000, payload, 1_000_000_000, 0)
        writer.finish()
    return str(path)


RECORDING_COMMANDS = {
    "recover": ("recover", "{recording}", "--out", "{tmp}/fixed.mcap"),
    "plot": ("plot", "{recording}", "--out", "{tmp}/plots"),
    "export": ("export", "{recording}", "--foxglove", "{tmp}/f.mcap"),
}
RECORDING_CASES = [Case(f"{command}:metadata-{desc}", argv, tuple(names), recording=desc)
                   for command, argv in RECORDING_COMMANDS.items() for desc, (_, names) in DESCRIPTIONS.items()]

CASES = [*_file_cases(), *OPTION_CASES, *BUS_PROTOCOL_CASES, *RECORDING_CASES]


# ------------------------------------------------------------------------------ running a case

def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))


def run_case(case: Case, tmp: Path, dead_port: int, timeout_s: float = CASE_TIMEOUT_S) -> dict:
    """Run one case in its own session (process group); returns returncode (None: still running), stderr, names."""
    folder = tmp / re.sub(r"[^A-Za-z0-9_.-]", "_", case.id)
    folder.mkdir()
    fill = {"tmp": str(folder)}
    if case.robot is not None:
        fill["robot"] = case.robot(folder)
    if case.recording is not None:
        description = None if case.recording == "good" else DESCRIPTIONS[case.recording][0]
        fill["recording"] = _write_recording(folder / "recording.mcap", description)
    argv = [a.format(**fill) for a in case.argv]
    env = clarke_env(dead_port, **{k: v.format(**fill) for k, v in case.env.items()})
    result = run_clarke(argv, env, timeout_s, preexec_fn=_limit_memory)
    return {**result, "names": [n.format(**fill) for n in case.names], "command": argv[0]}


def outcome(r: dict) -> str:
    """``refused`` (exit 2, one line naming every word), ``traceback``, ``hang`` (still running), ``accepted`` (exit 0), ``other``."""
    err = r["stderr"]
    if "Traceback" in err:
        return "traceback"
    if r["returncode"] is None:
        return "hang"
    if r["returncode"] == 0:
        return "accepted"
    lines = err.strip().splitlines()
    if (r["returncode"] == 2 and len(lines) == 1 and lines[0].startswith(f"clarke {r['command']}: error: ")
            and all(n in lines[0] for n in r["names"])):
        return "refused"
    return "other"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """Every case of the table, run at once on a thread pool."""
    tmp = tmp_path_factory.mktemp("absurd")
    dead_port = _free_port()
    with ThreadPoolExecutor(WORKERS) as pool:
        done = list(pool.map(lambda c: run_case(c, tmp, dead_port), CASES))
    return dict(zip((c.id for c in CASES), done))


@pytest.mark.parametrize("case", [pytest.param(c, id=c.id) for c in CASES])
def test_absurd_input_is_refused_at_once_with_one_line_naming_it(case, results):
    """Exit 2 within the timeout, one stderr line `clarke <cmd>: error: ...` naming the bad value or file, no traceback."""
    r = results[case.id]
    err = r["stderr"]
    assert r["returncode"] is not None, f"still running after {CASE_TIMEOUT_S} s (a hang)\n{err[-2000:]}"
    assert "Traceback" not in err, err[-3000:]
    assert r["returncode"] == 2, f"exit {r['returncode']} (0: the bad value was accepted)\n{err[-2000:]}"
    lines = err.strip().splitlines()
    assert len(lines) == 1, err[-3000:]
    assert lines[0].startswith(f"clarke {r['command']}: error: "), lines[0]
    for name in r["names"]:
        assert name in lines[0], f"{name!r} not named in: {lines[0]}"


def test_outcome_counts(results):
    """The table's outcome counts (printed for the issue's note): every case refused, none hangs, crashes or passes."""
    counts = Counter(outcome(r) for r in results.values())
    by_outcome = {k: sorted(i for i, r in results.items() if outcome(r) == k) for k in counts if k != "refused"}
    print(f"\nabsurd inputs: {len(results)} runs: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    for kind, ids in sorted(by_outcome.items()):
        print(f"  {kind}: {', '.join(ids)}")
    assert counts["refused"] == len(results), dict(counts)


def test_a_refusal_takes_a_process_start_not_a_wait(results):
    """Every refused case ended within the timeout; the slowest refusals took a process start-up (well under the timeout)."""
    slow = {k: round(r["seconds"], 1) for k, r in results.items() if r["returncode"] is not None
            and r["seconds"] > CASE_TIMEOUT_S * 0.9}
    assert not slow, slow
