"""The Zenoh floor measurement of ``clarke bench-net`` between two real processes via a real router."""

from __future__ import annotations

import pytest

from offline.bench_floor import delivery_cost

pytestmark = pytest.mark.integration


def test_delivery_cost_counts_the_messages_it_delivers_and_prices_each(net):
    cost = delivery_cost(net.endpoint, rate_hz=100.0, keys=4, seconds=1.5)
    print(f"zenoh floor: {cost['deliver_us']:.1f} us per delivered message, {cost['put_us']:.1f} us per put, "
          f"{cost['messages_per_s']:.0f} messages/s")
    # 4 keys at 100 Hz: about 400 a second arrive (the put loop sleeps to an absolute schedule)
    assert 200 <= cost["messages_per_s"] <= 440
    assert cost["deliver_us"] > 0 and cost["put_us"] > 0
