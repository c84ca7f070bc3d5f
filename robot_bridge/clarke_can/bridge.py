"""The bridge over the project's own CAN protocol (``bus_protocol = "clarke"``, docs/can-protocol.md).

The hardware side of :class:`~robot_bridge.bridge.Bridge` for the actuator nodes of
:mod:`robot_bridge.clarke_can`:

- :meth:`ClarkeBridge.write_targets`: a segment's joint targets become its command frame set
  with CRC and alive counter (:class:`FrameEncoder`, :mod:`robot_bridge.clarke_can.frames`,
  :mod:`robot_bridge.clarke_can.e2e`), sent now;
- :meth:`ClarkeBridge.on_frame`: feedback and heartbeat frames are checked (CRC, counter,
  length: counted by outcome); a feedback frame's joint position goes to
  :meth:`~robot_bridge.bridge.Bridge.on_joint_feedback`, a heartbeat to the node monitor.

The kernel's acceptance filter passes only this robot's feedback and heartbeats.
"""

from __future__ import annotations

import time

import numpy as np

from common.config import Settings
from common.errors import ValidationError
from common.robot import RobotConfig
from services.runtime import Service

from ..bridge import Bridge
from ..bus import BusError, CanBus, open_bus
from ..can_frame import Frame
from ..protocols import Embed, serve
from .can_ids import Kind, acceptance_filter, parse_id
from .e2e import ACCEPTED, AliveCounters, E2EChecker
from .frames import CommandPacker, accepted_feedback_position_m, decode

_FEEDBACK = int(Kind.FEEDBACK)


class FrameEncoder:
    """Joint targets of a segment -> command frames (CRC, alive counters; saturation counted)."""

    def __init__(self, stats, fd: bool, robot_id: int):
        self.stats, self.fd, self.robot_id = stats, fd, robot_id
        self.counters = AliveCounters()
        self._packers: dict[tuple[int, int], CommandPacker] = {}

    def frames(self, s: int, joint_targets):
        """The frame set for segment ``s`` (the frames of ``pack_command``, by a :class:`CommandPacker`)."""
        packer = self._packers.get((s, len(joint_targets)))
        if packer is None:
            packer = self._packers[(s, len(joint_targets))] = CommandPacker(s, len(joint_targets), self.fd,
                                                                            self.robot_id)
        frames, saturated = packer.pack(joint_targets, self.counters)
        if saturated:
            self.stats.count("events", "saturated")
        return frames


class ClarkeBridge(Bridge):
    """The bridge with the project's own actuator nodes as its hardware side."""

    def __init__(self, svc: Service, robot: RobotConfig, settings: Settings, segments: list[int], bus: CanBus):
        """As :class:`~robot_bridge.bridge.Bridge`, plus the E2E checker and the frame encoder."""
        super().__init__(svc, robot, settings, segments, bus)
        self.checker = E2EChecker()
        self.encoder = FrameEncoder(svc.stats, settings.can_fd, self.robot_id)
        self.frames_sent = 0

    def _send_frames(self, frames) -> bool:
        try:
            with self.send_lock:
                for frame in frames:
                    self.bus.send(frame)
                    self.frames_sent += 1
        except BusError as exc:
            self.monitor.bus_failed(exc)
            for seg in self.seg.values():
                seg.recover_from_measured = True
            return False
        self.monitor.bus_ok()
        return True

    def write_targets(self, s: int, joint_targets: np.ndarray) -> bool:
        """Segment ``s``'s limited joint targets [m] to the bus: its frame set, now; True when it went out."""
        return self._send_frames(self.encoder.frames(s, joint_targets))

    def on_frame(self, frame: Frame, rx_s: float) -> None:
        """Handle one received frame: feedback, heartbeat or foreign."""
        try:
            kind, s, index, robot_id = parse_id(frame.arbitration_id, frame.is_extended_id)
        except Exception:
            self.svc.stats.count("events", "foreign_frame")
            return
        if kind == Kind.COMMAND or s not in self.limiter or robot_id != self.robot_id:
            self.svc.stats.count("events", "foreign_frame")
            return
        now = time.monotonic()
        status = self.checker.check(frame, now)
        if status not in ACCEPTED:
            self.svc.stats.count("rejected", f"e2e_{status}")
            return
        if kind == _FEEDBACK:   # every field of an accepted feedback frame is valid: read, not decoded
            if index >= len(self.seg[s].feedback.joints):
                self.svc.stats.count("events", "foreign_frame")
                return
            self.on_joint_feedback(s, index, accepted_feedback_position_m(frame), rx_s)
            return
        try:
            decode(frame)
        except ValidationError as exc:   # valid CRC and counter, but a field out of range
            self.svc.stats.count("rejected", "frame_field")
            self.svc.log.debug("bridge: %s", exc)
            return
        if kind == Kind.HEARTBEAT:
            with self.lock:
                self.monitor.heard((s, index), now)

    def hardware_detail(self) -> dict:
        """Frames sent, and the E2E checker's counts by outcome."""
        return {"frames_sent": self.frames_sent, "e2e": dict(self.checker.counts)}


def main(robot: RobotConfig, settings: Settings, embed: Embed | None = None) -> int:
    """Run the bridge for the segments of ``settings`` until stopped; ``embed`` (:mod:`robot_bridge.protocols`)
    puts a simulator in this process."""
    segments = settings.segment_indices(len(robot.segments))
    with Service("bridge", robot, settings, segments) as svc:
        bus = open_bus(settings.can_interface, settings.can_channel, fd=settings.can_fd,
                       filters=acceptance_filter((Kind.FEEDBACK, Kind.HEARTBEAT), settings.robot_id))
        started = f"{settings.can_interface} bus {settings.can_channel}, segments {segments}"
        return serve(svc, bus, embed, lambda bus: ClarkeBridge(svc, robot, settings, segments, bus),
                     lambda bridge: started)
