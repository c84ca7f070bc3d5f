"""robot_bridge.node_monitor: heartbeats, silent nodes, start-up grace and bus health, with explicit times."""

import logging

import pytest

from robot_bridge.node_monitor import STARTUP_GRACE_S, NodeMonitor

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
    assert "node S0J0 silent: no heartbeat for 150 ms" in caplog.text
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
