"""Exactly-once accounting of an input (services/inputs.py, common/admission.py), issue 26 finding 6.

A seeded publisher sends a stream of ``measured`` with consecutive seqs through the Zenoh
callback of :class:`SegmentInputs` (an in-process stand-in service): some messages are lost on
the way (never delivered), some are hostile (undecodable, stale, in the future, a wrong
version), the rest valid; the input's queue is small so that bursts overflow it. Per input:

    sent = received + rejected + superseded + queue_full + lost

exactly, and ``lost`` is the number of messages that were really not delivered (up to the
last accepted one, after which no gap can be seen). Before the fix a rejected, superseded
or dropped sample was counted once for what became of it and again as ``lost``.
"""

from __future__ import annotations

import random
import threading
import time
from types import SimpleNamespace

import msgpack
import pytest

from common import schema
from common.admission import Admission
from services.runtime import Inbound, SegmentInputs, Stats

KEY = "clarke/demo/0/measured"


class StandIn:
    """What SegmentInputs and Inbound use of a Service; subscribers are recorded, not declared."""

    name = "stand-in"
    max_age_ns = int(0.5e9)
    max_future_ns = int(0.05e9)

    def __init__(self):
        self.stats = Stats()
        self.stop = threading.Event()
        self.callbacks = {}
        self.session = SimpleNamespace(declare_subscriber=lambda key, cb: self.callbacks.setdefault(key, cb))

    def reject(self, key, exc, table="rejected"):
        self.stats.count(table, exc.reason)

    def make_realtime(self):
        pass

    def log_exception_limited(self, what):
        raise AssertionError(f"unexpected exception {what}")


def sample(payload: bytes, key: str = KEY) -> SimpleNamespace:
    return SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda: payload))


def message(rng: random.Random, seq: int, now: int) -> tuple[bytes, bool]:
    """The message of ``seq`` (stamped ``now``) and whether it is valid; about 40% are hostile."""
    good = {"v": 1, "seq": seq, "stamp": now, "position": [0.0, 0.0], "joints": [0.0] * 5}
    r = rng.random()
    if r < 0.1:
        return rng.randbytes(rng.randint(0, 30)), False           # unreadable: its seq unknown
    if r < 0.2:
        good["stamp"] = now - int(5e9)                             # stale
    elif r < 0.3:
        good["stamp"] = now + int(5e9)                             # in the future
    elif r < 0.4:
        good["v"] = 7                                              # wrong version
    else:
        return schema.encode("measured", seq, now, position=[0.0, 0.0], joints=[0.0] * 5), True
    return msgpack.packb(good, use_bin_type=True), False


def run_stream(seed: int, poll: bool, latest_only: bool, capacity: int, n: int = 3000):
    """Send ``n`` seqs; returns (stats snapshot, sent, really lost up to the last accepted seq)."""
    rng = random.Random(seed)
    svc = StandIn()
    inbound = Inbound(svc, KEY, "measured", 0, 5)
    inputs = SegmentInputs(svc, "measured", {0: inbound}, poll=poll, latest_only=latest_only,
                           capacity=capacity, on_message=None if poll else (lambda s, m, t: None))
    not_delivered = []
    now = 0
    for seq in range(n):
        now = max(now + 1, time.time_ns())                  # stamps strictly increasing
        last = seq == n - 1
        if not last and rng.random() < 0.05:
            not_delivered.append(seq)                       # lost on the way
            continue
        payload, _ = message(rng, seq, now) if not last else (
            schema.encode("measured", seq, now, position=[0.0, 0.0], joints=[0.0] * 5), True)
        svc.callbacks[KEY](sample(payload))
        if poll and (last or rng.random() < 0.15):
            inputs.poll()
    svc.stop.set()
    assert inbound.admission.last_seq == n - 1, "the last (valid) message was accepted"
    return svc.stats.snapshot(), n, len(not_delivered)


CASES = [("polled latest_only (controller desired)", True, True, 8),
         ("polled in order", True, False, 8),
         ("event input in order (encoder measured)", False, False, 16),
         ("event latest_only (controller measured)", False, True, 16)]


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("name,poll,latest_only,capacity", CASES, ids=[c[0] for c in CASES])
def test_every_sent_sample_is_counted_exactly_once_per_input(name, poll, latest_only, capacity, seed):
    """sent = received + rejected + superseded + queue_full + lost, and lost is what was not delivered."""
    snap, sent, really_lost = run_stream(seed, poll, latest_only, capacity)
    assert snap["dropped"].get("lost:measured", 0) == really_lost, \
        f"lost {snap['dropped'].get('lost:measured', 0)} counted, {really_lost} not delivered: " \
        f"{snap['dropped'].get('lost:measured', 0) - really_lost} counted twice"
    per_input = snap["inputs"]["measured"]
    assert sum(per_input.values()) == sent, per_input
    assert per_input["received"] == snap["received"]["measured"]
    assert per_input["rejected"] == sum(snap["rejected"].values())
    assert per_input.get("superseded", 0) == snap["dropped"].get("superseded:measured", 0)
    assert per_input.get("queue_full", 0) == snap["dropped"].get("queue_full:measured", 0)
    if poll:
        assert per_input.get("queue_full", 0) > 0, "the case does not overflow the queue: it tests less than it says"
    if poll and latest_only:
        assert per_input.get("superseded", 0) > 0


def test_a_sample_on_a_key_that_is_not_ours_is_counted_for_the_input_that_got_it():
    svc = StandIn()
    SegmentInputs(svc, "measured", {0: Inbound(svc, KEY, "measured", 0, 5)}, poll=True)
    svc.callbacks[KEY](sample(b"x", key="clarke/demo/**"))
    assert svc.stats.snapshot()["inputs"] == {"measured": {"rejected": 1}}


def test_a_late_sample_takes_back_the_loss_its_gap_counted_and_a_replay_does_not():
    adm = Admission()
    adm.commit(5, 50)
    v = adm.ordering(7, 70)
    assert v.lost == 1
    adm.commit(7, 70, v.lost)
    assert adm.note(6) == 1          # seq 6 arrives late (rejected out of order): not lost after all
    assert adm.note(6) == 0          # the same again: a duplicate, nothing more to take back
    assert adm.note(7) == 0          # a replay of an accepted one: not of any gap
    assert adm.ordering(8, 80).lost == 0


def test_samples_seen_ahead_count_only_for_the_gap_they_are_in():
    adm = Admission()
    adm.commit(0, 10)
    adm.note(3)                      # rejected (say stale), seq 3
    adm.note(None)                   # unreadable
    v = adm.ordering(5, 50)          # 1..4 missing: 3 and the unreadable one arrived
    assert v.lost == 2
    adm.commit(5, 50, v.lost)
    adm.note(9)
    assert adm.ordering(7, 70).lost == 1     # 6 missing; 9 belongs to a later gap
    adm.commit(7, 70, 1)
    assert adm.ordering(10, 100).lost == 1   # 8 missing, 9 arrived
