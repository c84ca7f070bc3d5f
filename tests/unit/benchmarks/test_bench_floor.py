"""The CPU accounting of ``clarke bench-net`` (benchmarks/bench_floor.py, benchmarks/bench_net.py): pure arithmetic."""

from __future__ import annotations

import pytest

from benchmarks.bench_floor import account, zenoh_counts
from benchmarks.bench_net import cpu_accounting

COST = {"deliver_us": 50.0, "put_us": 40.0}


def test_zenoh_counts_take_every_delivered_message_and_every_put_but_inferred_losses():
    stats = {"received": {"measured": 10, "desired": 5}, "rejected": {"stale": 2},
             "dropped": {"superseded:measured": 3, "lost:measured": 7}, "published": {"command": 9, "stats": 1}}
    assert zenoh_counts(stats) == (20, 10)
    assert zenoh_counts({}) == (0, 0)


def test_the_floor_is_deliveries_and_puts_at_their_cost_and_the_rest_is_what_remains():
    a = account(12.0, delivered_per_s=800.0, put_per_s=400.0, cost=COST)
    # 800 x 50 us + 400 x 40 us = 56 ms of CPU a second = 5.6 % of a core
    assert a["zenoh_floor_pct"] == pytest.approx(5.6)
    assert a["rest_pct"] == pytest.approx(6.4)


def test_cpu_accounting_leaves_the_simulated_bus_out_and_sums_the_services():
    row = {"cpu_pct": {"controller": 10.0, "bridge": 20.0, "actuator-sim (in the bridge)": 8.0, "router": 1.0},
           "zenoh_per_s": {"controller": {"delivered": 800.0, "put": 400.0},
                           "bridge": {"delivered": 400.0, "put": 400.0}}}
    out = cpu_accounting(row, COST)
    assert set(out) == {"controller", "bridge", "router", "services"}
    assert out["router"]["zenoh_floor_pct"] == 0.0 and out["router"]["rest_pct"] == 1.0
    assert out["services"]["cpu_pct"] == pytest.approx(31.0)
    assert out["services"]["zenoh_floor_pct"] == pytest.approx(5.6 + 3.6)


def test_a_profile_is_summarized_by_the_innermost_project_frame_and_the_innermost_frame():
    from benchmarks.profile_chain import summarize

    raw = ("run (/x/services/controller.py:10);step (/x/common/control.py:150);eig (/v/site-packages/numpy/a.py:3) 6\n"
           "run (/x/services/controller.py:12);put (/v/site-packages/zenoh/p.py:1) 3\n"
           "poll (/v/site-packages/zenoh/q.py:9) 1\n")
    s = summarize(raw)
    assert s["samples"] == 10
    assert s["project_leaf"] == [("step (/x/common/control.py)", 60.0), ("run (/x/services/controller.py)", 30.0),
                                 ("(no project frame)", 10.0)]
    assert s["leaf"][0] == ("eig (/v/site-packages/numpy/a.py)", 60.0)


def test_the_segments_split_into_contiguous_groups_for_several_controllers():
    from benchmarks.bench_net import _split
    assert _split(range(8), 2) == [[0, 1, 2, 3], [4, 5, 6, 7]]
    assert _split(range(5), 2) == [[0, 1, 2], [3, 4]]
    assert _split(range(3), 3) == [[0], [1], [2]]
    assert _split(range(1), 2) == [[0]]
