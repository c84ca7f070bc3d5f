"""What the client keeps and hands out: the latest measured state per segment, and received samples.

Everything arrives on Zenoh's threads; :class:`MeasuredCache` is the one place that keeps it,
behind one lock, and wakes whoever waits for a newer measurement.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.clarke import arc_from_clarke
from common.robot import RobotConfig

#: Measured messages kept per segment (the settle check averages over the last of them).
HISTORY = 200


@dataclass(frozen=True)
class Arc:
    """Arc parameters of a segment's Clarke coordinates (constant curvature, eqs. (9)-(12))."""

    kappa: float   #: curvature [1/m]
    theta: float   #: bending-plane angle in (-pi, pi] [rad]; 0 for the straight segment
    phi: float     #: bending angle, the tip's tilt [rad]


@dataclass(frozen=True)
class SegmentState:
    """The latest ``measured`` message of one segment, as :meth:`clarke.Robot.state` returns it.

    ``age_s`` is ``now - stamp`` on CLOCK_REALTIME (the sender's clock against this host's);
    ``received_age_s`` is how long ago this process received it (CLOCK_MONOTONIC).
    """

    segment: int
    clarke: tuple[float, float]      #: (rho_Re, rho_Im) [m]
    joints: tuple[float, ...]        #: the segment's joint displacements [m]
    arc: Arc | None                  #: None if the segment's design gives none
    stamp_ns: int                    #: the instant the values refer to [ns, CLOCK_REALTIME]
    seq: int
    age_s: float                     #: [s]
    received_age_s: float            #: [s]


@dataclass(frozen=True)
class Sample:
    """One message handed to a :meth:`clarke.Robot.subscribe` callback.

    ``kind``: ``measured``, ``desired``, ``command``, ``goal`` or ``stats``. ``segment``: the
    segment of its key (None for stats). ``source``: ``<service>/<instance>`` of a stats key
    (None otherwise). ``message``: the decoded, validated map (SI units: m, m/s, m/s^2, s; ns
    stamps; docs/protocol.md). ``received_ns``: when it arrived [ns, CLOCK_REALTIME].
    """

    kind: str
    key: str
    segment: int | None
    source: str | None
    message: dict[str, Any]
    received_ns: int


class MeasuredCache:
    """The last :data:`HISTORY` measured messages of every segment (thread-safe)."""

    def __init__(self, robot: RobotConfig):
        self.robot = robot
        self._history: dict[int, deque] = {s: deque(maxlen=HISTORY) for s in range(len(robot.segments))}
        self._changed = threading.Condition()

    def add(self, segment: int, message: dict) -> None:
        """Keep one decoded measured message of ``segment`` and wake the waiters."""
        with self._changed:
            self._history[segment].append((time.monotonic(), message))
            self._changed.notify_all()

    def wait(self, timeout_s: float) -> None:
        """Sleep until the next measured message or ``timeout_s`` [s]."""
        with self._changed:
            self._changed.wait(max(0.0, timeout_s))

    def latest(self) -> dict[int, SegmentState]:
        """The newest measured state of each segment that has one."""
        now_ns, now_mono = time.time_ns(), time.monotonic()
        with self._changed:
            newest = {s: h[-1] for s, h in self._history.items() if h}
        return {s: self._state(s, msg, now_ns, now_mono - mono) for s, (mono, msg) in newest.items()}

    def positions_since(self, segment: int, stamp_ns: int) -> np.ndarray:
        """The Clarke positions [m] (shape (k, 2)) of ``segment``'s measured messages stamped at or after ``stamp_ns``."""
        with self._changed:
            rows = [msg["position"] for _, msg in self._history[segment] if msg["stamp"] >= stamp_ns]
        return np.array(rows, dtype=float).reshape(-1, 2)

    def _state(self, s: int, msg: dict, now_ns: int, received_age_s: float) -> SegmentState:
        design = self.robot.segments[s]
        try:
            kappa, theta, phi = arc_from_clarke(np.array(msg["position"]), design.reference_distance_m,
                                                design.length_m)
            arc = Arc(float(kappa), float(theta), float(phi))
        except Exception:   # a design without a reference distance has no arc parameters
            arc = None
        return SegmentState(segment=s, clarke=(float(msg["position"][0]), float(msg["position"][1])),
                            joints=tuple(float(j) for j in msg["joints"]), arc=arc, stamp_ns=int(msg["stamp"]),
                            seq=int(msg["seq"]), age_s=(now_ns - int(msg["stamp"])) * 1e-9,
                            received_age_s=received_age_s)
