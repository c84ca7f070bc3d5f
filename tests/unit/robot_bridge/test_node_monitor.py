"""robot_bridge.node_monitor: heartbeats, silent nodes, start-up grace and bus health, with explicit times."""

import logging

import pytest

from robot_bridge.node_monitor import STALL_TICKS, STARTUP_GRACE_PERIODS, STARTUP_GRACE_S, NodeMonitor, grace_for_period

HB = 0.1   # heartbeat period [s]; silent after 1.5 * HB


class Stats:
    def __init__(self):
        self.counts = {}

    def count(self, group, name):
        self.counts[group, name] = self.counts.get((group, name), 0) + 1


@pytest.fixture
def mon():
    return NodeMonitor([(0, 0), (0, 1), (1, 0)], HB, Stats(), logging.getLogger("test.node_monitor"))


def test_never_heard_nodes_get_the_startup_grace_from_the_first_tick(mon, caplog):
    mon.tick(100.0)
    assert mon.started_s == 100.0
    mon.tick(100.0 + STARTUP_GRACE_S)                  # within the grace
    assert not mon.silent and mon.status() == []
    with caplog.at_level(logging.ERROR):
        mon.tick(100.0 + STARTUP_GRACE_S + 0.01)
    assert mon.silent == {(0, 0), (0, 1), (1, 0)}
    assert mon.stats.counts["events", "node_silent"] == 3
    assert "node S0J0 silent: no heartbeat for 150 ms (judged 10 ms after the check before)" in caplog.text
    assert mon.status() == ["silent:S0J0_S0J1_S1J0"]
    assert mon.silent_names() == ["S0J0", "S0J1", "S1J0"]


def test_silent_after_one_and_a_half_periods_and_back(mon, caplog):
    mon.tick(0.0)
    for node in mon.heartbeat_s:
        mon.heard(node, 0.0)
    mon.heard((7, 7), 0.0)                                # not monitored: ignored
    assert (7, 7) not in mon.heartbeat_s
    mon.heard((0, 0), 0.1)
    mon.heard((1, 0), 0.1)
    mon.tick(0.15)                                        # (0, 1): 150 ms, at the limit: not yet
    assert not mon.silent
    mon.tick(0.16)
    assert mon.silent == {(0, 1)}
    assert mon.segment_silent(0) and not mon.segment_silent(1)
    mon.tick(0.17)                                        # counted once
    assert mon.stats.counts["events", "node_silent"] == 1
    mon.heard((0, 1), 0.2)
    with caplog.at_level(logging.WARNING):
        mon.tick(0.21)
    assert "node S0J1 back" in caplog.text
    assert not mon.silent and not mon.segment_silent(0)


def test_a_node_heard_once_has_no_grace(mon):
    mon.tick(0.0)
    mon.heard((1, 0), 0.0)
    mon.tick(0.2)
    assert mon.silent == {(1, 0)}


def test_bus_down_once_per_outage_and_back(mon, caplog):
    with caplog.at_level(logging.WARNING):
        mon.bus_failed(OSError("down"))
        mon.bus_failed(OSError("down"))
    assert mon.bus_down and mon.status() == ["bus_down"]
    assert mon.stats.counts["events", "bus_down"] == 1
    assert mon.stats.counts["events", "send_failed"] == 2
    assert caplog.text.count("bus error, commands are not reaching the actuators: down") == 1
    mon.bus_ok()
    mon.bus_ok()
    assert not mon.bus_down and mon.status() == []
    assert mon.stats.counts["events", "bus_recovered"] == 1
    assert caplog.text.count("bridge: bus back") == 1


def test_a_heartbeat_heard_before_the_first_tick_counts_from_it(caplog):
    """Issue 13's cold start: heartbeats received while the bridge was still starting (its first tick
    0.4 s later) are not 0.4 s old at that tick; the node is judged from the tick on (1.5 periods)."""
    mon = NodeMonitor([(0, 0), (0, 1)], HB, Stats(), logging.getLogger("test.node_monitor"))
    mon.heard((0, 0), 0.0)
    mon.heard((0, 1), 0.05)
    with caplog.at_level(logging.ERROR):
        mon.tick(0.4)                                     # first tick: nobody judged yet
        assert not mon.silent and "silent" not in caplog.text
        mon.heard((0, 1), 0.45)
        mon.tick(0.4 + 1.5 * HB)                          # at the limit, counted from the first tick
        assert not mon.silent
        mon.tick(0.4 + 1.5 * HB + 0.01)                   # (0, 0) sent nothing since: silent now
    assert mon.silent == {(0, 0)}
    assert mon.stats.counts["events", "node_silent"] == 1


def test_the_startup_grace_is_counted_in_heartbeat_periods():
    """Never heard from: not silent before 3 heartbeat periods after the first tick (at least 2 s)."""
    assert grace_for_period(0.1) == STARTUP_GRACE_S == 2.0
    assert grace_for_period(4.0) == STARTUP_GRACE_PERIODS * 4.0 == 12.0
    mon = NodeMonitor([(0, 0)], 4.0, Stats(), logging.getLogger("test.node_monitor"))   # e.g. time scale 40
    mon.tick(10.0)
    mon.tick(10.0 + 11.9)            # with a 2 s grace it would have been silent for 10 s already
    assert not mon.silent
    mon.tick(10.0 + 12.01)
    assert mon.silent == {(0, 0)}
    # A heartbeat after the first tick: judged by 1.5 periods from it, grace or not.
    late = NodeMonitor([(0, 0)], 4.0, Stats(), logging.getLogger("test.node_monitor"))
    late.tick(0.0)
    late.heard((0, 0), 1.0)
    late.tick(1.0 + 6.0)
    assert not late.silent
    late.tick(1.0 + 6.01)
    assert late.silent == {(0, 0)}


def test_a_pause_of_the_monitor_itself_is_no_silence(caplog):
    """Issue 13, measured in a first `clarke demo`: the whole bridge stood still for 340 ms; its next tick
    judged every node silent with their heartbeats still waiting to be read. With the tick period given,
    the pause is not counted: silent only after 1.5 heartbeat periods of watched time."""
    mon = NodeMonitor([(0, 0), (0, 1)], HB, Stats(), logging.getLogger("test.node_monitor"), tick_period_s=0.01)
    t = 0.0
    while t < 0.1 - 1e-9:                                  # ticking every 10 ms, heartbeats at 0.0 only
        mon.heard((0, 0), 0.0)
        mon.heard((0, 1), 0.0)
        mon.tick(t)
        t = round(t + 0.01, 6)
    with caplog.at_level(logging.ERROR):
        mon.tick(0.44)                                     # 340 ms since the last tick
    assert not mon.silent and "silent" not in caplog.text
    assert mon.stats.counts["events", "monitor_stalled"] == 1
    mon.heard((0, 1), 0.45)                                # (0, 1)'s heartbeat read after the pause
    # (0, 0): last heard at 0.0, moved on by 0.44 - 0.09 - STALL_TICKS * 0.01: silent 0.15 s after that
    shift = 0.44 - 0.09 - STALL_TICKS * 0.01
    for t in (0.45, 0.46, 0.47, 0.48, 0.49, 0.50, 0.51, 0.52):
        mon.heard((0, 1), t)
        mon.tick(t)
        assert mon.silent == ({(0, 0)} if t - shift > 0.15 + 1e-9 else set()), t
    assert mon.silent == {(0, 0)}


def test_without_a_tick_period_a_late_tick_judges_as_before():
    mon = NodeMonitor([(0, 0)], HB, Stats(), logging.getLogger("test.node_monitor"))
    mon.tick(0.0)
    mon.heard((0, 0), 0.0)
    mon.tick(0.44)
    assert mon.silent == {(0, 0)} and ("events", "monitor_stalled") not in mon.stats.counts


def test_the_pause_is_measured_on_the_tick_times_not_the_judging_times():
    """The bridge judges at the bus time its receive thread has reached (ticked_s = now): a backlog that
    shrinks makes the judging time jump, which is no pause of the monitor."""
    mon = NodeMonitor([(0, 0)], HB, Stats(), logging.getLogger("test.node_monitor"), tick_period_s=0.01)
    mon.tick(1.0 - 0.2, ticked_s=1.0)          # 200 ms behind
    mon.heard((0, 0), 0.85)
    mon.tick(1.01, ticked_s=1.01)              # caught up: judging time +210 ms, tick time +10 ms
    assert ("events", "monitor_stalled") not in mon.stats.counts
    mon.tick(1.02, ticked_s=1.02)
    assert mon.silent == {(0, 0)}              # 1.02 - 0.85 > 0.15: silent, nothing forgiven
