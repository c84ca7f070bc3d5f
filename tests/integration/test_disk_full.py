"""A full disk never stops the robot: real router, recorder, bridge, controller, trajectory and planner processes.

Issue 26, finding 1. Two runs of the four-segment motion over Zenoh:

- the bridge's bus log and the recording on /dev/full (every write fails with ENOSPC);
- everything the services write (bus log, recording, their own stderr logs) on a small
  tmpfs that the test fills during the motion, keeps full for ``FULL_S``, then frees (root:
  the test mounts the tmpfs; without root it skips, unless CLARKE_REQUIRE_NETNS=1 as in CI).

In both, the motion reaches its goals, no node is judged silent, every process keeps running,
and the stats and ``clarke status --json`` name the degraded writers (``log_degraded:bus_log``,
``log_degraded:recording``). On the tmpfs, the recording as it was while the disk was full is
recovered by ``clarke recover`` (every message the recorder had more than ``LOSS_BOUND_S``
before the fill), and once space returns the writers write again and the finished recording
holds the messages after the fill too.
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader

from common import keys
from common.robot import paper_demo
from recordings.recording import read_recording

from zenoh_harness import ROOT, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timing]
ROBOT = paper_demo()
SERVICES = ("recorder", "bridge", "controller", "trajectory", "planner")
GOTO = ("goto", "--clarke", "0", "0.01", "0.004", "--bend", "1", "1.2", "2.0", "--arc", "2", "10.0", "-1.0",
        "--joints", "3", "0.002", "0.001", "-0.001", "-0.002", "0.0")
TMPFS_SIZE = "16m"
FILL_AFTER_S = 2.0      # into the motion (of about 4 s)
FULL_S = 3.0            # how long the disk stays full
SETTLE_S = 0.7         # after the motion's end, the measurements averaged for the goal check
LOSS_BOUND_S = 1.0      # the recording as left at the fill holds every message the recorder had this long before it


def k(segment, kind):
    return keys.segment_key("demo", segment, kind)


def _stats_key(service: str) -> str:
    return f"clarke/demo/stats/{service}/"


def _status(bus, service: str) -> str:
    stats = bus.stats("demo", service)
    return stats["status"] if stats else ""


def _start_logging_to_dev_full(net, service: str) -> None:
    """``clarke run <service>`` with its stdout and stderr on /dev/full (every log line fails with ENOSPC)."""
    with open("/dev/full", "w") as full:
        proc = subprocess.Popen([sys.executable, "-m", "cli.main", "run", service], cwd=ROOT, env=net.env(),
                                stdout=full, stderr=subprocess.STDOUT)
    note = net.tmp / f"{service}-on-dev-full.log"
    note.write_text(f"{service} logged to /dev/full\n")
    net.procs.append((service, proc, note))


def _start_and_move(net, bus, logs_on_dev_full=(), **paths):
    """Start the services (``paths``: recorder_path, bus_log; ``logs_on_dev_full``: services whose stderr is
    /dev/full), wait for them, send the goals; (reply, goals, t_sent)."""
    bus.subscribe("clarke/demo/**")
    net.start("recorder", recorder_path=str(paths["recorder_path"]))
    net.start("bridge", bus_log=str(paths["bus_log"]))
    for service in ("controller", "trajectory", "planner"):
        if service in logs_on_dev_full:
            _start_logging_to_dev_full(net, service)
        else:
            net.start(service)
    for service in SERVICES:
        wait_for(lambda: bus.stats("demo", service), 30, f"stats of {service}")
    wait_for(lambda: all(bus.get(k(s, "command")) for s in range(4)), 15, "commands holding the start")
    proc = net.run_cli(*GOTO)
    t_sent = time.monotonic()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    reply = json.loads(proc.stdout)
    goals = {s: bus.get(k(s, "goal"))[-1] for s in range(4)}
    return reply, goals, t_sent


def _goal_errors(bus, goals, since_ns: int) -> list[float] | None:
    """Per segment, the largest joint error [m] of the mean measurement stamped after ``since_ns`` and
    SETTLE_S after the motion's end; None while a segment has fewer than 5 such measurements."""
    errors = []
    for s in range(4):
        layout = ROBOT.segments[s].layout
        goal_j = layout.joints_from_clarke(np.array(goals[s]["position"]))
        settled_ns = max(since_ns, goals[s]["start_stamp"] + int((goals[s]["duration"] + SETTLE_S) * 1e9))
        measured = np.array([m["joints"] for m in bus.get(k(s, "measured")) if m["stamp"] >= settled_ns])
        if len(measured) < 5:
            return None
        errors.append(float(np.abs(measured.mean(axis=0) - goal_j).max()))
    return errors


def _assert_goals_reached(bus, goals, timeout_s: float = 10.0) -> list[float]:
    """Every segment's measurements of the last 0.5 s, averaged, at its goal within 0.1 mm in every joint
    (waiting up to ``timeout_s`` after the motion's end and SETTLE_S: a loaded machine lags); the errors [m]."""
    deadline = time.monotonic() + timeout_s
    while True:
        errors = _goal_errors(bus, goals, time.time_ns() - int(0.5e9))
        if errors is not None and max(errors) < 1e-4:
            return errors
        if time.monotonic() > deadline:
            state = {name: (_status(bus, name), (bus.stats("demo", name) or {}).get("events"))
                     for name in ("bridge", "controller", "trajectory")}
            raise AssertionError(f"goals not reached {timeout_s} s after the motion: joint errors {errors} m; {state}")
        time.sleep(0.2)


def _bridge_stats(bus) -> list[dict]:
    with bus.lock:
        return [m for key, v in bus.messages.items() if key.startswith(_stats_key("bridge")) for _, m in v]


def _assert_no_node_silent(bus) -> None:
    """No bridge stats message ever named a silent node or counted node_silent."""
    stats = _bridge_stats(bus)
    assert stats
    silent = [(m["seq"], m["stamp"], m["detail"].get("silent_nodes")) for m in stats if m["detail"].get("silent_nodes")]
    assert not silent, f"silent nodes in bridge stats (seq, stamp, nodes): {silent[:3]}"
    assert stats[-1]["events"].get("node_silent", 0) == 0, stats[-1]["events"]


def _assert_all_running(net) -> None:
    for name, proc, log in net.procs:
        assert proc.poll() is None, f"{name} exited {proc.returncode}: {log.read_text()[-2000:]}"


def _status_json(net) -> dict[str, str]:
    """``clarke status --json``: each service's status."""
    proc = net.run_cli("status", "--json", "--wait", "1.0")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads(proc.stdout)
    return {e["service"]: e["status"] for e in report["services"]}


def test_bus_log_recording_and_a_service_log_on_dev_full_degrade_and_the_robot_reaches_its_goals(net, bus):
    """bus_log, recorder_path and the controller's stderr on /dev/full: goals reached, no node silent, each
    writer named degraded in its service's status, the counts growing."""
    reply, goals, t_sent = _start_and_move(net, bus, logs_on_dev_full=("controller",), recorder_path="/dev/full",
                                           bus_log="/dev/full")
    time.sleep(max(0.0, t_sent + reply["duration"] + SETTLE_S + 1.0 - time.monotonic()))
    errors = _assert_goals_reached(bus, goals)
    _assert_no_node_silent(bus)
    _assert_all_running(net)
    statuses = _status_json(net)
    assert "log_degraded:bus_log" in statuses["bridge"].split(), statuses
    assert "log_degraded:recording" in statuses["recorder"].split(), statuses
    assert statuses["controller"] == "log_degraded:service_log", statuses     # and no measured_timeout
    controller = bus.stats("demo", "controller")
    assert controller["dropped"]["log_write_failed:service_log"] >= 1, controller["dropped"]
    first = bus.stats("demo", "bridge")["dropped"]["log_write_failed:bus_log"]
    time.sleep(0.6)
    assert bus.stats("demo", "bridge")["dropped"]["log_write_failed:bus_log"] > first   # still counting, still up
    recorder = bus.stats("demo", "recorder")
    assert recorder["detail"]["messages_on_file"] == 0 and recorder["detail"]["backlog_bytes"] > 0
    print(f"\n/dev/full: goals reached (max joint error {max(errors) * 1e6:.1f} um), no node silent, "
          f"bridge {statuses['bridge']!r} dropped {first} frames, recorder {statuses['recorder']!r}, "
          f"{recorder['detail']['messages_received']} messages waiting, controller {statuses['controller']!r} "
          f"dropped {controller['dropped']['log_write_failed:service_log']} lines")


# --------------------------------------------------------------------------- the small disk
class _Filler:
    """Keeps a filesystem full: a file written until ENOSPC, topped up every 20 ms, until :meth:`free`."""

    def __init__(self, folder):
        self.path = folder / "filler"
        self.full = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="filler", daemon=True)

    def start(self) -> None:
        self._thread.start()
        assert self.full.wait(10.0), "the tmpfs did not fill"

    def _run(self) -> None:
        big, page = b"\0" * (1 << 20), b"\0" * 4096
        with open(self.path, "wb", buffering=0) as f:
            while not self._stop.is_set():
                try:
                    f.write(big if not self.full.is_set() else page)
                except OSError as exc:
                    if exc.errno != errno.ENOSPC:
                        raise
                    try:
                        while True:
                            f.write(page)
                    except OSError:
                        self.full.set()
                        self._stop.wait(0.02)

    def free(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.path.unlink()


def _require_root_mount(problem: str):
    if os.environ.get("CLARKE_REQUIRE_NETNS") == "1":
        pytest.fail(f"CLARKE_REQUIRE_NETNS=1 but this test {problem}", pytrace=False)
    pytest.skip(problem)


@pytest.fixture
def small_disk(tmp_path):
    """A tmpfs of TMPFS_SIZE mounted on a folder of the test (root); unmounted after the processes stopped."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        _require_root_mount("needs root to mount a tmpfs")
    folder = tmp_path / "disk"
    folder.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={TMPFS_SIZE}", "tmpfs", str(folder)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        _require_root_mount(f"cannot mount a tmpfs: {done.stderr.strip()}")
    try:
        yield folder
    finally:
        if subprocess.run(["umount", str(folder)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def _seen(bus, after_ns: int, before_ns: int) -> set[tuple[str, int, int]]:
    """(key, seq, stamp) of every message the test's subscriber got between ``after_ns`` and ``before_ns``."""
    with bus.lock:
        return {(key, m["seq"], m["stamp"]) for key, v in bus.messages.items() for t, m in v
                if after_ns <= t < before_ns and isinstance(m, dict) and "seq" in m and "stamp" in m}


def _first_seen_ns(bus, prefix: str) -> int:
    with bus.lock:
        return min(t for key, v in bus.messages.items() if key.startswith(prefix) for t, _ in v)


def _recorded(path) -> set[tuple[str, int, int]]:
    with open(path, "rb") as f:
        out = set()
        for _, channel, message in make_reader(f).iter_messages():
            msg = msgpack.unpackb(message.data, raw=False)
            out.add((channel.topic, msg["seq"], msg["stamp"]))
        return out


def test_a_disk_that_fills_mid_run_degrades_the_writers_and_the_robot_reaches_its_goals(small_disk, net, bus, tmp_path):
    """Bus log, recording and service logs on a tmpfs filled during the motion: goals reached, no node silent,
    the writers named degraded while full and writing again after; the recording up to the fill recovers."""
    net.tmp = small_disk                      # the services' stderr logs on the small disk too (as clarke demo does)
    rec_path, bus_log = small_disk / "recording.mcap", small_disk / "bus.log"
    reply, goals, t_sent = _start_and_move(net, bus, recorder_path=rec_path, bus_log=bus_log)
    time.sleep(FILL_AFTER_S)
    recorder_before = bus.stats("demo", "recorder")["detail"]
    filler = _Filler(small_disk)
    fill_ns = time.time_ns()
    filler.start()
    try:
        wait_for(lambda: "log_degraded:bus_log" in _status(bus, "bridge")
                 and "log_degraded:recording" in _status(bus, "recorder"), 5.0, "both writers degraded")
        statuses_full = _status_json(net)
        time.sleep(max(0.0, fill_ns * 1e-9 + FULL_S - time.time()))
        recorder_full = bus.stats("demo", "recorder")["detail"]
        bridge_full = bus.stats("demo", "bridge")
        at_fill = tmp_path / "recording-while-full.mcap"      # what the disk holds now (a crash would leave this)
        shutil.copyfile(rec_path, at_fill)
    finally:
        filler.free()
    freed_ns = time.time_ns()
    wait_for(lambda: "log_degraded" not in _status(bus, "bridge") and "log_degraded" not in _status(bus, "recorder"),
             15.0, "the writers writing again")
    restored_s = (time.time_ns() - freed_ns) * 1e-9
    time.sleep(max(0.0, t_sent + reply["duration"] + SETTLE_S + 1.0 - time.monotonic()))

    errors = _assert_goals_reached(bus, goals)
    print(f"\nfill at stamp {fill_ns}, freed at {freed_ns}")
    _assert_no_node_silent(bus)
    _assert_all_running(net)
    assert "log_degraded:bus_log" in statuses_full["bridge"].split(), statuses_full
    assert "log_degraded:recording" in statuses_full["recorder"].split(), statuses_full
    assert not any(s.startswith("measured_timeout") for s in statuses_full["controller"].split()), statuses_full
    assert bridge_full["dropped"].get("log_write_failed:bus_log", 0) > 0, bridge_full["dropped"]

    # The recording as the full disk held it: clarke recover gives every message the recorder had well before the fill.
    fixed = tmp_path / "recording-while-full-fixed.mcap"
    done = subprocess.run([sys.executable, "-m", "cli.main", "recover", str(at_fill), "--out", str(fixed)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    recovered = _recorded(fixed)
    recording_ns = _first_seen_ns(bus, _stats_key("recorder")) + int(0.5e9)   # the recorder subscribed by then
    old = _seen(bus, recording_ns, fill_ns - int(LOSS_BOUND_S * 1e9))
    missing = old - recovered
    assert len(old) > 500 and not missing, \
        f"{len(missing)} of {len(old)} messages older than {LOSS_BOUND_S} s missing: {sorted(missing)[:3]}"
    assert recorder_full["messages_on_file"] <= len(recovered) and recorder_full["backlog_bytes"] > 0
    seen_at_fill = _seen(bus, recording_ns, fill_ns)
    fraction = len(seen_at_fill & recovered) / len(seen_at_fill)

    # Space returned: the recorder wrote its backlog and goes on; finished at SIGTERM, the file is complete.
    recorder = next(proc for name, proc, _ in net.procs if name == "recorder")
    last = bus.stats("demo", "recorder")["detail"]
    stop_ns = time.time_ns()
    assert net.stop(recorder, signal.SIGTERM) < 5.0
    final = read_recording(rec_path)
    assert not final.truncated, final.problem
    total = _recorded(rec_path)
    assert len(total) >= last["messages_written"] and bus.stats("demo", "recorder")["dropped"] == {}
    after = [m for m in total if m[2] > freed_ns]
    assert after, "nothing recorded after the disk had space again"
    lost = _seen(bus, recording_ns, stop_ns - int(LOSS_BOUND_S * 1e9)) - total
    assert not lost, f"{len(lost)} messages missing from the finished recording: {sorted(lost)[:3]}"
    service_logs = {p.name: p.stat().st_size for p in small_disk.glob("*.log")}
    dropped_lines = re.findall(r"service_log: (\d+) lines dropped", "".join(
        p.read_text(errors="replace") for p in small_disk.glob("*.log")))
    print(f"\ntmpfs {TMPFS_SIZE} filled {FILL_AFTER_S} s into the {reply['duration']:.2f} s motion, full {FULL_S} s: "
          f"goals reached (max joint error {max(errors) * 1e6:.1f} um), no node silent; while full: {statuses_full}; "
          f"bus log dropped {bridge_full['dropped'].get('log_write_failed:bus_log')} frames; writers restored "
          f"{restored_s:.2f} s after the space returned; recording while full: {len(recovered)} messages recovered; "
          f"the recorder had received {recorder_before['messages_received']} at its last stats before the fill; of the "
          f"{len(seen_at_fill)} messages the test saw between the recorder's start and the fill, {fraction:.3f} "
          f"recovered (all {len(old)} older than {LOSS_BOUND_S} s); finished recording "
          f"{len(total)} messages ({len(after)} after the space returned); service logs {service_logs}, "
          f"lines dropped as they report: {dropped_lines}")
