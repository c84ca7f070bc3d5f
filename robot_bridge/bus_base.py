"""The bus seam's own parts, which every back-end shares: :class:`CanBus`, :class:`BusError`, :class:`CandumpLog`.

:class:`CanBus` is the abstract endpoint (``send``/``recv``/``close``/``log_to``, like
python-can's ``BusABC``); the back-ends are :mod:`robot_bridge.bus` (SocketCAN, and
:func:`~robot_bridge.bus.open_bus`, which chooses by name) and :mod:`robot_bridge.virtual_bus`
(the in-process bus). Both import this module; it imports neither. Frames are
:class:`robot_bridge.can_frame.Frame`; errors of a bus surface as :class:`BusError`.
"""

from __future__ import annotations

import collections
import errno
import logging
import os
import stat
import threading
from abc import ABCMeta, abstractmethod

from common.errors import ClarkeError
from services.observation_writer import WriteGuard, write_all

from .can_frame import Frame

#: The log of the bus seam (its name as before this module was split from robot_bridge.bus).
log = logging.getLogger("robot_bridge.bus")
_CANFD_BRS = 0x01   # the candump flag of a CAN FD frame sent with bit-rate switching


class BusError(ClarkeError):
    """The bus refused a frame or failed (interface down, buffer full, closed)."""


class CanBus(metaclass=ABCMeta):
    """A CAN bus endpoint: send and receive :class:`Frame`, optionally mirror traffic to a log."""

    interface: str = ""
    channel: str
    fd: bool

    @abstractmethod
    def send(self, frame: Frame, timeout: float | None = 0.01) -> None:
        """Put one frame on the bus (BusError when it cannot)."""

    @abstractmethod
    def recv(self, timeout: float) -> tuple[Frame, float] | None:
        """The next frame and its receive time [s], or None after ``timeout`` seconds."""

    def send_many(self, frames, timeout: float | None = 0.01) -> None:
        """Put several frames on the bus, in order (BusError at the first that cannot go)."""
        for frame in frames:
            self.send(frame, timeout)

    def recv_batch(self, timeout: float, limit: int = 256) -> list[tuple[Frame, float]]:
        """Every frame waiting (at most ``limit``), waiting up to ``timeout`` seconds for the first:
        one call per wake-up of a receive thread instead of one per frame."""
        got = self.recv(timeout)
        if got is None:
            return []
        out = [got]
        while len(out) < limit and (got := self.recv(0.0)) is not None:
            out.append(got)
        return out

    @abstractmethod
    def log_to(self, path: str, stats=None, thread_init=None) -> None:
        """Mirror every frame sent and received to a candump-format log (:class:`CandumpLog`: a write
        error degrades the log, counted in ``stats``; it never reaches the bus)."""

    @abstractmethod
    def close(self) -> None:
        """Shut the bus down."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class CandumpLog:
    """A bus's mirror to a candump-format log, written on its own thread: a failing disk never reaches the bus.

    Senders and the receiver only queue the frame (:meth:`write_frame`: no formatting, no
    system call, no lock on the normal path). The thread ``<channel>-bus-log`` formats the lines
    as python-can's ``CanutilsLogWriter`` does (``(<time>) <channel> <id>#<data> R|T``, times
    never going back) and appends them every :data:`FLUSH_PERIOD_S` with ``os.write``.

    Observation never stops control (:mod:`services.observation_writer`): on a write error
    (ENOSPC, EIO, EROFS, EBADF) the lines not written are dropped and counted, a line written in
    part is cut back (the log ends at a complete line), the writer ``bus_log`` degrades (status
    ``log_degraded:bus_log``, dropped ``log_write_failed:bus_log``), and it tries again after a
    back-off, dropping meanwhile. A queue over :data:`QUEUE_FRAMES` (the disk slower than the
    bus) drops the newest frames, counted as ``log_queue_full:bus_log``.
    """

    QUEUE_FRAMES = 1 << 16      # about 40 s of the paper robot's 1600 frames/s
    FLUSH_PERIOD_S = 0.1        # the writer thread's period [s]

    def __init__(self, channel: str):
        self.channel = channel
        self.guard = None                   # a services.observation_writer.WriteGuard once open
        self.frames_written = 0
        self.frames_overflowed = 0
        self._path = ""
        self._fd: int | None = None
        self._offset = 0                    # bytes in the file that end at a complete line
        self._queue: collections.deque = collections.deque()
        self._overflow_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_stamp: float | None = None
        self._stats = None

    @property
    def active(self) -> bool:
        """Whether a log is open."""
        return self._thread is not None

    def open(self, path: str, stats=None, thread_init=None) -> None:
        """Start mirroring to ``path`` (truncated); ``stats`` gets the writer's state and counts,
        ``thread_init`` runs first on the writer thread (the service's ``make_realtime``)."""
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise BusError(f"bus log {path!r} cannot be opened: {exc.strerror or exc}") from None
        self._path, self._stats = path, stats
        self.guard = WriteGuard("bus_log", stats, log, unit="frames")
        self._thread = threading.Thread(target=self._run, args=(thread_init,), name=f"{self.channel}-bus-log",
                                        daemon=True)
        self._thread.start()

    def write_frame(self, frame: Frame, stamp_s: float, is_rx: bool) -> None:
        """Queue one frame (sent: ``is_rx`` False) at bus time ``stamp_s`` [s] for the log."""
        self._put((stamp_s, frame.arbitration_id, frame.data, frame.is_extended_id, frame.is_fd, is_rx))

    def write(self, msg) -> None:
        """Queue one python-can frame, a ``can.Message`` (``msg.is_rx`` tells the direction; this
        module does not import python-can)."""
        self._put((msg.timestamp, msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_fd, msg.is_rx))

    def _put(self, item: tuple) -> None:
        if len(self._queue) < self.QUEUE_FRAMES:
            self._queue.append(item)
            return
        with self._overflow_lock:
            self.frames_overflowed += 1
        if self._stats is not None:
            self._stats.count("dropped", "log_queue_full:bus_log")

    # ------------------------------------------------------------ the writer thread
    def _run(self, thread_init) -> None:
        if thread_init is not None:
            thread_init()
        while not self._stop.wait(self.FLUSH_PERIOD_S):
            self._flush()
        self._flush()

    def _lines(self, items: list[tuple]) -> list[bytes]:
        """The candump lines of ``items``, as python-can's CanutilsLogWriter writes them."""
        out = []
        channel = self.channel
        if isinstance(channel, int) or (isinstance(channel, str) and channel.isdigit()):
            channel = f"can{channel}"
        last = self._last_stamp
        for stamp, ident, data, extended, fd, is_rx in items:
            if last is None:
                last = stamp or 0.0
            if stamp is None or stamp < last:
                stamp = last
            last = stamp
            ident_text = f"{ident:08X}" if extended else f"{ident:03X}"
            body = f"#{_CANFD_BRS:X}{data.hex().upper()}" if fd else data.hex().upper()
            out.append(f"({stamp:f}) {channel} {ident_text}#{body} {'R' if is_rx else 'T'}\n".encode("ascii"))
        self._last_stamp = last
        return out

    def _flush(self) -> None:
        """Write every queued frame, or drop them with a count (degraded, in the back-off)."""
        queue = self._queue
        n = len(queue)
        if n == 0:
            return
        items = [queue.popleft() for _ in range(n)]
        guard = self.guard
        if not guard.due() or self._fd is None and not self._reopen():
            guard.drop(n)
            return
        lines = self._lines(items)
        try:
            os.lseek(self._fd, self._offset, os.SEEK_SET)
            write_all(self._fd, b"".join(lines))
        except OSError as exc:
            complete, size = 0, 0
            written = getattr(exc, "written", 0)
            for line in lines:
                if size + len(line) > written:
                    break
                size += len(line)
                complete += 1
            self._offset += size
            self.frames_written += complete
            self._cut_back()
            if exc.errno == errno.EBADF:
                self._fd = None
            guard.failed(exc, lost=n - complete)
            return
        self._offset += sum(map(len, lines))
        self.frames_written += n
        guard.succeeded()

    def _cut_back(self) -> None:
        """Cut a line written in part off a regular file (best effort: the next write starts there anyway)."""
        try:
            if stat.S_ISREG(os.fstat(self._fd).st_mode):
                os.ftruncate(self._fd, self._offset)
        except OSError:
            pass

    def _reopen(self) -> bool:
        """After EBADF: open the log again, appending at its end."""
        try:
            self._fd = os.open(self._path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, 0o644)
            self._offset = os.lseek(self._fd, 0, os.SEEK_END)
            return True
        except OSError as exc:
            self._fd = None
            self.guard.failed(exc)
            return False

    def close(self) -> None:
        """Write what is queued (one last try), stop the thread and close the log (idempotent)."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stop.set()
        thread.join(timeout=2.0)
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None
        self.guard.report_at_close()
