"""Controller service: ``desired`` and ``measured`` in, ``command`` out, per segment (Sec. V).

Runs the P controller with pre-compensation (``k_p`` of Table I) or the PD controller
(``k_d_s > 0``) of :mod:`common.control` once per fresh ``measured`` message, with the latest
``desired``. Rules that keep the robot safe when a neighbour fails:

- with ``controller_delay_compensation = "predict"`` (default) the measurement is moved forward
  from its stamp to the moment of the step with the PT1 model and the commands sent meanwhile
  (:class:`common.control.DelayCompensator`): the loop then keeps its damping when
  measurements arrive late (issue 12: at Table I's ``k_p`` the uncompensated loop rings from
  about 15 ms of delay and diverges at 25 ms, see tests/unit/common/test_delay_compensation.py);
- ``measured`` older than ``measured_max_age_samples`` sample times (stamp to the moment it is
  used; default 3) is rejected as ``stale``: the loop never closes on an old position;
- no ``desired`` yet: no command (the bridge holds);
- ``desired`` whose stamp is older than ``desired_timeout_s`` when it is used: hold its
  position, without feed-forward of a velocity that is no longer being followed; counted
  ``desired_stale_hold`` and reported as ``holding:stale_desired:<segments>``;
- no fresh ``measured`` for ``measured_timeout_s``: stop commanding, report
  ``measured_timeout:<segments>``, and start afresh (derivative memory cleared) when
  measurements return.

Each segment's ``measured`` waits in its own bounded queue; the Zenoh callback takes the newest
acceptable one of each queue (older ones are dropped as ``superseded``) and steps at most once
per fifth of a sample time and segment (newer samples wait in the queue meanwhile), so a flood on
one segment costs a queue append per message. ``desired`` is polled there too.
"""

from __future__ import annotations

import threading
import time

from common import keys
from common.config import Settings
from common.control import ClarkeController, DelayCompensator
from common.robot import RobotConfig

from .runtime import Service

ZERO = (0.0, 0.0)


class _Loop:
    """The per-segment state of the controller service and its two activities: step and watchdog."""

    def __init__(self, svc: Service, robot: RobotConfig, settings: Settings, segments: list[int], ts: float):
        fw = robot.framework
        self.svc, self.settings, self.segments = svc, settings, segments
        self.ctl = {s: ClarkeController(fw.k_p, robot.plant.time_constant_s, ts, k_d=fw.k_d_s) for s in segments}
        self.predictor = ({s: DelayCompensator(robot.plant.time_constant_s) for s in segments}
                          if settings.controller_delay_compensation == "predict" else None)
        self.out = {s: svc.publisher(keys.segment_key(robot.name, s, "command"), "command") for s in segments}
        self.timed_out = {s: True for s in segments}
        self.stale_desired = {s: False for s in segments}
        self.lock = threading.Lock()
        self.desired = svc.subscribe_segments("desired", segments, poll=True, latest_only=True)
        self.measured = None

    def on_measured(self, s, msg, now):
        """One control step per accepted measurement: the command from the latest desired state."""
        svc, desired = self.svc, self.desired
        with self.lock:
            desired.poll()
            d = desired[s].latest
            if d is None:
                svc.stats.count("events", "no_desired_yet")
                return
            if self.timed_out[s]:
                self.timed_out[s] = False
                self.ctl[s].reset()
                if self.predictor is not None:
                    self.predictor[s].reset()
                svc.log.info("segment %d: measurements %s: commanding", s,
                             "resumed" if svc.stats.events.get("measured_timeout") else "arrived")
            now_s = time.time_ns() * 1e-9
            if self.predictor is not None:
                measured_pos = self.predictor[s].predict_one(msg["position"], msg["stamp"] * 1e-9, now_s)
            else:
                measured_pos = msg["position"]
            self.stale_desired[s] = desired[s].stamp_age_s(now) > self.settings.desired_timeout_s
            if self.stale_desired[s]:
                svc.stats.count("events", "desired_stale_hold")
                u = self.ctl[s].step_one(d["position"], ZERO, ZERO, measured_pos)
            else:
                u = self.ctl[s].step_one(d["position"], d["velocity"], d["acceleration"], measured_pos)
            self.out[s].put(position=u)
            if self.predictor is not None:
                self.predictor[s].record(now_s, u)
        svc.stats.latency("measured_to_command", (time.time_ns() - msg["stamp"]) * 1e-9)

    def watch(self, now: int) -> tuple[list[int], list[int]]:
        """One watchdog pass at ``now`` [ns]: ``(timed-out segments, segments holding a stale desired)``."""
        settings, desired = self.settings, self.desired
        with self.lock:
            desired.poll()  # also while no measurement arrives: every sample is counted
            for s in self.segments:
                if not self.timed_out[s] and self.measured[s].age_s(now) > settings.measured_timeout_s:
                    self.timed_out[s] = True
                    self.svc.stats.count("events", "measured_timeout")
                    self.svc.log.warning("segment %d: no fresh measurement for %.0f ms: commands stopped",
                                         s, settings.measured_timeout_s * 1e3)
                if not self.timed_out[s] and not self.stale_desired[s] and desired[s].latest is not None \
                        and desired[s].stamp_age_s(now) > settings.desired_timeout_s:
                    self.stale_desired[s] = True  # also between measurements
            stale = [s for s in self.segments if self.timed_out[s]]
            holding = [s for s in self.segments if self.stale_desired[s] and not self.timed_out[s]]
        return stale, holding


def _status(stale: list[int], holding: list[int]) -> str:
    """The service status: ``ok``, or the timed-out and holding segments."""
    status = []
    if stale:
        status.append(f"measured_timeout:{keys.compact_segments(stale)}")
    if holding:
        status.append(f"holding:stale_desired:{keys.compact_segments(holding)}")
    return " ".join(status) or "ok"


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the controller (Sec. V) for the segments of ``settings`` until stopped."""
    segments = settings.segment_indices(len(robot.segments))
    ts = settings.sample_time_for(robot)
    with Service("controller", robot, settings, segments) as svc:
        loop = _Loop(svc, robot, settings, segments, ts)
        # At most one step per fifth of a sample and segment: a flood of measurements on one segment
        # costs a queue append per message, not a validation and a control step.
        loop.measured = svc.subscribe_segments("measured", segments, on_message=loop.on_measured, latest_only=True,
                                               joints=lambda s: robot.segments[s].n, min_interval_s=ts / 5,
                                               max_age_s=settings.measured_max_age_samples * ts)
        svc.declare_alive()
        svc.make_realtime()  # the watchdog takes the loop's lock and the GIL (see Service.make_realtime)
        poll = min(settings.measured_timeout_s / 4, 0.05)
        while not svc.stop.wait(poll):  # the watchdog
            svc.stats.status = _status(*loop.watch(time.time_ns()))
    return 0
