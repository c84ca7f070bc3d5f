"""Recorder service: every ``clarke/<robot>/**`` message into an MCAP file (docs/protocol.md).

Topics are the keys, data the payloads as received, log time the message's ``stamp`` when it
has a valid one (else the receive time). The robot description is the file's first metadata
record, so ``clarke plot`` can draw it. Samples wait in a ring buffer drained every 20 ms on
the main thread.

Crash safety: the header and the metadata are on disk before the first message, and the
messages go into chunks that close after at most ``CHUNK_AGE_S`` of wall-clock time, 0.5 s
of log time or 1 MiB (:class:`services.recording_writer.McapRecorder`), each flushed to the file
when it closes. A recorder killed at any moment (kill -9) leaves a file whose every message
received more than about ``CHUNK_AGE_S`` + 20 ms before the kill is intact: ``clarke plot``
reads it as it is, ``clarke recover`` rewrites it as a complete file. The flush is not an
fsync: a power loss can still lose what the operating system had not yet written. On
SIGINT/SIGTERM the file is finished with its summary and indexes.

A full disk (or EIO, EROFS, a closed descriptor) does not end the recorder: the writer
``recording`` degrades (status ``log_degraded:recording``), the file stays cut at its last
complete chunk, the closed chunks wait in memory (up to ``MAX_BACKLOG_BYTES``, then messages
are dropped, counted as ``log_write_failed:recording``) and go out when space returns
(:mod:`services.observation_writer`). Stats detail: ``messages_received`` (taken from Zenoh),
``messages_written`` (taken into the file), ``messages_on_file`` (in complete chunks on the
file now), ``backlog_bytes``, ``chunks_written``.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import msgpack
import zenoh

from common import keys
from common.config import Settings
from common.errors import ClarkeError
from common.robot import RobotConfig
from .observation_writer import WriteGuard
from .recording_writer import McapRecorder
from .runtime import Service

DRAIN_PERIOD_S = 0.02
CHUNK_AGE_S = 0.5       # the open chunk closes once its first message is this old (wall clock)


def _stamp(payload: bytes) -> int | None:
    try:
        msg = msgpack.unpackb(payload, raw=False)
    except Exception:  # recorded as received; the stamp just falls back to the receive time
        return None
    stamp = msg.get("stamp") if isinstance(msg, dict) else None
    return stamp if isinstance(stamp, int) and not isinstance(stamp, bool) and stamp >= 0 else None


def _open_recorder(path: Path, robot: RobotConfig, guard: WriteGuard) -> McapRecorder:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return McapRecorder(path, robot, {"source": "clarke run recorder", "loop": "closed"}, guard=guard)
    except OSError as exc:
        raise ClarkeError(f"recorder_path {str(path)!r} cannot be written: {exc.strerror or exc}") from None


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the recorder: every message of the robot into the MCAP file, chunk by chunk."""
    path = Path(settings.recorder_path)
    guard = WriteGuard("recording", logger=logging.getLogger("clarke.recorder"), unit="messages")
    with _open_recorder(path, robot, guard) as rec, Service("recorder", robot, settings, []) as svc:
        guard.add_stats(svc.stats)
        guard.logger = svc.log
        received = 0
        pattern = keys.robot_pattern(robot.name)
        sub = svc.subscribe_raw(pattern, zenoh.handlers.RingChannel(65536))
        svc.declare_alive()
        svc.log.info("recording %s to %s", pattern, path)

        def drain():
            """Write every waiting sample; close the chunk when it is old enough (or retry the backlog)."""
            nonlocal received
            while (sample := sub.try_recv()) is not None:
                payload = sample.payload.to_bytes()
                stamp = _stamp(payload)
                received += 1
                rec.write(str(sample.key_expr), stamp if stamp is not None else time.time_ns(), payload)
            rec.end_chunk_older_than(CHUNK_AGE_S)
            svc.stats.detail.update(messages_received=received, messages_written=rec.count, chunks_written=rec.chunks,
                                    messages_on_file=rec.messages_on_file, backlog_bytes=rec.backlog_bytes)
        while not svc.stop.wait(DRAIN_PERIOD_S):
            drain()
        drain()
        svc.log.info("recorder: %d messages in %d chunks written to %s", rec.count, rec.chunks, path)
    if rec.dropped:
        logging.getLogger("clarke.recorder").warning(
            "recorder: %d of %d messages dropped (write errors); %s holds %d in complete chunks: clarke recover "
            "completes it", rec.dropped, received, path, rec.messages_on_file)
    return 0
