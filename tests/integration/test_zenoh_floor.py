"""The Zenoh floor measurement of ``clarke bench-net`` between two real processes via a real router."""

from __future__ import annotations

import pytest

from benchmarks.bench_floor import delivery_cost

pytestmark = pytest.mark.integration


def test_delivery_cost_counts_the_messages_it_delivers_and_prices_each(net):
    cost = delivery_cost(net.endpoint, rate_hz=100.0, keys=4, seconds=1.5)
    print(f"zenoh floor: {cost['deliver_us']:.1f} us per delivered message, {cost['put_us']:.1f} us per put, "
          f"{cost['messages_per_s']:.0f} messages/s")
    # 4 keys at 100 Hz: about 400 a second arrive (the put loop sleeps to an absolute schedule)
    assert 200 <= cost["messages_per_s"] <= 440
    assert cost["deliver_us"] > 0 and cost["put_us"] > 0


def test_the_lean_chain_carries_the_chains_traffic_and_times_sense_to_frame(net):
    from benchmarks.bench_lean_chain import lean_chain
    row = lean_chain(segments=2, sample_time_s=0.01, feedback_samples=2, seconds=2.0, endpoint=net.endpoint)
    print(row)
    roles = row["roles"]
    # 2 segments at 100 Hz: 200 desired/s, measured every second sample: 100/s, one command per measured
    assert 150 <= roles["trajectory"]["put_per_s"] <= 210
    assert 70 <= roles["bridge"]["put_per_s"] <= 110
    assert 0.6 * roles["bridge"]["put_per_s"] <= roles["controller"]["put_per_s"] <= roles["bridge"]["put_per_s"] + 5
    assert roles["controller"]["delivered_per_s"] >= 0.8 * (roles["trajectory"]["put_per_s"] + roles["bridge"]["put_per_s"])
    assert roles["bridge"]["delivered_per_s"] >= 0.6 * roles["bridge"]["put_per_s"]
    s2f = row["sense_to_frame_us"]
    assert s2f["count"] >= 100 and 0 < s2f["p50"] <= s2f["p99"] < 1e6
    assert row["services_cpu_pct"] == sum(r["cpu_pct"] for r in roles.values()) > 0
