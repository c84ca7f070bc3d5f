"""The hardware seam: a small abstract bus and its python-can back-ends, chosen by name.

Shaped like ros2_control's *hardware interface*: the :class:`~robot_bridge.bridge.Bridge`
speaks joint targets and joint feedback; the frame protocol of docs/can-protocol.md (frames,
E2E, this bus) is one implementation of the hardware side. A second protocol, CANopen CiA 402
(a coming issue), plugs in behind the same seam: its own frames/PDO mapping over a
:class:`CanBus` back-end, the Bridge, limiter and transmission unchanged.

:class:`CanBus` is the abstract endpoint (``send``/``recv``/``close``/``log_to``, like
python-can's ``BusABC``). Back-ends, chosen by :func:`open_bus` from configuration:

``socketcan`` (:class:`SocketCanBus`)
    Linux SocketCAN (``vcan0``, ``can0``); CAN FD when ``fd`` is set (the interface must be
    configured for it: ``ip link set can0 type can bitrate 1000000 dbitrate 5000000 fd on``).
``virtual`` (:class:`robot_bridge.virtual_bus.InProcessBus`)
    The in-process bus: every bus on the same channel name in one process sees the others'
    frames, python-can's own ``virtual`` buses of that channel included. The embedded default
    where the kernel has no SocketCAN: the bridge then runs the simulated actuator bus inside
    its own process. Lean (no copy, filters applied on hand-over): see virtual_bus.py.


``CanBus(interface, channel, ...)`` is kept as a call: it is :func:`open_bus`.

This and :mod:`robot_bridge.virtual_bus` are the modules of the bridge that import python-can (the ``canopen`` package,
used by :mod:`robot_bridge.canopen_master` and the simulated drives, builds on it too). Frames cross this seam as
:class:`robot_bridge.can_ids.Frame` (plain data); errors of the bus surface as
:class:`BusError` with the reason, never as python-can exceptions.
"""

from __future__ import annotations

import logging
import threading
import time
from abc import ABCMeta, abstractmethod

import can

from common.errors import ClarkeError

from .can_ids import Frame

log = logging.getLogger(__name__)
INTERFACES = ("socketcan", "virtual")


class BusError(ClarkeError):
    """The bus refused a frame or failed (interface down, buffer full, closed)."""


class _BusMeta(ABCMeta):
    def __call__(cls, *args, **kwargs):
        if cls is CanBus:  # CanBus("virtual", channel, ...) as before: the factory
            return open_bus(*args, **kwargs)
        return super().__call__(*args, **kwargs)


class CanBus(metaclass=_BusMeta):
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
    def log_to(self, path: str) -> None:
        """Mirror every frame sent and received to a candump-format log."""

    @abstractmethod
    def close(self) -> None:
        """Shut the bus down."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class CandumpLog:
    """A bus's mirror to a candump-format log (python-can's writer); senders and the receiver share it."""

    def __init__(self, channel: str):
        self.channel = channel
        self._writer = None
        self._lock = threading.Lock()

    @property
    def active(self) -> bool:
        """Whether a log is open."""
        return self._writer is not None

    def open(self, path: str) -> None:
        """Start mirroring to ``path``."""
        self._writer = can.CanutilsLogWriter(path, channel=self.channel)

    def write(self, msg: can.Message) -> None:
        """Append one frame (``msg.is_rx`` tells the direction)."""
        with self._lock:
            if self._writer is not None:
                self._writer.on_message_received(msg)

    def close(self) -> None:
        """Close the log (idempotent)."""
        with self._lock:
            if self._writer is not None:
                self._writer.stop()
                self._writer = None


class _PythonCanBus(CanBus):
    """A back-end over one python-can interface (``interface`` names it)."""

    def __init__(self, channel: str, fd: bool = False, receive_own_messages: bool = False,
                 filters: list[tuple[int, int, bool]] | None = None):
        """``filters``: ``(can_id, can_mask, extended)`` acceptance filters; on SocketCAN the
        kernel applies them, so frames of no interest (a flood of foreign ids) never reach Python."""
        self.channel, self.fd = channel, fd
        can_filters = None if filters is None else [
            {"can_id": cid, "can_mask": mask, "extended": ext} for cid, mask, ext in filters]
        try:
            self._bus = can.Bus(interface=self.interface, channel=channel, fd=fd,
                                receive_own_messages=receive_own_messages, can_filters=can_filters)
        except (can.CanError, OSError, ValueError) as exc:
            raise BusError(f"cannot open {self.interface} bus {channel!r}: {exc}") from None
        self._candump = CandumpLog(channel)

    def log_to(self, path: str) -> None:
        """Mirror every frame sent and received to a candump-format log (python-can's writer)."""
        self._candump.open(path)

    def send(self, frame: Frame, timeout: float | None = 0.01) -> None:
        """Put one frame on the bus (BusError when it cannot)."""
        msg = can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=frame.is_extended_id,
                          is_fd=frame.is_fd, bitrate_switch=frame.is_fd, channel=self.channel)
        msg.timestamp = time.time()  # when the frame is handed to the bus (the log's time)
        try:
            self._bus.send(msg, timeout=timeout)
        except (can.CanError, OSError) as exc:
            raise BusError(f"send on {self.channel} failed: {exc}") from None
        if self._candump.active:
            msg.is_rx = False
            self._candump.write(msg)

    def recv(self, timeout: float) -> tuple[Frame, float] | None:
        """The next frame and its receive time [s], or None after ``timeout`` seconds."""
        try:
            msg = self._bus.recv(timeout)
        except (can.CanError, OSError) as exc:
            raise BusError(f"receive on {self.channel} failed: {exc}") from None
        if msg is None or msg.is_error_frame or msg.is_remote_frame:
            return None
        if self._candump.active:
            self._candump.write(msg)
        return Frame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_fd), msg.timestamp

    def close(self) -> None:
        """Shut the bus down."""
        self._candump.close()
        self._bus.shutdown()


class SocketCanBus(_PythonCanBus):
    """Linux SocketCAN through python-can's ``socketcan`` interface (kernel acceptance filters)."""
    interface = "socketcan"




def open_python_can_bus(interface: str, channel: str, fd: bool = False):
    """A raw python-can bus, for a CANopen *slave* stack (``canopen.LocalNode`` needs one: its
    heartbeat uses the bus's periodic send). The bridge's master side goes through :class:`CanBus`."""
    if interface not in INTERFACES:
        raise ClarkeError(f"bus interface must be one of {INTERFACES}, got {interface!r}")
    try:
        return can.Bus(interface=interface, channel=channel, fd=fd)
    except (can.CanError, OSError, ValueError) as exc:
        raise BusError(f"cannot open {interface} bus {channel!r}: {exc}") from None


def open_bus(interface: str, channel: str, fd: bool = False, receive_own_messages: bool = False,
             filters: list[tuple[int, int, bool]] | None = None) -> CanBus:
    """Open the back-end named ``interface`` (one of :data:`INTERFACES`) on ``channel``."""
    if interface not in INTERFACES:
        raise ClarkeError(f"bus interface must be one of {INTERFACES}, got {interface!r}")
    if interface == "virtual":
        from .virtual_bus import InProcessBus   # it builds on this module
        return InProcessBus(channel, fd=fd, receive_own_messages=receive_own_messages, filters=filters)
    return SocketCanBus(channel, fd=fd, receive_own_messages=receive_own_messages, filters=filters)
