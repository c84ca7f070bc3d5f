"""Node health for the bridge: heartbeats, the silent set, the start-up grace and bus health.

Rules (documented in docs/bridge.md; the bridge calls :meth:`NodeMonitor.tick` every sample):

- a node without heartbeat for ``1.5 * heartbeat_period_s`` is *silent*: counted
  ``node_silent``, logged ``node S<s>J<j> silent: no heartbeat for <ms> ms``; its segment
  publishes no ``measured`` until it is back (``node S<s>J<j> back``);
- a node never heard from gets a start-up grace of :data:`STARTUP_GRACE_S`, counted from the
  first tick (when the bus is up);
- a failed send marks the bus down (logged and counted ``bus_down`` once, ``send_failed``
  every time); the next good send marks it back (``bus back``, ``bus_recovered``).

Times are explicit arguments (monotonic seconds), so the rules can be driven without clocks.
The monitor has no lock of its own: the bridge calls it under its lock.
"""

from __future__ import annotations

from collections.abc import Iterable

STARTUP_GRACE_S = 2.0

Node = tuple[int, int]


class NodeMonitor:
    """Heartbeats and the silent set of the nodes ``(segment, joint)``; bus up or down."""

    def __init__(self, nodes: Iterable[Node], heartbeat_period_s: float, stats, log,
                 startup_grace_s: float = STARTUP_GRACE_S):
        self.heartbeat_s: dict[Node, float | None] = {node: None for node in nodes}
        self.silent: set[Node] = set()
        self.limit_s = 1.5 * heartbeat_period_s
        self.startup_grace_s = startup_grace_s
        self.started_s: float | None = None
        self.bus_down = False
        self.stats, self.log = stats, log

    # ------------------------------------------------------------ heartbeats
    def heard(self, node: Node, now_s: float) -> None:
        """A heartbeat of ``node`` at ``now_s``; nodes not monitored are ignored."""
        if node in self.heartbeat_s:
            self.heartbeat_s[node] = now_s

    def start(self, now_s: float) -> None:
        """Start the start-up grace (the first tick does it, when the bus is up)."""
        if self.started_s is None:
            self.started_s = now_s

    def tick(self, now_s: float) -> None:
        """Detect nodes gone silent and nodes back; runs every sample."""
        self.start(now_s)
        limit = self.limit_s
        for node, seen in self.heartbeat_s.items():
            silent = seen is None or now_s - seen > limit
            # A node never heard from gets the start-up grace.
            if silent and node not in self.silent and (seen is not None or now_s - self.started_s > self.startup_grace_s):
                self.silent.add(node)
                self.stats.count("events", "node_silent")
                self.log.error("node S%dJ%d silent: no heartbeat for %.0f ms", node[0], node[1], limit * 1e3)
            elif not silent and node in self.silent:
                self.silent.discard(node)
                self.log.warning("node S%dJ%d back", *node)

    def segment_silent(self, segment: int) -> bool:
        """Whether any node of ``segment`` is silent."""
        return any(node[0] == segment for node in self.silent)

    def silent_names(self) -> list[str]:
        """The silent nodes as ``S<s>J<j>``, sorted."""
        return [f"S{s}J{j}" for s, j in sorted(self.silent)]

    # ------------------------------------------------------------ bus health
    def bus_failed(self, exc: Exception) -> None:
        """A send failed: the bus is down (logged and counted once per outage)."""
        if not self.bus_down:
            self.log.error("bridge: bus error, commands are not reaching the actuators: %s", exc)
            self.stats.count("events", "bus_down")
        self.bus_down = True
        self.stats.count("events", "send_failed")

    def bus_ok(self) -> None:
        """A send succeeded: the bus is back if it was down."""
        if self.bus_down:
            self.log.warning("bridge: bus back")
            self.stats.count("events", "bus_recovered")
            self.bus_down = False

    def status(self) -> list[str]:
        """The monitor's part of the bridge status: ``silent:<nodes>``, ``bus_down``."""
        status = []
        if self.silent:
            status.append("silent:" + "_".join(self.silent_names()))
        if self.bus_down:
            status.append("bus_down")
        return status
