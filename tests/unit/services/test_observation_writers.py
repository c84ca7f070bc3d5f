"""Each writer for observation against /dev/full: nothing raises, the status names the writer, the count
is exact, writing resumes when the target takes bytes again, and what was written before stays intact.

The "target becomes writable again" is a real file put under the writer's own descriptor with
``os.dup2`` (and /dev/full put there to make it fail), so the writers run their real code paths.
"""

from __future__ import annotations

import errno
import io
import logging
import os
import time

import can
import pytest

from common import keys, schema
from common.robot import paper_demo
from recordings.recording import read_recording, recover_recording
from robot_bridge.bus import CandumpLog
from robot_bridge.clarke_can.can_ids import Frame
from services import observation_writer as ow
from services.observation_writer import GuardedStreamHandler, WriteGuard
from services.recording_writer import McapRecorder
from services.stats import Stats

ROBOT = paper_demo()
KEY = keys.segment_key("demo", 0, "measured")


def _wait(predicate, timeout=5.0, what="the writer"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


class _Target:
    """Puts a file or /dev/full under a writer's descriptor ``fd`` (os.dup2)."""

    def __init__(self, fd: int):
        self.fd = fd

    def full(self) -> None:
        with open("/dev/full", "wb") as f:
            os.dup2(f.fileno(), self.fd)

    def file(self, path) -> None:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o644)
        os.dup2(fd, self.fd)
        os.close(fd)


# --------------------------------------------------------------------------- status
def test_a_degraded_writer_is_named_in_the_status_next_to_the_services_own():
    """log_degraded:<which> takes the place of "ok" and stands after any other status; restored removes it."""
    stats = Stats()
    stats.status = "ok"
    stats.degrade("bus_log", "ENOSPC")
    assert stats.snapshot()["status"] == "log_degraded:bus_log"
    assert stats.snapshot()["detail"]["log_degraded"] == {"bus_log": "ENOSPC"}
    stats.status = "holding:0-3"            # the bridge sets its status every sample
    stats.degrade("recording", "EIO")
    assert stats.snapshot()["status"] == "holding:0-3 log_degraded:bus_log log_degraded:recording"
    stats.restored("bus_log")
    stats.restored("recording")
    assert stats.snapshot()["status"] == "holding:0-3" and "log_degraded" not in stats.snapshot()["detail"]


def test_the_guard_backs_off_doubling_and_counts_exactly():
    """Failures degrade once, retries wait 0.25, 0.5, 1 ... 8 s, drops are counted in the stats, success restores."""
    now = [0.0]
    stats = Stats()
    guard = WriteGuard("bus_log", stats, clock=lambda: now[0])
    assert guard.due()
    waits = []
    for _ in range(7):
        guard.failed(OSError(errno.ENOSPC, "No space left on device"), lost=3)
        t0 = now[0]
        while not guard.due():
            guard.drop(1)
            now[0] += 0.125
        waits.append(now[0] - t0)
    assert waits == [0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 8.0]
    # 3 lost with each failure, and one drop per 0.125 s of each wait
    assert guard.dropped == stats.dropped["log_write_failed:bus_log"] == 7 * 3 + sum(int(w / 0.125) for w in waits)
    assert "log_degraded:bus_log" in stats.snapshot()["status"] and guard.reason == "ENOSPC"
    guard.succeeded()
    assert stats.snapshot()["status"] == "starting" and not guard.degraded


# --------------------------------------------------------------------------- bus log
def _frames(n: int, start: int = 0) -> list[Frame]:
    return [Frame(0x100 + (start + i) % 0x600, bytes([(start + i) % 256] * 8)) for i in range(n)]


def _logged(path) -> list[tuple[int, bytes, bool]]:
    return [(m.arbitration_id, bytes(m.data), m.is_rx) for m in can.CanutilsLogReader(str(path))]


def test_the_bus_log_on_dev_full_drops_with_an_exact_count_and_resumes(tmp_path):
    """Bus log: frames to a file, then /dev/full (each dropped, counted, status log_degraded:bus_log,
    no exception), then a file again after the back-off: the log holds exactly the frames written."""
    path = tmp_path / "bus.log"
    stats = Stats()
    stats.status = "ok"
    log = CandumpLog("vcan0")
    log.open(str(path), stats)
    target = _Target(log._fd)
    before = _frames(50)
    for i, frame in enumerate(before):
        log.write_frame(frame, 1000.0 + i * 1e-3, is_rx=i % 2 == 0)
    _wait(lambda: log.frames_written == 50)
    target.full()
    during = _frames(137, start=50)
    for i, frame in enumerate(during):      # from the send path and the receive path, as the bus does
        log.write_frame(frame, 1001.0 + i * 1e-3, is_rx=i % 3 == 0)
    _wait(lambda: log.guard.dropped == 137)
    assert stats.snapshot()["status"] == "log_degraded:bus_log"
    assert stats.dropped == {"log_write_failed:bus_log": 137}
    assert _logged(path) == [(f.arbitration_id, f.data, i % 2 == 0) for i, f in enumerate(before)]  # intact
    target.file(path)
    time.sleep(ow.BACKOFF_FIRST_S + 0.05)
    after = _frames(40, start=187)
    for i, frame in enumerate(after):
        log.write_frame(frame, 1002.0 + i * 1e-3, is_rx=True)
    _wait(lambda: log.frames_written == 90)
    assert stats.snapshot()["status"] == "ok" and not log.guard.degraded
    log.close()
    assert stats.dropped == {"log_write_failed:bus_log": 137}
    assert _logged(path) == ([(f.arbitration_id, f.data, i % 2 == 0) for i, f in enumerate(before)]
                             + [(f.arbitration_id, f.data, True) for f in after])


def test_the_bus_log_opened_on_dev_full_never_raises_into_the_bus():
    """A virtual bus logging to /dev/full sends and receives every frame; the log counts each one dropped."""
    from robot_bridge.bus import open_bus

    stats = Stats()
    tx, rx = open_bus("virtual", "obs-devfull"), open_bus("virtual", "obs-devfull")
    try:
        tx.log_to("/dev/full", stats)
        for frame in _frames(200):
            tx.send(frame)
        got = rx.recv_batch(1.0, limit=500)
        assert len(got) == 200
        assert tx.recv(0.0) is None
    finally:
        tx.close()
        rx.close()
    assert stats.dropped == {"log_write_failed:bus_log": 200}
    assert "log_degraded:bus_log" in stats.snapshot()["status"]


def test_a_bus_log_write_cut_short_leaves_only_complete_lines(tmp_path, monkeypatch):
    """ENOSPC in the middle of a line: the partial line is cut off, the complete ones count as written."""
    path = tmp_path / "bus.log"
    stats = Stats()
    log = CandumpLog("vcan0")
    budget = [1000]                       # bytes the "disk" takes before it is full

    def write(fd, data):
        if fd != log._fd:
            return os.write(fd, data)
        if budget[0] <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = os.write(fd, bytes(data[:budget[0]]))
        budget[0] -= n
        return n
    monkeypatch.setattr(ow, "_os_write", write)
    log.open(str(path), stats)
    frames = _frames(100)
    for i, frame in enumerate(frames):
        log.write_frame(frame, 5.0 + i * 1e-3, is_rx=False)
    _wait(lambda: log.guard.degraded)
    log.close()
    lines = path.read_bytes().split(b"\n")
    assert lines[-1] == b"" and all(line.endswith(b" T") for line in lines[:-1])   # no partial line
    kept = len(lines) - 1
    assert 0 < kept < 100 and log.frames_written == kept
    assert stats.dropped == {"log_write_failed:bus_log": 100 - kept}
    assert _logged(path) == [(f.arbitration_id, f.data, False) for f in frames[:kept]]


def test_the_bus_log_lines_are_python_cans_candump_lines(tmp_path):
    """Classic, extended and FD frames, sent and received, with a stamp that goes back: the same text as CanutilsLogWriter."""
    items = [(Frame(0x123, b"\x01\x02"), 10.5, True), (Frame(0x1ABCDE0, b"", is_extended_id=True), 10.25, False),
             (Frame(0x7FF, bytes(range(12)), is_fd=True), 11.0, True), (Frame(0x001, b"\xff" * 8), 11.000001, False)]
    ours = tmp_path / "ours.log"
    log = CandumpLog("vcan0")
    log.open(str(ours))
    for frame, stamp, rx in items:
        log.write_frame(frame, stamp, rx)
    log.close()
    theirs = io.StringIO()
    writer = can.CanutilsLogWriter(theirs, channel="vcan0")
    for frame, stamp, rx in items:
        writer.on_message_received(can.Message(timestamp=stamp, arbitration_id=frame.arbitration_id, data=frame.data,
                                               is_extended_id=frame.is_extended_id, is_fd=frame.is_fd,
                                               bitrate_switch=frame.is_fd, channel="vcan0", is_rx=rx))
    assert ours.read_text() == theirs.getvalue()


# --------------------------------------------------------------------------- recording
def _message(seq: int) -> bytes:
    return schema.encode("measured", seq, 1_000_000_000 + seq * 10_000_000, position=[1e-3, -2e-3], joints=[0.0] * 5)


def _write(rec: McapRecorder, seqs) -> None:
    for seq in seqs:
        rec.write(KEY, 1_000_000_000 + seq * 10_000_000, _message(seq), seq)


def _seqs(recording) -> list[int]:
    """The seqs of the recorded messages, from their stamps (see _message)."""
    return [(int(s) - 1_000_000_000) // 10_000_000 for s in recording.stream(0, "measured").stamp_ns]


def test_the_recording_on_dev_full_keeps_its_chunks_and_goes_on_when_space_returns(tmp_path):
    """Recording: chunks to a file, then /dev/full (status log_degraded:recording, no exception; the file
    recovers to the chunks before), then the file again: every message is in the finished recording."""
    path = tmp_path / "run.mcap"
    stats = Stats()
    guard = WriteGuard("recording", stats, unit="messages")
    rec = McapRecorder(path, ROBOT, {"loop": "closed"}, guard=guard)
    target = _Target(rec._file._fd)
    _write(rec, range(0, 120))
    rec.end_chunk()
    assert rec.messages_on_file == 120
    target.full()
    _write(rec, range(120, 300))
    rec.end_chunk()
    assert guard.degraded and stats.snapshot()["status"] == "starting log_degraded:recording"
    assert rec.messages_on_file == 120 and rec.backlog_bytes > 0
    copy = tmp_path / "copy.mcap"
    copy.write_bytes(path.read_bytes())
    recovered = recover_recording(copy, tmp_path / "copy-fixed.mcap")
    assert _seqs(read_recording(tmp_path / "copy-fixed.mcap")) == list(range(120)), recovered
    target.file(path)
    assert not rec.retry()                     # still in the back-off: nothing tried
    time.sleep(ow.BACKOFF_FIRST_S + 0.05)
    assert rec.retry() and not guard.degraded and rec.messages_on_file == 300
    _write(rec, range(300, 350))
    rec.close()
    done = read_recording(path)
    assert not done.truncated and _seqs(done) == list(range(350))
    assert rec.dropped == 0 and stats.dropped == {} and stats.snapshot()["status"] == "starting"


def test_a_full_backlog_drops_new_messages_with_an_exact_count_and_close_keeps_the_complete_chunks(tmp_path):
    """Past max_backlog_bytes the recorder drops (counted exactly); closed while full, the file keeps the
    chunks written before the fill, and recovers to exactly them."""
    path = tmp_path / "run.mcap"
    stats = Stats()
    guard = WriteGuard("recording", stats, unit="messages")
    rec = McapRecorder(path, ROBOT, guard=guard, max_backlog_bytes=4096)
    target = _Target(rec._file._fd)
    _write(rec, range(0, 80))
    rec.end_chunk()
    target.full()
    for start in range(80, 2080, 100):          # chunk after chunk into the refusing file
        _write(rec, range(start, start + 100))
        rec.end_chunk()
    assert rec.count + rec.dropped == 2080 and rec.dropped > 0
    assert stats.dropped == {"log_write_failed:recording": rec.dropped}
    target.file(path)          # the real file again, but it is closed while still in the back-off...
    target.full()              # ... and /dev/full takes its place before the close
    rec.close()
    assert rec.dropped == 2080 - 80 and stats.dropped == {"log_write_failed:recording": 2000}
    out = tmp_path / "fixed.mcap"
    recover_recording(path, out)
    assert _seqs(read_recording(out)) == list(range(80))


def test_a_recording_chunk_cut_short_is_removed_and_written_whole_later(tmp_path, monkeypatch):
    """ENOSPC in the middle of a chunk: the file is cut back to the chunk before (recoverable), and the
    whole chunk goes out on the next try."""
    path = tmp_path / "run.mcap"
    guard = WriteGuard("recording", Stats(), unit="messages", first_backoff_s=0.01, max_backoff_s=0.01)
    rec = McapRecorder(path, ROBOT, guard=guard)
    _write(rec, range(0, 50))
    rec.end_chunk()
    good = path.stat().st_size
    fail = [True]

    def write(fd, data):
        if fd == rec._file._fd and fail[0]:
            fail[0] = False
            os.write(fd, bytes(data[:len(data) // 2]))
            raise OSError(errno.ENOSPC, "No space left on device")
        return os.write(fd, data)
    monkeypatch.setattr(ow, "_os_write", write)
    _write(rec, range(50, 100))
    rec.end_chunk()
    assert guard.degraded and path.stat().st_size == good and rec.messages_on_file == 50
    time.sleep(0.02)
    assert rec.retry() and rec.messages_on_file == 100
    rec.close()
    assert _seqs(read_recording(path)) == list(range(100))


def test_a_recorder_opened_on_dev_full_starts_degraded_without_raising():
    """The header cannot be written: no exception; status log_degraded:recording; the messages wait."""
    stats = Stats()
    guard = WriteGuard("recording", stats, unit="messages")
    rec = McapRecorder("/dev/full", ROBOT, guard=guard)
    _write(rec, range(10))
    rec.end_chunk()
    rec.close()
    assert "log_degraded:recording" in stats.snapshot()["status"]
    assert rec.dropped == 10 and stats.dropped == {"log_write_failed:recording": 10}


def test_without_a_guard_the_offline_writer_still_raises(tmp_path):
    """The offline writers (simulate, export) keep failing loudly: a write error raises."""
    with pytest.raises(OSError):
        McapRecorder("/dev/full", ROBOT)


# --------------------------------------------------------------------------- service log
def _logger(handler) -> logging.Logger:
    logger = logging.getLogger(f"test.observation.{id(handler)}")
    logger.propagate = False
    logger.handlers[:] = [handler]
    logger.setLevel(logging.INFO)
    return logger


def test_the_service_log_on_dev_full_never_raises_nor_prints_and_resumes(tmp_path, capsys):
    """stderr on /dev/full: every line dropped and counted, log_degraded:service_log, no traceback; a file
    under the descriptor again: a line with the count, then the lines."""
    now = [0.0]
    stream = open("/dev/full", "w")
    handler = GuardedStreamHandler(stream, clock=lambda: now[0], register=False,
                                   retry_thread=False)
    stats = Stats()
    stats.status = "ok"
    handler.guard.add_stats(stats)
    logger = _logger(handler)
    for i in range(25):
        logger.warning("line %d", i)
        now[0] += 0.1
    assert capsys.readouterr().err == ""
    assert stats.snapshot()["status"] == "log_degraded:service_log"
    assert stats.dropped == {"log_write_failed:service_log": 25} and handler.guard.dropped == 25
    path = tmp_path / "service.log"
    _Target(stream.fileno()).file(path)
    now[0] += ow.BACKOFF_MAX_S
    for i in range(3):
        logger.warning("after %d", i)
    lines = path.read_text().splitlines()
    assert lines == ["service_log: 25 lines dropped after ENOSPC (stderr could not be written); writing again",
                     "after 0", "after 1", "after 2"]
    assert stats.snapshot()["status"] == "ok" and stats.dropped == {"log_write_failed:service_log": 25}
    stream.close()


class _FlakyStream:
    """A stream without a descriptor that raises OSError(ENOSPC) ``n`` times, then works."""

    def __init__(self, n: int):
        self.failures_left, self.text = n, []

    def write(self, text):
        if self.failures_left:
            self.failures_left -= 1
            raise OSError(errno.ENOSPC, "No space left on device")
        self.text.append(text)

    def flush(self):
        pass


def test_a_stream_that_fails_n_times_loses_exactly_n_lines():
    """Five failures then a working stream, one line per back-off: exactly five lines dropped, the rest written."""
    now = [0.0]
    stream = _FlakyStream(5)
    handler = GuardedStreamHandler(stream, clock=lambda: now[0], register=False,
                                   retry_thread=False)
    stats = Stats()
    handler.guard.add_stats(stats)
    logger = _logger(handler)
    for i in range(12):
        logger.info("line %d", i)
        now[0] += ow.BACKOFF_MAX_S      # every line comes after the back-off: each one is tried
    assert stats.dropped == {"log_write_failed:service_log": 5}
    written = "".join(stream.text).splitlines()
    assert written[0].startswith("service_log: 5 lines dropped after ENOSPC")
    assert written[1:] == [f"line {i}" for i in range(5, 12)]


def test_a_service_attached_later_sees_the_degraded_service_log(monkeypatch):
    """The service log exists before the Service: attach_stats reports its state to the Service's Stats."""
    monkeypatch.setattr(ow, "_process_guards", [])
    handler = GuardedStreamHandler(_FlakyStream(1), retry_thread=False)
    _logger(handler).warning("lost")
    stats = Stats()
    ow.attach_stats(stats)
    assert "log_degraded:service_log" in stats.snapshot()["status"]
    assert handler.guard.dropped == 1


def test_a_service_that_logs_nothing_more_gets_its_status_back_when_stderr_works_again(tmp_path):
    """The retry thread writes the count line at the back-off's retry: the status is restored without a new record."""
    stream = open("/dev/full", "w")
    handler = GuardedStreamHandler(stream, first_backoff_s=0.05, max_backoff_s=0.1, register=False)
    stats = Stats()
    handler.guard.add_stats(stats)
    _logger(handler).error("lost %d", 1)
    assert "log_degraded:service_log" in stats.snapshot()["status"]
    time.sleep(0.3)                                  # retries fail meanwhile: no line is counted for them
    path = tmp_path / "service.log"
    _Target(stream.fileno()).file(path)
    _wait(lambda: not handler.guard.degraded, 2.0, "the retry thread")
    assert stats.snapshot()["status"] == "starting" and stats.dropped == {"log_write_failed:service_log": 1}
    assert path.read_text() == "service_log: 1 lines dropped after ENOSPC (stderr could not be written); writing again\n"
    stream.close()


def test_a_process_started_with_stderr_closed_counts_its_lines_instead_of_raising():
    """sys.stderr is None when fd 2 was closed at start: a record is dropped and counted, nothing raises."""
    handler = GuardedStreamHandler(io.StringIO(), register=False, retry_thread=False)
    handler.stream = None
    stats = Stats()
    handler.guard.add_stats(stats)
    _logger(handler).warning("nowhere to go")
    assert stats.snapshot()["status"] == "starting log_degraded:service_log"
    assert stats.dropped == {"log_write_failed:service_log": 1} and handler.guard.reason == "closed"
