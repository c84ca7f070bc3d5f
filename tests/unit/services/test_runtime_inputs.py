"""SegmentInputs' queues and drains, driven through Zenoh's callback by an in-process stand-in service."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

from common import schema
from services.runtime import Inbound, SegmentInputs, Stats

KEY = "clarke/demo/0/measured"


class StandInService:
    """What SegmentInputs and Inbound use of a Service; subscribers are recorded, not declared."""

    name = "stand-in"
    max_age_ns = int(10e9)
    max_future_ns = int(1e9)

    def __init__(self):
        self.stats = Stats()
        self.stop = threading.Event()
        self.callbacks = {}
        self.session = SimpleNamespace(declare_subscriber=self._declare)
        self.rejections = []

    def _declare(self, key, callback):
        self.callbacks[key] = callback
        return key

    def reject(self, key, exc, table="rejected"):
        self.stats.count(table, exc.reason)
        self.rejections.append(exc.reason)

    def make_realtime(self):
        pass

    def log_exception_limited(self, what):
        raise AssertionError(f"unexpected exception {what}")


def sample(seq: int) -> SimpleNamespace:
    payload = schema.encode("measured", seq, time.time_ns(), position=[0.001 * seq, 0.0], joints=[0.0] * 5)
    return SimpleNamespace(key_expr=KEY, payload=SimpleNamespace(to_bytes=lambda: payload))


def event_input(svc, min_interval_s):
    delivered = []
    inbound = Inbound(svc, KEY, "measured", 0, 5)
    inputs = SegmentInputs(svc, "measured", {0: inbound}, poll=False, latest_only=True,
                           on_message=lambda s, msg, now: delivered.append((msg["seq"], time.monotonic())),
                           min_interval_s=min_interval_s)
    return inputs, delivered


def test_a_sample_held_back_by_the_minimum_interval_is_delivered_when_the_interval_ends():
    svc = StandInService()
    try:
        _, delivered = event_input(svc, min_interval_s=0.05)
        t0 = time.monotonic()
        svc.callbacks[KEY](sample(0))
        svc.callbacks[KEY](sample(1))  # within the interval: waits, and no sample follows it
        assert [seq for seq, _ in delivered] == [0]
        deadline = time.monotonic() + 2.0
        while len(delivered) < 2 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert [seq for seq, _ in delivered] == [0, 1], "the last sample of a burst was never delivered"
        assert delivered[1][1] - t0 >= 0.05 - 1e-3, "delivered before its interval ended"
        assert svc.stats.received == {"measured": 2}
    finally:
        svc.stop.set()


def test_a_burst_within_the_interval_delivers_only_its_newest_sample_and_counts_the_rest():
    svc = StandInService()
    try:
        _, delivered = event_input(svc, min_interval_s=0.05)
        for seq in range(10):
            svc.callbacks[KEY](sample(seq))
        deadline = time.monotonic() + 2.0
        while len(delivered) < 2 and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(0.1)
        assert [seq for seq, _ in delivered] == [0, 9]
        assert svc.stats.received == {"measured": 2}
        assert svc.stats.dropped == {"superseded:measured": 8}
    finally:
        svc.stop.set()


def test_without_an_interval_no_timer_thread_is_started():
    svc = StandInService()
    before = threading.active_count()
    try:
        _, delivered = event_input(svc, min_interval_s=0.0)
        assert threading.active_count() == before
        svc.callbacks[KEY](sample(0))
        svc.callbacks[KEY](sample(1))
        assert [seq for seq, _ in delivered] == [0, 1]
    finally:
        svc.stop.set()


def test_the_signal_handler_sets_stop_even_while_the_main_thread_holds_the_events_lock():
    """A signal that lands inside ``stop.wait()`` (the Event's lock held by the same thread) must not
    deadlock: in CI a trajectory service and a flooded controller hung after SIGTERM until killed."""
    import logging
    import signal
    import threading
    from types import SimpleNamespace

    from services.runtime import Service

    fake = SimpleNamespace(name="test", log=logging.getLogger("test"), stop=threading.Event())
    with fake.stop._cond:                        # where Event.wait holds it when the signal arrives
        done = threading.Event()
        caller = threading.Thread(target=lambda: (Service._on_signal(fake, signal.SIGTERM, None), done.set()))
        caller.start()
        assert done.wait(2.0), "the handler blocked on the Event's lock"
        assert not fake.stop.is_set()            # set once the lock is free, not before
    assert fake.stop.wait(2.0)
