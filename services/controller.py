"""Controller service: ``desired`` and ``measured`` in, ``command`` out, per segment (Sec. V).

Hosts each segment's controller component (:mod:`common.components`: the paper's P controller
with pre-compensation by default, ``pd``, or a lab's ``module:Class`` named in the robot file or
by ``controller_component``) and steps it once per fresh ``measured`` message, with the latest
``desired``, through :func:`common.components.step_command`, as ``clarke simulate`` does. Rules
that keep the robot safe when a neighbour fails:

- with ``controller_delay_compensation = "predict"`` (default) the measurement is moved forward
  from its stamp to the moment of the step with the PT1 model and the commands sent meanwhile
  (:class:`common.control.DelayCompensator`): the loop then keeps its damping when
  measurements arrive late (issue 12: at Table I's ``k_p`` the uncompensated loop rings from
  about 15 ms of delay and diverges at 25 ms, see tests/unit/common/test_delay_compensation.py);
- ``measured`` older than ``measured_max_age_samples`` sample times (stamp to the moment it is
  used; default 3) is rejected as ``stale``: the loop never closes on an old position;
- no ``desired`` yet: no command (the bridge holds);
- every command names its inputs: ``desired_seq`` and ``measured_seq`` are the ``seq`` of the
  ``desired`` and ``measured`` messages it was computed from (issue 21, docs/protocol.md);
- ``desired`` whose stamp is older than ``desired_timeout_s`` when it is used: hold its
  position, without feed-forward of a velocity that is no longer being followed; counted
  ``desired_stale_hold`` and reported as ``holding:stale_desired:<segments>``;
- no fresh ``measured`` for ``measured_timeout_s``: stop commanding, report
  ``measured_timeout:<segments>``, and start afresh (the component's ``reset()``) when
  measurements return;
- a component whose step raises, returns NaN/Inf or not two numbers, or takes longer than
  ``component_budget_s`` (default half a sample time) gives no command for that step: the
  segment holds (the bridge holds its last target), the service runs on. Counted as the events
  ``component_error`` and ``component_error:<kind>``, logged once per segment and kind with a
  count (:mod:`services.log_limit`), reported as ``component_error:<segments>:<component>`` while
  the segment's last step failed; the next step starts with ``reset()``. A step cannot be
  pre-empted (Python): a slow one is measured and its result discarded, and the measurement
  waits for it. Each component's step time is the latency ``component_step:<component>``.

Each segment's ``measured`` waits in its own bounded queue; the Zenoh callback takes the newest
acceptable one of each queue (older ones are dropped as ``superseded``) and steps at most once
per fifth of a sample time and segment (newer samples wait in the queue meanwhile), so a flood on
one segment costs a queue append per message. ``desired`` is polled there too.
"""

from __future__ import annotations

import threading
import time

from common import keys
from common.components import Desired, HostedController, build_controllers, desired as make_desired, step_command
from common.config import Settings
from common.control import DelayCompensator
from common.errors import ComponentError
from common.robot import RobotConfig

from .runtime import Service

ZERO = (0.0, 0.0)
_clock = time.perf_counter


class _Loop:
    """The per-segment state of the controller service and its two activities: step and watchdog."""

    def __init__(self, svc: Service, robot: RobotConfig, settings: Settings, segments: list[int], ts: float,
                 hosted: dict[int, HostedController], clock=time.time_ns):
        self.svc, self.settings, self.segments = svc, settings, segments
        self.hosted = hosted
        self.latency_key = {s: f"component_step:{hosted[s].name}" for s in segments}
        self.budget_s = settings.component_budget_for(robot)
        self.failed: dict[int, str | None] = {s: None for s in segments}   # the kind of the last step's failure
        self.clock = clock
        self.latency = svc.stats.latency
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
            restart = self.timed_out[s]
            if restart:
                self.timed_out[s] = False
                if self.predictor is not None:
                    self.predictor[s].reset()
                svc.log.info("segment %d: measurements %s: commanding", s,
                             "resumed" if svc.stats.events.get("measured_timeout") else "arrived")
            now_s = self.clock() * 1e-9
            if self.predictor is not None:
                measured_pos = self.predictor[s].predict_one(msg["position"], msg["stamp"] * 1e-9, now_s)
            else:
                measured_pos = msg["position"]
            self.stale_desired[s] = desired[s].stamp_age_s(now) > self.settings.desired_timeout_s
            if self.stale_desired[s]:
                svc.stats.count("events", "desired_stale_hold")
                want = make_desired(d["position"], ZERO, ZERO)
            else:
                want = make_desired(d["position"], d["velocity"], d["acceleration"])
            u = self.step(s, want, measured_pos, now_s, restart or self.failed[s] is not None)
            if u is None:
                return                      # no command: the segment holds
            self.out[s].put(position=u, desired_seq=d["seq"], measured_seq=msg["seq"])
            if self.predictor is not None:
                self.predictor[s].record(now_s, u)
        svc.stats.latency("measured_to_command", (time.time_ns() - msg["stamp"]) * 1e-9)

    def step(self, s: int, desired: Desired, measured, t: float, reset: bool) -> tuple[float, float] | None:
        """Segment ``s``'s component at ``t`` [s] (after its ``reset()`` if ``reset``), contained: the
        command, or None when the step failed or overran the budget (counted, logged, in the status)."""
        hosted = self.hosted[s]
        t0 = _clock()
        try:
            if reset:
                try:
                    hosted.component.reset()
                except Exception as exc:  # noqa: BLE001 -- contained like a failing step
                    raise ComponentError("raised", f"segment {s}: controller {hosted.name!r} reset() raised "
                                                   f"{type(exc).__name__}: {exc}") from exc
                t0 = _clock()
            u = step_command(hosted, desired, measured, t)
        except ComponentError as exc:
            took = _clock() - t0
            self.latency(self.latency_key[s], took)
            return self._failed(s, exc.kind, exc.detail)
        took = _clock() - t0
        self.latency(self.latency_key[s], took)
        if took > self.budget_s:
            return self._failed(s, "too_slow", f"segment {s}: controller {hosted.name!r} took {took * 1e3:.3g} ms, "
                                               f"over its budget of {self.budget_s * 1e3:.3g} ms")
        if self.failed[s] is not None:
            self.failed[s] = None
        return u

    def _failed(self, s: int, kind: str, detail: str) -> None:
        self.failed[s] = kind
        stats = self.svc.stats
        stats.count("events", "component_error")
        stats.count("events", f"component_error:{kind}")
        self.svc.log.warning("%s: no command, the segment holds (%s)", detail, kind,
                             extra={"log_kind": ("component_error", s, kind)})
        return None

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

    def component_errors(self) -> dict[str, list[int]]:
        """The segments whose last step failed, by component name."""
        out: dict[str, list[int]] = {}
        for s in self.segments:
            if self.failed[s] is not None and not self.timed_out[s]:
                out.setdefault(self.hosted[s].name, []).append(s)
        return out


def _status(stale: list[int], holding: list[int], component_errors: dict[str, list[int]] | None = None) -> str:
    """The service status: ``ok``, or the timed-out, holding and failing segments
    (``component_error:<segments>:<component>`` per component)."""
    status = []
    if stale:
        status.append(f"measured_timeout:{keys.compact_segments(stale)}")
    if holding:
        status.append(f"holding:stale_desired:{keys.compact_segments(holding)}")
    for name, segs in sorted((component_errors or {}).items()):
        status.append(f"component_error:{keys.compact_segments(segs)}:{name}")
    return " ".join(status) or "ok"


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the controller (Sec. V) for the segments of ``settings`` until stopped."""
    segments = settings.segment_indices(len(robot.segments))
    ts = settings.sample_time_for(robot)
    # Built and checked before the session opens: a bad component is one line and exit 2.
    hosted = build_controllers(robot, segments, ts, settings.controller_component or None)
    with Service("controller", robot, settings, segments) as svc:
        loop = _Loop(svc, robot, settings, segments, ts, hosted)
        svc.stats.detail["controllers"] = {str(s): h.name for s, h in hosted.items()}
        # At most one step per fifth of a sample and segment: a flood of measurements on one segment
        # costs a queue append per message, not a validation and a control step.
        loop.measured = svc.subscribe_segments("measured", segments, on_message=loop.on_measured, latest_only=True,
                                               joints=lambda s: robot.segments[s].n, min_interval_s=ts / 5,
                                               max_age_s=settings.measured_max_age_samples * ts)
        svc.declare_alive()
        svc.make_realtime()  # the watchdog takes the loop's lock and the GIL (see Service.make_realtime)
        poll = min(settings.measured_timeout_s / 4, 0.05)
        while not svc.stop.wait(poll):  # the watchdog
            stale, holding = loop.watch(time.time_ns())
            svc.stats.status = _status(stale, holding, loop.component_errors())
    return 0
