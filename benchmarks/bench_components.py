"""What the controller plugin path costs per step (issue 21: at most 2 us over the direct call).

Three timings of one segment's step, the paper's P controller, on the same inputs:

- ``direct``: :meth:`common.control.ClarkeController.step_one`, the controller service's call
  before components;
- ``step_command``: the component through :func:`common.components.step_command` with its
  :class:`~common.components.Desired` built per step (:func:`~common.components.desired`), as ``clarke simulate`` calls it;
- ``service``: the controller service's contained step, ``services.controller._Loop.step``
  (the same plus the two clock reads, the budget check and the step-time sample in the stats).

The overhead is ``service - direct``. Each figure is the best of ``repeat`` runs of ``steps``
steps (the least disturbed run), in microseconds per step.
"""

from __future__ import annotations

import logging
import time


class _Inputs(dict):
    def poll(self):
        pass


class _Service:
    """The parts of services.runtime.Service that _Loop touches, without a session."""

    def __init__(self, segments):
        from services.stats import Stats

        self.stats = Stats()
        self.log = logging.LoggerAdapter(logging.getLogger("clarke.bench"), {})
        self._segments = segments

    def publisher(self, key, kind):
        return None

    def subscribe_segments(self, kind, segments, **kwargs):
        return _Inputs()


def _best_per_step(fn, steps: int, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn(steps)
        best = min(best, time.perf_counter() - t)
    return best / steps * 1e6


def plugin_overhead(steps: int = 20_000, repeat: int = 7) -> dict[str, float]:
    """Microseconds per step: ``direct``, ``step_command``, ``service`` and ``overhead_us`` (service - direct)."""
    from common.components import build_controllers, desired, step_command
    from common.config import Settings
    from common.control import ClarkeController
    from common.robot import paper_demo
    from services.controller import _Loop

    robot = paper_demo(1)
    fw = robot.framework
    d, v, a, m = (0.004, -0.002), (0.003, 0.001), (0.0005, -0.0002), (0.0039, -0.0021)
    law = ClarkeController(fw.k_p, robot.plant.time_constant_s, fw.sample_time_s)
    hosted = build_controllers(robot, [0], fw.sample_time_s)
    loop = _Loop(_Service([0]), robot, Settings(), [0], fw.sample_time_s, hosted)

    def direct(n):
        one = law.step_one
        for _ in range(n):
            one(d, v, a, m)

    def via_step_command(n):
        h = hosted[0]
        for k in range(n):
            step_command(h, desired(d, v, a), m, k * 0.01)

    def via_service(n):
        step = loop.step
        for k in range(n):
            step(0, desired(d, v, a), m, k * 0.01, False)

    out = {"direct": _best_per_step(direct, steps, repeat),
           "step_command": _best_per_step(via_step_command, steps, repeat),
           "service": _best_per_step(via_service, steps, repeat)}
    out["overhead_us"] = out["service"] - out["direct"]
    return out


def main() -> None:
    """Print the figures (``python -m benchmarks.bench_components``)."""
    figures = plugin_overhead()
    for name in ("direct", "step_command", "service", "overhead_us"):
        print(f"{name:<14} {figures[name]:8.3f} us/step")


if __name__ == "__main__":
    main()
