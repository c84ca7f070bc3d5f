"""Node health for the bridge: heartbeats, the silent set, the start-up grace and bus health.

Rules (documented in docs/bridge.md; the bridge calls :meth:`NodeMonitor.tick` every sample):

- a node without heartbeat for ``1.5 * heartbeat_period_s`` is *silent*: counted
  ``node_silent``, logged ``node S<s>J<j> silent: no heartbeat for <ms> ms (judged <ms> ms
  after the check before)`` (a check later than a sample says the bridge stood still); its segment
  publishes no ``measured`` until it is back (``node S<s>J<j> back``);
- the monitor starts at its first tick (:meth:`NodeMonitor.start`: when the bridge's bus is up
  and the bridge begins to judge). A node never heard from gets a start-up grace from then of
  :data:`STARTUP_GRACE_PERIODS` heartbeat periods, at least :data:`STARTUP_GRACE_S`: a node
  sends its first heartbeat at most one period after it is up, and the rest allows for a
  process still starting. A heartbeat heard before the start counts as heard at the start: it
  says the node is there, not how long it has been silent, since nobody was judging yet;
- time the monitor did not watch is no node's silence. With ``tick_period_s`` (the bridge's
  sample time), a tick more than :data:`STALL_TICKS` tick periods after the one before means
  the bridge itself stood still (a busy machine); every node's last heartbeat and the start-up
  grace move on by the time beyond that, counted ``monitor_stalled``. A node that really went
  silent is reported 1.5 heartbeat periods of watched time after its last heartbeat. Measured
  (issue 13): in a first ``clarke demo`` (empty bytecode cache), while the other services still
  compiled their modules, the whole bridge process, its simulated nodes included, stood still
  for 290-340 ms, twice, and the first tick after each pause judged every node silent (20
  errors, and 20 ``back`` 30 ms later, each time);
- a failed send marks the bus down (logged and counted ``bus_down`` once, ``send_failed``
  every time); the next good send marks it back (``bus back``, ``bus_recovered``).

Times are explicit arguments (monotonic seconds), so the rules can be driven without clocks.
The monitor has no lock of its own: the bridge calls it under its lock.
"""

from __future__ import annotations

from collections.abc import Iterable

#: The start-up grace of a node never heard from, in heartbeat periods ...
STARTUP_GRACE_PERIODS = 3.0
#: ... and at least this long [s].
STARTUP_GRACE_S = 2.0
#: A tick later than this many tick periods after the one before: the monitor stood still.
#: Issue 13's pauses were 29-34 periods; at 2 periods the emulated VM's frequent hiccups of a few
#: periods each moved the heartbeats on so often that a silenced node was reported 5.9 s after
#: its last heartbeat instead of within 4.2 s (CI, issue 12's stop): only real stalls count.
STALL_TICKS = 5.0


def grace_for_period(heartbeat_period_s: float) -> float:
    """The start-up grace [s] of a node never heard from, for nodes with heartbeat period ``heartbeat_period_s``."""
    return max(STARTUP_GRACE_S, STARTUP_GRACE_PERIODS * heartbeat_period_s)

Node = tuple[int, int]


class NodeMonitor:
    """Heartbeats and the silent set of the nodes ``(segment, joint)``; bus up or down."""

    def __init__(self, nodes: Iterable[Node], heartbeat_period_s: float, stats, log,
                 startup_grace_s: float | None = None, tick_period_s: float | None = None):
        """``startup_grace_s``: default :func:`grace_for_period` of the heartbeat period.
        ``tick_period_s``: how often :meth:`tick` runs; given, pauses of the caller are not counted
        as silence (see the module's rules)."""
        self.heartbeat_s: dict[Node, float | None] = {node: None for node in nodes}
        self.silent: set[Node] = set()
        self.limit_s = 1.5 * heartbeat_period_s
        self.startup_grace_s = grace_for_period(heartbeat_period_s) if startup_grace_s is None else startup_grace_s
        self.started_s: float | None = None
        self.tick_period_s = tick_period_s
        self.last_tick_s: float | None = None
        self.tick_gap_s = 0.0       # from the check before to the latest (0: the first check)
        self.bus_down = False
        self.stats, self.log = stats, log

    # ------------------------------------------------------------ heartbeats
    def heard(self, node: Node, now_s: float) -> None:
        """A heartbeat of ``node`` at ``now_s``; nodes not monitored are ignored."""
        if node in self.heartbeat_s:
            self.heartbeat_s[node] = now_s

    def start(self, now_s: float) -> None:
        """Start judging, and the start-up grace (the first tick does it, when the bus is up).

        Heartbeats heard before count as heard now (see the module's rules).
        """
        if self.started_s is None:
            self.started_s = now_s
            for node, seen in self.heartbeat_s.items():
                if seen is not None and seen < now_s:
                    self.heartbeat_s[node] = now_s

    def _unwatched(self, now_s: float, ticked_s: float) -> None:
        """Move every last heartbeat and the grace on by the time since the last tick (``ticked_s``)
        beyond :data:`STALL_TICKS` tick periods (with ``tick_period_s``)."""
        last, self.last_tick_s = self.last_tick_s, ticked_s
        self.tick_gap_s = 0.0 if last is None else ticked_s - last
        if self.tick_period_s is None or last is None:
            return
        unwatched = ticked_s - last - STALL_TICKS * self.tick_period_s
        if unwatched <= 0:
            return
        self.stats.count("events", "monitor_stalled")
        self.started_s += unwatched
        for node, seen in self.heartbeat_s.items():
            if seen is not None:
                self.heartbeat_s[node] = min(seen + unwatched, now_s)

    def tick(self, now_s: float, ticked_s: float | None = None) -> None:
        """Detect nodes gone silent and nodes back at ``now_s``; runs every sample.

        ``ticked_s``: when the caller ticked, if ``now_s`` is another time (the bus time the
        bridge's receive thread has reached); pauses are measured between those.
        """
        self.start(now_s)
        self._unwatched(now_s, now_s if ticked_s is None else ticked_s)
        limit = self.limit_s
        for node, seen in self.heartbeat_s.items():
            silent = seen is None or now_s - seen > limit
            # A node never heard from gets the start-up grace.
            if silent and node not in self.silent and (seen is not None or now_s - self.started_s > self.startup_grace_s):
                self.silent.add(node)
                self.stats.count("events", "node_silent")
                self.log.error("node S%dJ%d silent: no heartbeat for %.0f ms (judged %.0f ms after the check "
                               "before)", node[0], node[1], limit * 1e3, self.tick_gap_s * 1e3,
                               extra={"log_kind": node})   # rate-limited per node: each one is named
            elif not silent and node in self.silent:
                self.silent.discard(node)
                self.log.warning("node S%dJ%d back", *node, extra={"log_kind": node})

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
