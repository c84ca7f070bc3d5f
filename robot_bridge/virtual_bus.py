"""The in-process ``virtual`` bus, lean: frames pass between our endpoints as they are.

python-can's ``virtual`` interface hands every frame to every other bus of its channel as a
``deepcopy`` of a ``can.Message``, filters it in Python after the receiver dequeued it, and wakes
the receiver through a ``queue.Queue`` per frame. Measured on the 2-core machine (issue 12):
25 us to send and 13 us to receive one frame, plus 7 us for each conversion to and from
:class:`~robot_bridge.can_frame.Frame`. The embedded simulated bus and the bridge exchange about
1600 frames per second at 100 Hz with four segments, and every microsecond of it is taken from
the control loop's process.

:class:`InProcessBus` is the same channel with none of that:

- frames are :class:`Frame` objects (immutable), handed to each receiving endpoint of the
  channel without a copy;
- a receiver's acceptance filters are applied when the frame is handed over, so frames of no
  interest are never queued (as SocketCAN's kernel filters do);
- :meth:`InProcessBus.recv_batch` takes every waiting frame in one call (one lock, one wake-up).

It shares python-can's channel registry (``can.interfaces.virtual.channels``): a python-can
``can.Bus(interface="virtual")`` on the same channel (the CANopen drive simulator, tests) sees
our frames as ``can.Message`` and we see its frames. The registry is python-can's module state,
not its documented API; ``tests/unit/robot_bridge/test_virtual_bus.py`` checks both directions, so a
python-can release that changes it fails there first.

Each endpoint's queue is bounded (:data:`QUEUE_FRAMES`); a frame arriving at a full queue
replaces the oldest, counted in :attr:`InProcessBus.overflows` (a receiver that stopped
reading must not grow the process without bound; SocketCAN drops at a full socket buffer too).
"""

from __future__ import annotations

import collections
import threading
import time

import can
from can.interfaces import virtual as _python_can_virtual

from .bus_base import BusError, CanBus, CandumpLog
from .can_frame import Frame

#: Frames an endpoint holds before the oldest is replaced: about 2.5 s of the paper robot's
#: feedback and heartbeats (20 nodes at 100 Hz and 10 Hz).
QUEUE_FRAMES = 4096


class _Endpoint:
    """One receiving side of a channel: its filters and its bounded queue.

    Sits in python-can's channel list, where python-can's ``VirtualBus.send`` calls
    :meth:`put` with a ``can.Message``; our own senders call :meth:`push` with a Frame.
    """

    def __init__(self, filters: list[tuple[int, int, bool]] | None):
        self.filters = filters
        self.queue: collections.deque = collections.deque()
        self.ready = threading.Condition(threading.Lock())
        self.overflows = 0

    def accepts(self, frame: Frame) -> bool:
        """Whether a frame passes the acceptance filters (any filter matching; none: all)."""
        if not self.filters:
            return True
        ident, ext = frame.arbitration_id, frame.is_extended_id
        return any((ident & mask) == (can_id & mask) and ext == extended for can_id, mask, extended in self.filters)

    def push(self, frame: Frame, stamp_s: float) -> None:
        """Queue one frame received at ``stamp_s`` if the filters accept it."""
        if not self.accepts(frame):
            return
        with self.ready:
            if len(self.queue) >= QUEUE_FRAMES:
                self.queue.popleft()
                self.overflows += 1
            self.queue.append((frame, stamp_s))
            self.ready.notify()

    def put(self, msg: can.Message, block: bool = True, timeout: float | None = None) -> None:
        """python-can's ``VirtualBus.send`` hands its frames over here (as ``queue.Queue.put``)."""
        if msg.is_error_frame or msg.is_remote_frame:
            return
        try:
            frame = Frame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_fd)
        except ValueError:  # not a frame of ours to take (the Frame checks refuse it)
            return
        self.push(frame, msg.timestamp)


class InProcessBus(CanBus):
    """The ``virtual`` back-end of :func:`robot_bridge.bus.open_bus` (see the module's notes)."""

    interface = "virtual"

    def __init__(self, channel: str, fd: bool = False, receive_own_messages: bool = False,
                 filters: list[tuple[int, int, bool]] | None = None):
        self.channel, self.fd = channel, fd
        self.receive_own_messages = receive_own_messages
        self._endpoint = _Endpoint(filters)
        self._candump = CandumpLog(channel)
        self._open = True
        with _python_can_virtual.channels_lock:
            self._peers = _python_can_virtual.channels.setdefault(channel, [])
            self._peers.append(self._endpoint)

    @property
    def overflows(self) -> int:
        """Frames this endpoint lost to a full queue."""
        return self._endpoint.overflows

    # ------------------------------------------------------------ sending
    def send(self, frame: Frame, timeout: float | None = 0.01) -> None:
        """Hand one frame to every other endpoint of the channel (BusError when closed)."""
        self.send_many((frame,), timeout)

    def send_many(self, frames, timeout: float | None = 0.01) -> None:
        """Hand several frames over, in order, with one look at the channel."""
        self._check_open()
        stamp = time.time()
        with _python_can_virtual.channels_lock:
            peers = list(self._peers)
        own = self._endpoint
        for frame in frames:
            for peer in peers:
                if peer is own:
                    if self.receive_own_messages:
                        peer.push(frame, stamp)
                elif isinstance(peer, _Endpoint):
                    peer.push(frame, stamp)
                else:  # a python-can VirtualBus's queue.Queue
                    peer.put(self._message(frame, stamp, is_rx=True), block=True, timeout=timeout)
            if self._candump.active:
                self._candump.write_frame(frame, stamp, False)

    def _message(self, frame: Frame, stamp: float, is_rx: bool) -> can.Message:
        return can.Message(timestamp=stamp, arbitration_id=frame.arbitration_id, data=frame.data,
                           is_extended_id=frame.is_extended_id, is_fd=frame.is_fd, bitrate_switch=frame.is_fd,
                           channel=self.channel, is_rx=is_rx)

    # ------------------------------------------------------------ receiving
    def recv(self, timeout: float) -> tuple[Frame, float] | None:
        """The next frame and its receive time [s], or None after ``timeout`` seconds."""
        got = self._take(timeout, 1)
        return got[0] if got else None

    def recv_batch(self, timeout: float, limit: int = 256) -> list[tuple[Frame, float]]:
        """Every waiting frame (at most ``limit``), waiting up to ``timeout`` seconds for the first."""
        return self._take(timeout, limit)

    def _take(self, timeout: float, limit: int) -> list[tuple[Frame, float]]:
        self._check_open()
        ep = self._endpoint
        with ep.ready:
            if not ep.queue and timeout > 0:
                ep.ready.wait(timeout)
            queue = ep.queue
            n = min(len(queue), limit)
            got = [queue.popleft() for _ in range(n)]
        if got and self._candump.active:
            for frame, stamp in got:
                self._candump.write_frame(frame, stamp, True)
        return got

    # ------------------------------------------------------------ log, close
    def log_to(self, path: str, stats=None, thread_init=None) -> None:
        """Mirror every frame sent and received to a candump-format log (:class:`~robot_bridge.bus_base.CandumpLog`:
        queued here, written on its own thread; a write error degrades the log, never the bus)."""
        self._candump.open(path, stats, thread_init)

    def _check_open(self) -> None:
        if not self._open:
            raise BusError(f"virtual bus {self.channel!r} is closed")

    def close(self) -> None:
        """Leave the channel (and close the log)."""
        self._candump.close()
        if not self._open:
            return
        self._open = False
        with _python_can_virtual.channels_lock:
            if self._endpoint in self._peers:
                self._peers.remove(self._endpoint)
            if not self._peers and _python_can_virtual.channels.get(self.channel) is self._peers:
                del _python_can_virtual.channels[self.channel]
        with self._endpoint.ready:
            self._endpoint.ready.notify_all()
