"""Rate limit per kind of log line: the first, then at most one summary with a count per interval.

A line that input from outside can cause (a malformed frame, a vanished WebSocket client, an
EMCY from a drive) must not be able to flood the log: 20,000 frames on a Foxglove channel a
client never advertised were 20,002 ERROR lines (2.1 MB in 2.4 s), 10,000 EMCY frames 10,005
WARNING lines (issue 26, finding 4). :class:`RateLimit` is a ``logging.Filter`` on the one
handler of every ``clarke`` process (:func:`services.log_format.configure`), so it bounds every
logger that reaches it: the project's own, and the libraries' that log through Python logging
(canopen; foxglove-sdk, whose Rust ``log`` records come through pyo3-log, already formatted).
Zenoh's Rust logger writes to the file descriptor itself; its bound is ``RUST_LOG``
(default ``error``, :func:`services.session.open_session`; docs/services.md "Logging").

A *kind* is ``(logger name, level, message template[, log_kind])``: ``record.msg`` when the record has
arguments (``log.warning("EMCY from %s: %s", ...)``), otherwise the message with every number
(a digit and the hex digits after it) replaced by ``#`` (``"Received message for unknown channel: 77"`` and
``"... channel: 78"`` are one kind, so are two clients' addresses). Per kind:

- the first line is written, and a line after ``interval_s`` without suppressed ones;
- within ``interval_s`` of the last written line of the kind, lines are counted, not written;
- the next line of the kind after the interval carries the count,
  ``<message> (1234 more like this in the last 10.0 s)``; if none comes, a summary line
  ``suppressed 1234 like this in the last 10.0 s, the last: <message>`` is written when any
  later line passes the filter, at :func:`flush_due` (every service's stats loop calls it), or
  at exit (:func:`flush`).

So a kind writes at most one line per interval after its first, and every line is accounted
for: the written ones plus the counts of the summaries equal the lines logged. The kinds are
bounded (:data:`MAX_KINDS`): beyond them, each logger and level is one kind (``other``), so
messages that differ in text (an attacker's key names) cannot grow the table or the log.

Cost: a clock read, a dict lookup and a lock per record (a digit substitution for records
without arguments); measured in docs/services.md "Logging". A suppressed line is never
formatted, so a flood costs less than before.
"""

from __future__ import annotations

import atexit
import logging
import re
import threading
import time

DEFAULT_INTERVAL_S = 10.0
#: The interval's sane range [s]: below it the limit stops limiting, above it a summary is too late to act on.
INTERVAL_RANGE_S = (0.1, 3600.0)
#: Kinds kept apart; records of further kinds share one per logger and level.
MAX_KINDS = 256
#: Characters of a template kept in its key (the rest cannot tell kinds apart that a person would).
TEMPLATE_CHARS = 160
_VARIABLE = re.compile(r"[0-9][0-9A-Fa-f]*")   # a number, decimal or hex (from its first digit)
_OTHER = "\0other"
SUMMARY_ATTR = "log_limit_summary"   # set on summary records: the filter lets them through
#: A record's own refinement of its kind (``extra={"log_kind": node}``): lines of one template about
#: different things a person must tell apart (which node went silent) are limited each on its own.
#: The caller keeps it bounded (nodes, drives, segments); MAX_KINDS bounds it anyway.
KIND_ATTR = "log_kind"


def template(record: logging.LogRecord) -> str:
    """The message template of ``record``: ``msg`` with arguments, else the text with digit runs as ``#``."""
    msg = record.msg
    if record.args and isinstance(msg, str):
        return msg[:TEMPLATE_CHARS]
    return _VARIABLE.sub("#", str(msg)[:TEMPLATE_CHARS])


class _Kind:
    __slots__ = ("last_s", "suppressed", "total", "last", "other")

    def __init__(self, now: float, other: bool):
        self.last_s = now         # when a line of this kind was last written [s, the filter's clock]
        self.suppressed = 0       # lines since then, not written
        self.total = 0            # every line of the kind
        self.last: logging.LogRecord | None = None   # the newest suppressed one (its text ends the summary)
        self.other = other        # the shared kind of a logger and level beyond MAX_KINDS


class RateLimit(logging.Filter):
    """Per-kind rate limit of log records (module docstring); thread-safe.

    ``interval_s`` [s]: the least time between two written lines of one kind after its first.
    ``clock``: monotonic seconds (tests pass their own). Attach it with :meth:`attach` so that
    it can write summaries through its handler.
    """

    def __init__(self, interval_s: float = DEFAULT_INTERVAL_S, max_kinds: int = MAX_KINDS, clock=time.monotonic):
        super().__init__()
        self.interval_s = check_interval(interval_s)
        self.max_kinds = max_kinds
        self._clock = clock
        self._lock = threading.Lock()
        self._kinds: dict[tuple, _Kind] = {}
        self._next_due = float("inf")    # the earliest time a summary is due
        self._suppressed = 0              # every line not written, ever
        self._handler: logging.Handler | None = None

    def attach(self, handler: logging.Handler) -> "RateLimit":
        """Filter ``handler``'s records, and write the summaries through it."""
        self._handler = handler
        handler.addFilter(self)
        return self

    # ------------------------------------------------------------------ the filter
    def filter(self, record: logging.LogRecord) -> bool:
        """True: write ``record`` (with the count of its kind's suppressed lines appended, if any)."""
        if getattr(record, SUMMARY_ATTR, False):
            return True
        now = self._clock()
        key = (record.name, record.levelno, template(record), getattr(record, KIND_ATTR, None))
        with self._lock:
            kind = self._kinds.get(key)
            if kind is None:
                if len(self._kinds) >= self.max_kinds:
                    key = (record.name, record.levelno, _OTHER, None)
                    kind = self._kinds.get(key)
                if kind is None:
                    kind = self._kinds[key] = _Kind(now - self.interval_s, other=key[2] is _OTHER)
            kind.total += 1
            since = now - kind.last_s
            if since < self.interval_s:
                if kind.suppressed == 0:
                    self._next_due = min(self._next_due, kind.last_s + self.interval_s)
                kind.suppressed += 1
                self._suppressed += 1
                kind.last = record
                write, more = False, 0
            else:
                write, more = True, kind.suppressed
                kind.last_s, kind.suppressed, kind.last = now, 0, None
            due = self._take_due(now) if now >= self._next_due else []
        for summary in due:
            self._write(summary)
        if write and more:
            _append_count(record, more, since, kind.other)
        return write

    # ------------------------------------------------------------------ summaries
    def _take_due(self, now: float, everything: bool = False) -> list[logging.LogRecord]:
        """Summary records of the kinds whose interval is over (all with ``everything``); under the lock."""
        out = []
        next_due = float("inf")
        for kind in self._kinds.values():
            if not kind.suppressed:
                continue
            due_s = kind.last_s + self.interval_s
            if everything or now >= due_s:
                out.append(_summary(kind.last, kind.suppressed, now - kind.last_s, kind.other))
                kind.last_s, kind.suppressed, kind.last = now, 0, None
            else:
                next_due = min(next_due, due_s)
        self._next_due = next_due
        return out

    def _write(self, summary: logging.LogRecord) -> None:
        if self._handler is not None:
            self._handler.handle(summary)

    def flush_due(self) -> None:
        """Write the summaries that are due (a service's stats loop calls this)."""
        now = self._clock()
        with self._lock:
            due = self._take_due(now) if now >= self._next_due else []
        for summary in due:
            self._write(summary)

    def flush(self) -> None:
        """Write every pending summary now (at exit)."""
        with self._lock:
            due = self._take_due(self._clock(), everything=True)
        for summary in due:
            self._write(summary)

    # ------------------------------------------------------------------ counts
    @property
    def suppressed(self) -> int:
        """Lines not written since the start (each is in a summary's count, or pending in one)."""
        with self._lock:
            return self._suppressed

    def totals(self) -> dict[tuple[str, int, str], int]:
        """Every line logged per ``(logger, level, template)`` (``"other"`` for the shared ones; the kinds
        that a ``log_kind`` refines are summed)."""
        out: dict[tuple[str, int, str], int] = {}
        with self._lock:
            for k, kind in self._kinds.items():
                name = (k[0], k[1], "other" if k[2] is _OTHER else k[2])
                out[name] = out.get(name, 0) + kind.total
        return out


def _append_count(record: logging.LogRecord, more: int, seconds: float, other: bool) -> None:
    try:
        text = record.getMessage()
    except Exception:  # noqa: BLE001 -- a bad format: logging reports it when it formats the record
        return
    like = "of other kinds from this logger" if other else "like this"
    record.msg, record.args = f"{text} ({more} more {like} in the last {seconds:.1f} s)", None


def _summary(last: logging.LogRecord, count: int, seconds: float, other: bool) -> logging.LogRecord:
    try:
        text = last.getMessage()
    except Exception:  # noqa: BLE001
        text = str(last.msg)
    like = "of other kinds from this logger" if other else "like this"
    record = logging.makeLogRecord(last.__dict__)
    now = time.time()
    record.created, record.msecs = now, (now - int(now)) * 1000.0
    record.msg, record.args = f"suppressed {count} {like} in the last {seconds:.1f} s, the last: {text}", None
    record.exc_info = record.exc_text = record.stack_info = None
    setattr(record, SUMMARY_ATTR, True)
    return record


def check_interval(interval_s: float) -> float:
    """``interval_s`` [s] if within :data:`INTERVAL_RANGE_S`, else ValueError naming it."""
    lo, hi = INTERVAL_RANGE_S
    if not (isinstance(interval_s, (int, float)) and lo <= interval_s <= hi):
        raise ValueError(f"log_interval_s must be within [{lo}, {hi}] s, got {interval_s!r}")
    return float(interval_s)


# ---------------------------------------------------------------------- the process's one limiter
_active: RateLimit | None = None
_atexit_registered = False


def install(handler: logging.Handler, interval_s: float = DEFAULT_INTERVAL_S) -> RateLimit:
    """Rate-limit ``handler`` (the process's log handler); pending summaries are written at exit."""
    global _active, _atexit_registered
    _active = RateLimit(interval_s).attach(handler)
    if not _atexit_registered:
        atexit.register(flush)   # after logging's own atexit hook is registered: runs before it
        _atexit_registered = True
    return _active


def active() -> RateLimit | None:
    """The limiter :func:`install` put on the process's handler, if any."""
    return _active


def set_interval(interval_s: float) -> None:
    """The interval of the process's limiter [s] (``log_interval_s``)."""
    if _active is not None:
        _active.interval_s = check_interval(interval_s)


def flush_due() -> int:
    """Write the process's due summaries; the count of lines suppressed since the start."""
    limiter = _active
    if limiter is None:
        return 0
    limiter.flush_due()
    return limiter.suppressed


def flush() -> None:
    """Write every pending summary of the process's limiter."""
    if _active is not None:
        _active.flush()
