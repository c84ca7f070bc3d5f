"""The MCAP writer of recordings (:class:`McapRecorder`), shared by the recorder service and ``recordings``.

It lives in ``services`` so that the recorder service (:mod:`services.recorder`) needs nothing
from ``recordings`` (which imports ``services``, never the other way round);
:mod:`recordings.recording` re-exports everything here and adds reading and recovery. The
format, the metadata records and the crash-safety rules are described in
:mod:`recordings.recording` and docs/protocol.md: header and metadata flushed before the first
message; chunks that close on log-time span (``CHUNK_SPAN_S``), size (``CHUNK_BYTES``) or
wall-clock age (:meth:`McapRecorder.end_chunk_older_than`), each flushed when it closes.

The bytes of the writer wait in memory (:class:`_ChunkFile`) until a chunk closes and then go
to the file in one ``os.write`` sequence. A recorder with a ``guard``
(:class:`services.observation_writer.WriteGuard`, the recorder service's ``recording``) never
raises on a write error: the file is cut back to the end of its last complete chunk (so it
stays readable and ``clarke recover`` rewrites it), the bytes wait for the next try after the
guard's back-off, and once :data:`MAX_BACKLOG_BYTES` wait, new messages are dropped and counted
until the file takes them again. When space returns, the waiting chunks go out in order and
the file is the same as if nothing had failed. Without a guard (the offline writers) an error
raises as it happens.
"""

from __future__ import annotations

import json
import os
import stat
import time
from collections import deque
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from mcap.writer import Writer

from common.errors import ClarkeError, ValidationError
from common.robot import RobotConfig
from .observation_writer import write_all

__all__ = ["CHUNK_BYTES", "CHUNK_SPAN_S", "MESSAGE_ENCODING", "ROBOT_METADATA", "RUN_METADATA", "McapRecorder"]

MESSAGE_ENCODING = "msgpack"
ROBOT_METADATA = "clarke.robot"
RUN_METADATA = "clarke.run"
CHUNK_SPAN_S = 0.5          # a chunk closes once its messages' log times span this [s]
CHUNK_BYTES = 1 << 20       # ... or once it holds this many bytes, uncompressed
MAX_BACKLOG_BYTES = 32 << 20    # closed chunks a guarded recorder keeps while the file refuses them [bytes]

_MESSAGE_RECORD_BYTES = 31          # opcode 1, length 8, channel id 2, sequence 4, log time 8, publish time 8


def _mcap_version() -> str:
    try:
        return version("mcap")
    except PackageNotFoundError:
        return "(unknown version)"


class _ChunkFile:
    """The file under the MCAP writer: written bytes wait in memory until :meth:`flush` (a chunk closed).

    ``committed`` bytes are on the file, always the end of a complete flush: with a ``guard``, a
    failed flush cuts the file back to ``committed`` and keeps the bytes for the next try (after
    the guard's back-off; ``force`` tries at once). Without a guard, a failure raises.
    """

    def __init__(self, path: str | Path, guard=None):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        self._regular = stat.S_ISREG(os.fstat(self._fd).st_mode)
        self.guard = guard
        self.committed = 0
        self._pending = bytearray()
        self.closed = False

    @property
    def pending_bytes(self) -> int:
        """Bytes written to this object and not yet to the file."""
        return len(self._pending)

    def write(self, data) -> int:
        """Keep ``data`` for the next flush."""
        self._pending += data
        return len(data)

    def tell(self) -> int:
        """The writer's position: what the file will hold once everything is flushed [bytes]."""
        return self.committed + len(self._pending)

    def flush(self, force: bool = False) -> bool:
        """Write what waits; False when it stays waiting (the guard's back-off, or a write error)."""
        if not self._pending or self.closed:
            return not self._pending
        if self.guard is not None and not force and not self.guard.due():
            return False
        try:
            os.lseek(self._fd, self.committed, os.SEEK_SET)
            write_all(self._fd, bytes(self._pending))
        except OSError as exc:
            if self.guard is None:
                raise
            self._cut_back()
            self.guard.failed(exc)
            return False
        self.committed += len(self._pending)
        self._pending.clear()
        if self.guard is not None:
            self.guard.succeeded()
        return True

    def _cut_back(self) -> None:
        """The file ends at ``committed`` again (a chunk written in part is removed; best effort)."""
        if self._regular:
            try:
                os.ftruncate(self._fd, self.committed)
            except OSError:
                pass

    def close(self) -> None:
        """Close the descriptor (what still waits is not written)."""
        if not self.closed:
            self.closed = True
            os.close(self._fd)


class McapRecorder:
    """Append wire messages to an MCAP file in chunks bounded in time and size, each flushed when it closes.

    Parameters
    ----------
    path : str or Path
        File to write (truncated if it exists).
    robot : RobotConfig
        Stored as the ``clarke.robot`` metadata record, written and flushed before any message.
    run_info : dict, optional
        Stored as the ``clarke.run`` metadata record (values become strings).
    chunk_span_s : float
        A chunk closes as soon as the log times of its messages span at least this [s].
    chunk_bytes : int
        A chunk closes as soon as its records reach this size, uncompressed [bytes].
    guard : services.observation_writer.WriteGuard, optional
        Write errors degrade this guard instead of raising (see the module's notes).
    max_backlog_bytes : int
        With a guard: while this many bytes of closed chunks wait for the file, new messages
        are dropped (counted in the guard and :attr:`dropped`) [bytes].

    Channels are registered on first use per topic. :meth:`end_chunk_older_than` closes the
    open chunk by wall-clock age, for a caller that receives messages in real time. A
    publisher whose stamps jump back and forth makes chunks short (more overhead, nothing
    lost).
    """

    def __init__(self, path: str | Path, robot: RobotConfig, run_info: dict[str, str] | None = None, *,
                 chunk_span_s: float = CHUNK_SPAN_S, chunk_bytes: int = CHUNK_BYTES, guard=None,
                 max_backlog_bytes: int = MAX_BACKLOG_BYTES):
        if not chunk_span_s > 0:
            raise ValidationError(f"chunk_span_s must be > 0, got {chunk_span_s}")
        if not chunk_bytes >= 1024:
            raise ValidationError(f"chunk_bytes must be >= 1024, got {chunk_bytes}")
        if not hasattr(Writer, "flush"):
            raise ClarkeError(f"mcap {_mcap_version()} cannot close a chunk on demand (no Writer.flush): "
                              "install mcap >= 1.6")
        self._span_ns = int(round(chunk_span_s * 1e9))
        self._chunk_limit = int(chunk_bytes)
        self._guard, self._max_backlog = guard, int(max_backlog_bytes)
        self._file = _ChunkFile(path, guard)
        # The writer's own size rule is only a backstop: chunks end in end_chunk(), which flushes the file.
        self._writer = Writer(self._file, chunk_size=2 * self._chunk_limit)
        self._writer.start(profile="", library="clarke-framework")
        self._channels: dict[str, int] = {}
        self._writer.add_metadata(ROBOT_METADATA, {"description": json.dumps(robot.to_dict())})
        if run_info:
            self._writer.add_metadata(RUN_METADATA, {k: str(v) for k, v in run_info.items()})
        self._file.flush()
        self._chunk_messages = 0
        self._chunk_size = 0                 # bytes in the open chunk, uncompressed (the writer's count)
        self._chunk_first_ns = self._chunk_last_ns = 0
        self._chunk_opened_s = 0.0           # time.monotonic() at the open chunk's first message
        self.count = 0           # messages taken into the file (on it, or waiting for it)
        self.chunks = 0
        self.dropped = 0         # messages lost to write errors (guarded only)
        self._chunk_ends: deque = deque()    # (writer position at a chunk's end, its messages), not yet on the file
        self._on_file = 0

    def write(self, topic: str, stamp_ns: int, payload: bytes, seq: int = 0) -> None:
        """Append one message at its log time (ns); with a guard and a full backlog it is dropped (counted)."""
        if self._guard is not None and self._file.pending_bytes >= self._max_backlog:
            self.dropped += 1
            self._guard.drop(1)
            return
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._writer.register_channel(topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=0)
            self._channels[topic] = channel
            self._chunk_size += 9 + 2 + 2 + 4 + len(topic.encode()) + 4 + len(MESSAGE_ENCODING) + 4
        stamp = int(stamp_ns)
        self._writer.add_message(channel_id=channel, log_time=stamp, publish_time=stamp,
                                 data=payload, sequence=int(seq) & 0xFFFFFFFF)
        self.count += 1
        if self._chunk_messages == 0:
            self._chunk_opened_s = time.monotonic()
            self._chunk_first_ns = self._chunk_last_ns = stamp
        else:
            self._chunk_first_ns = min(self._chunk_first_ns, stamp)
            self._chunk_last_ns = max(self._chunk_last_ns, stamp)
        self._chunk_messages += 1
        self._chunk_size += _MESSAGE_RECORD_BYTES + len(payload)
        if self._chunk_last_ns - self._chunk_first_ns >= self._span_ns or self._chunk_size >= self._chunk_limit:
            self.end_chunk()

    def end_chunk(self) -> None:
        """Close the open chunk (if it holds a message) and flush everything to the file."""
        n = self._chunk_messages
        if n:
            self.chunks += 1
            self._chunk_size = 0
        self._chunk_messages = 0
        self._writer.flush()
        if n:
            self._chunk_ends.append((self._file.tell(), n))
        self._settle()

    @property
    def messages_on_file(self) -> int:
        """Messages in complete chunks on the file (what a reader or ``clarke recover`` finds now)."""
        self._settle()
        return self._on_file

    @property
    def backlog_bytes(self) -> int:
        """Bytes of closed chunks waiting for the file (0 unless writes failed)."""
        return self._file.pending_bytes

    def _settle(self) -> None:
        ends, committed = self._chunk_ends, self._file.committed
        while ends and ends[0][0] <= committed:
            self._on_file += ends.popleft()[1]

    def retry(self) -> bool:
        """Write the closed chunks that wait, if the guard's back-off has passed; True when none wait."""
        done = self._file.flush()
        self._settle()
        return done

    def end_chunk_older_than(self, age_s: float) -> bool:
        """Close the open chunk if its first message was written ``age_s`` or more ago (monotonic clock)."""
        if self._chunk_messages and time.monotonic() - self._chunk_opened_s >= age_s:
            self.end_chunk()
            return True
        if self._file.pending_bytes:
            self.retry()
        return False

    def close(self) -> None:
        """End the last chunk and write the summary and index.

        With a guard, a file that refuses them keeps its complete chunks (readable, ``clarke
        recover`` completes it); the messages not on it are counted as dropped.
        """
        if self._file.closed:
            return
        n = self._chunk_messages
        if n:
            self.chunks += 1
        self._writer.finish()
        if n:
            self._chunk_ends.append((self._file.tell(), n))
        try:
            self._file.flush(force=True)
        finally:
            self._file.close()
        self._settle()
        if self._guard is not None and self._file.pending_bytes:
            lost = self.count - self._on_file
            self.dropped += lost
            self._guard.drop(lost)
            self._guard.report_at_close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
