"""The MCAP writer of recordings (:class:`McapRecorder`), shared by the recorder service and ``offline``.

It lives in ``services`` so that the recorder service (:mod:`services.recorder`) needs nothing
from ``offline`` (which imports ``services``, never the other way round);
:mod:`offline.recording` re-exports everything here and adds reading and recovery. The
format, the metadata records and the crash-safety rules are described in
:mod:`offline.recording` and docs/protocol.md: header and metadata flushed before the first
message; chunks that close on log-time span (``CHUNK_SPAN_S``), size (``CHUNK_BYTES``) or
wall-clock age (:meth:`McapRecorder.end_chunk_older_than`), each flushed when it closes.
"""

from __future__ import annotations

import json
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from mcap.writer import Writer

from common.errors import ClarkeError, ValidationError
from common.robot import RobotConfig

__all__ = ["CHUNK_BYTES", "CHUNK_SPAN_S", "MESSAGE_ENCODING", "ROBOT_METADATA", "RUN_METADATA", "McapRecorder"]

MESSAGE_ENCODING = "msgpack"
ROBOT_METADATA = "clarke.robot"
RUN_METADATA = "clarke.run"
CHUNK_SPAN_S = 0.5          # a chunk closes once its messages' log times span this [s]
CHUNK_BYTES = 1 << 20       # ... or once it holds this many bytes, uncompressed

_MESSAGE_RECORD_BYTES = 31          # opcode 1, length 8, channel id 2, sequence 4, log time 8, publish time 8


def _mcap_version() -> str:
    try:
        return version("mcap")
    except PackageNotFoundError:
        return "(unknown version)"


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

    Channels are registered on first use per topic. :meth:`end_chunk_older_than` closes the
    open chunk by wall-clock age, for a caller that receives messages in real time. A
    publisher whose stamps jump back and forth makes chunks short (more overhead, nothing
    lost).
    """

    def __init__(self, path: str | Path, robot: RobotConfig, run_info: dict[str, str] | None = None, *,
                 chunk_span_s: float = CHUNK_SPAN_S, chunk_bytes: int = CHUNK_BYTES):
        if not chunk_span_s > 0:
            raise ValidationError(f"chunk_span_s must be > 0, got {chunk_span_s}")
        if not chunk_bytes >= 1024:
            raise ValidationError(f"chunk_bytes must be >= 1024, got {chunk_bytes}")
        if not hasattr(Writer, "flush"):
            raise ClarkeError(f"mcap {_mcap_version()} cannot close a chunk on demand (no Writer.flush): "
                              "install mcap >= 1.6")
        self._span_ns = int(round(chunk_span_s * 1e9))
        self._chunk_limit = int(chunk_bytes)
        self._file = open(path, "wb")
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
        self.count = 0
        self.chunks = 0

    def write(self, topic: str, stamp_ns: int, payload: bytes, seq: int = 0) -> None:
        """Append one message at its log time (ns)."""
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
        if self._chunk_messages:
            self.chunks += 1
            self._chunk_size = 0
        self._chunk_messages = 0
        self._writer.flush()

    def end_chunk_older_than(self, age_s: float) -> bool:
        """Close the open chunk if its first message was written ``age_s`` or more ago (monotonic clock)."""
        if self._chunk_messages and time.monotonic() - self._chunk_opened_s >= age_s:
            self.end_chunk()
            return True
        return False

    def close(self) -> None:
        """End the last chunk and write the summary and index."""
        if self._file.closed:
            return
        if self._chunk_messages:
            self.chunks += 1
        self._writer.finish()
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
