"""The hardware seam: a small abstract bus and its python-can back-ends, chosen by name.

Shaped like ros2_control's *hardware interface*: the :class:`~robot_bridge.bridge.Bridge`
speaks joint targets and joint feedback; each bus protocol (:mod:`robot_bridge.clarke_can`, the
project's own frames with E2E; :mod:`robot_bridge.canopen402`, CiA 402 drives with PDOs and
SYNC) is one implementation of the hardware side over a :class:`CanBus` back-end, the Bridge,
limiter and transmission unchanged.

:class:`CanBus` is the abstract endpoint (``send``/``recv``/``close``/``log_to``, like
python-can's ``BusABC``). Back-ends, chosen by :func:`open_bus` from configuration:

``socketcan`` (:class:`SocketCanBus`)
    Linux SocketCAN (``vcan0``, ``can0``); CAN FD when ``fd`` is set (the interface must be
    configured for it: ``ip link set can0 type can bitrate 1000000 dbitrate 5000000 fd on``).
``virtual`` (:class:`robot_bridge.virtual_bus.InProcessBus`)
    The in-process bus: every bus on the same channel name in one process sees the others'
    frames, python-can's own ``virtual`` buses of that channel included. The embedded default
    where the kernel has no SocketCAN: the simulated actuators or drives then run inside the
    bridge's process. Lean (no copy, filters applied on hand-over): see virtual_bus.py.

This and :mod:`robot_bridge.virtual_bus` are the modules of the bridge that import python-can (the ``canopen`` package,
used by :mod:`robot_bridge.canopen402.master` and the simulated drives, builds on it too). Frames cross this seam as
:class:`robot_bridge.can_frame.Frame` (plain data); errors of the bus surface as
:class:`BusError` with the reason, never as python-can exceptions. :class:`CanBus`,
:class:`BusError` and the candump mirror :class:`CandumpLog` are :mod:`robot_bridge.bus_base`'s
(re-exported here), which the back-ends share.
"""

from __future__ import annotations

import time

import can

from common.errors import ClarkeError

from .bus_base import BusError, CanBus, CandumpLog  # noqa: F401  (re-exported: the seam's names)
from .can_frame import Frame
from .virtual_bus import InProcessBus

INTERFACES = ("socketcan", "virtual")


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

    def log_to(self, path: str, stats=None, thread_init=None) -> None:
        """Mirror every frame sent and received to a candump-format log (:class:`CandumpLog`)."""
        self._candump.open(path, stats, thread_init)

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
        return InProcessBus(channel, fd=fd, receive_own_messages=receive_own_messages, filters=filters)
    return SocketCanBus(channel, fd=fd, receive_own_messages=receive_own_messages, filters=filters)
