"""Writers for observation that never stop or delay control: the state of a failing writer, the stderr handler.

The rule (docs/services.md, "Observation never stops control"): no write for observation (the
bridge's bus log, the recorder's MCAP file, a service's log on stderr) may stop or delay control.
On a write error (ENOSPC, EIO, EROFS, EBADF, a closed file) the writer

- drops what it could not write, with an exact count (``dropped``: ``log_write_failed:<which>``);
- puts ``log_degraded:<which>`` into its service's status (:meth:`services.stats.Stats.degrade`),
  next to the status the service set, until a write succeeds again;
- logs it once when it starts failing and once, with the count, when it writes again (or at close);
- retries after a back-off that doubles from :data:`BACKOFF_FIRST_S` to :data:`BACKOFF_MAX_S`
  [s]; in between it drops without trying (no system call, no wait);
- keeps what it wrote recoverable: the bus log ends at a complete line, the recording at a
  complete chunk (the writers truncate a partly written tail back).

:class:`WriteGuard` is that state for one writer (``which`` names it: ``bus_log``, ``recording``,
``service_log``); the writers are :class:`robot_bridge.bus.CandumpLog`,
:class:`services.recording_writer.McapRecorder` and :class:`GuardedStreamHandler` here (the
stderr handler of :func:`services.log_format.configure`). The service log exists before any
:class:`~services.runtime.Service`: a Service hands its Stats over with :func:`attach_stats`.
"""

from __future__ import annotations

import errno
import logging
import os
import sys
import threading
import time
import weakref

__all__ = ["BACKOFF_FIRST_S", "BACKOFF_MAX_S", "WRITE_ERRORS", "GuardedStreamHandler", "WriteGuard",
           "attach_stats", "reason_of", "write_all"]

BACKOFF_FIRST_S = 0.25      # the first retry after a write error [s]
BACKOFF_MAX_S = 8.0         # the back-off doubles up to this [s]
#: What a write for observation may raise: OSError (ENOSPC, EIO, EROFS, EBADF, EPIPE, ...) and
#: ValueError ("I/O operation on closed file").
WRITE_ERRORS = (OSError, ValueError)

log = logging.getLogger("clarke.observation")

_process_stats: "weakref.WeakSet" = weakref.WeakSet()   # the Stats of this process's services
_process_guards: list["WriteGuard"] = []                 # writers of the whole process (the service log)
_registry_lock = threading.Lock()
_os_write = os.write        # the one system call of the writers (a test replaces it to cut a write short)


def attach_stats(stats) -> None:
    """Report the process-wide writers (the service log on stderr) to ``stats`` as well.

    :class:`services.runtime.Service` calls it with its Stats; a writer degraded before that is
    reported at once.
    """
    with _registry_lock:
        _process_stats.add(stats)
        guards = list(_process_guards)
    for guard in guards:
        guard.add_stats(stats)


def reason_of(exc: BaseException) -> str:
    """A short name for a write error: the errno's name (``ENOSPC``), ``closed`` for a closed file."""
    code = getattr(exc, "errno", None)
    if code is not None:
        return errno.errorcode.get(code, str(code))
    if isinstance(exc, ValueError):
        return "closed"
    return type(exc).__name__


def write_all(fd: int, data: bytes) -> int:
    """``os.write`` until all of ``data`` is written; returns the bytes written.

    Raises the OSError of the failing call with ``written`` set on it (the bytes that did go
    out before it), so that a caller can cut a partial tail back.
    """
    done, size = 0, len(data)
    with memoryview(data) as view:      # released on every exit: a bytearray stays resizable
        while done < size:
            try:
                n = _os_write(fd, view[done:])
            except OSError as exc:
                exc.written = done
                raise
            if n == 0:      # not seen on regular files; taken as "no space"
                exc = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                exc.written = done
                raise exc
            done += n
    return done


class WriteGuard:
    """The health of one observation writer: healthy, or degraded and waiting for its next retry.

    Parameters
    ----------
    which : str
        The writer's name in the status and the counts: ``log_degraded:<which>``,
        ``log_write_failed:<which>``.
    stats : services.stats.Stats, optional
        Where the state and the counts go (more with :meth:`add_stats`).
    logger : logging.Logger or LoggerAdapter, optional
        Where the two lines go (the first failure; writing again or closing, with the count).
        None for the service log itself.
    unit : str
        What is counted, for the log lines (``frames``, ``messages``, ``lines``).
    first_backoff_s, max_backoff_s : float
        The back-off [s]: the first retry after ``first_backoff_s``, doubling up to ``max_backoff_s``.
    clock : callable
        Monotonic time [s] (tests pass their own).

    Thread-safe. The writer asks :meth:`due` before it tries, and reports :meth:`failed`,
    :meth:`succeeded` or :meth:`drop` (items not tried).
    """

    def __init__(self, which: str, stats=None, logger=None, unit: str = "items",
                 first_backoff_s: float = BACKOFF_FIRST_S, max_backoff_s: float = BACKOFF_MAX_S,
                 clock=time.monotonic):
        if not 0 < first_backoff_s <= max_backoff_s:
            raise ValueError(f"{which}: backoff must satisfy 0 < first <= max, got {first_backoff_s}, {max_backoff_s}")
        self.which, self.unit, self.logger = which, unit, logger
        self._stats = [] if stats is None else [stats]
        self._first, self._max, self._clock = first_backoff_s, max_backoff_s, clock
        self._lock = threading.Lock()
        self.degraded = False
        self.reason = ""            # of the last failure (``ENOSPC``)
        self.failures = 0           # failed write attempts, in total
        self.dropped = 0            # items lost, in total
        self.dropped_while = 0      # items lost since the writer degraded (the count the log line gives)
        self._backoff_s = first_backoff_s
        self._retry_at = 0.0

    @property
    def count_name(self) -> str:
        """The key in the ``dropped`` table: ``log_write_failed:<which>``."""
        return f"log_write_failed:{self.which}"

    def add_stats(self, stats) -> None:
        """Report to ``stats`` too (its status at once if degraded now)."""
        with self._lock:
            if any(s is stats for s in self._stats):
                return
            self._stats.append(stats)
            degraded, reason = self.degraded, self.reason
        if degraded:
            stats.degrade(self.which, reason)

    def due(self) -> bool:
        """Whether to try a write now: always when healthy, once the back-off has passed when degraded."""
        return not self.degraded or self._clock() >= self._retry_at

    def retry_in(self) -> float:
        """Seconds until the next try is due (0 when healthy or due now)."""
        return max(0.0, self._retry_at - self._clock()) if self.degraded else 0.0

    def drop(self, n: int = 1) -> None:
        """Count ``n`` items lost (not written, or not tried during the back-off)."""
        if n <= 0:
            return
        with self._lock:
            self.dropped += n
            self.dropped_while += n
            sinks = list(self._stats)
        for stats in sinks:
            stats.count("dropped", self.count_name, n)

    def failed(self, exc: BaseException, lost: int = 0) -> None:
        """A write failed with ``exc``; ``lost`` items are gone with it. Degrade, back off, log the first."""
        reason = reason_of(exc)
        with self._lock:
            first = not self.degraded
            self.failures += 1
            self.degraded, self.reason = True, reason
            self._backoff_s = self._first if first else min(2 * self._backoff_s, self._max)
            self._retry_at = self._clock() + self._backoff_s
            if first:
                self.dropped_while = 0
            sinks = list(self._stats)
        self.drop(lost)
        if first:
            for stats in sinks:
                stats.degrade(self.which, reason)
            if self.logger is not None:
                self.logger.warning("%s: write failed (%s: %s): log_degraded:%s; control goes on, %s are dropped "
                                    "and counted (%s), retrying with back-off up to %g s", self.which, reason,
                                    getattr(exc, "strerror", None) or exc, self.which, self.unit, self.count_name,
                                    self._max)

    def succeeded(self) -> None:
        """A write went through: healthy again (logged once, with the count, if it was degraded)."""
        if not self.degraded:
            return
        with self._lock:
            if not self.degraded:
                return
            self.degraded = False
            self._backoff_s = self._first
            lost, failures, reason = self.dropped_while, self.failures, self.reason
            sinks = list(self._stats)
        for stats in sinks:
            stats.restored(self.which)
        if self.logger is not None:
            self.logger.warning("%s: writing again; %d %s were dropped after %s (%d failed attempts in all)",
                                self.which, lost, self.unit, reason, failures)

    def report_at_close(self) -> None:
        """At close, still degraded: log the count once more."""
        if self.degraded and self.logger is not None:
            self.logger.warning("%s: closed while degraded (%s): %d %s dropped", self.which, self.reason,
                                self.dropped_while, self.unit)


class GuardedStreamHandler(logging.StreamHandler):
    """The stderr handler of every ``clarke`` process: a failing stream never raises, never prints a traceback.

    A line goes out with ``os.write`` on the stream's descriptor (after flushing the stream's
    own buffer), so the handler knows whether it was written; a stream without a descriptor
    (a test's capture) gets ``write`` and ``flush``. A line that fails is dropped and counted,
    the writer ``service_log`` degrades (:class:`WriteGuard`; every Stats given to
    :func:`attach_stats` shows ``log_degraded:service_log``), lines during the back-off are
    dropped without a system call, and the first line written again is preceded by one line
    that gives the count. A line cut short by the failure is ended before the next one. A
    service that logs nothing more still gets its status back: while degraded, the thread
    ``service-log-retry`` (``retry_thread``) writes that line at each retry of the back-off.
    """

    def __init__(self, stream=None, first_backoff_s: float = BACKOFF_FIRST_S, max_backoff_s: float = BACKOFF_MAX_S,
                 clock=time.monotonic, register: bool = True, retry_thread: bool = True):
        """``register``: this is the process's service log (the Stats of :func:`attach_stats` see it)."""
        super().__init__(stream)
        self.guard = WriteGuard("service_log", unit="lines", first_backoff_s=first_backoff_s,
                                max_backoff_s=max_backoff_s, clock=clock)
        self._cut = False   # the last line went out only in part
        self._retry_thread = retry_thread
        self._retrying: threading.Thread | None = None
        if not register:
            return
        with _registry_lock:
            _process_guards[:] = [g for g in _process_guards if g.which != "service_log"] + [self.guard]
            sinks = list(_process_stats)
        for stats in sinks:
            self.guard.add_stats(stats)

    def emit(self, record: logging.LogRecord) -> None:
        """Write one record; a write error degrades the service log instead of raising."""
        if not self.guard.due():
            self.guard.drop()
            return
        try:
            text = self.format(record) + self.terminator
        except Exception:   # a bad format string: logging's own handling, as before
            logging.Handler.handleError(self, record)
            return
        if self.guard.degraded:
            text = self._resumed_line() + text
        try:
            self._write(text)
        except Exception:   # noqa: BLE001 -- a write error degrades (handleError); anything else as logging does
            self.handleError(record)
            return
        self.guard.succeeded()

    def handleError(self, record: logging.LogRecord) -> None:
        """A write error: count the line, degrade, back off; never a traceback. Anything else as logging does."""
        exc = sys.exc_info()[1]
        if isinstance(exc, WRITE_ERRORS):
            self.guard.failed(exc, lost=1)
            self._start_retrying()
            return
        super().handleError(record)

    def _start_retrying(self) -> None:
        if self._retry_thread and (self._retrying is None or not self._retrying.is_alive()):
            self._retrying = threading.Thread(target=self._retry_loop, name="service-log-retry", daemon=True)
            self._retrying.start()

    def _retry_loop(self) -> None:
        """While degraded: at each due retry, write the line with the count (ends when it goes out)."""
        while self.guard.degraded:
            time.sleep(min(max(self.guard.retry_in(), 0.05), self.guard._max))
            self.acquire()
            try:
                if not self.guard.degraded:
                    return
                if not self.guard.due():
                    continue
                try:
                    self._write(self._resumed_line())
                except WRITE_ERRORS as exc:
                    self.guard.failed(exc)
                    continue
                self.guard.succeeded()
            finally:
                self.release()

    def _resumed_line(self) -> str:
        note = logging.LogRecord(log.name, logging.WARNING, __file__, 0,
                                 "service_log: %d lines dropped after %s (stderr could not be written); writing again",
                                 (self.guard.dropped_while, self.guard.reason), None)
        try:
            return self.format(note) + self.terminator
        except Exception:  # noqa: BLE001 -- a formatter that needs the service's fields: plain text
            return f"service_log: {self.guard.dropped_while} lines dropped after {self.guard.reason}; writing again\n"

    def _write(self, text: str) -> None:
        stream = self.stream
        if stream is None:          # the process started with stderr closed (sys.stderr is None)
            raise ValueError("I/O operation on closed file: stderr is closed")
        try:
            fd = stream.fileno()
        except (AttributeError, OSError, ValueError):
            fd = None
        if fd is None:
            stream.write(text)
            stream.flush()
            return
        try:
            stream.flush()      # what others wrote through the stream's buffer goes first
        except WRITE_ERRORS:
            pass
        prefix = b"\n" if self._cut else b""       # ends a line the last failure cut short
        try:
            write_all(fd, prefix + text.encode(getattr(stream, "encoding", None) or "utf-8", "backslashreplace"))
        except OSError as exc:
            written = getattr(exc, "written", 0)
            if written > len(prefix):
                self._cut = True
            elif written == len(prefix):
                self._cut = False
            raise
        self._cut = False
