"""common/admission.py: every branch of the time and sequence rules, without a session."""

import pytest

from common.admission import ADMITTED, MAX_LOST_GAP, Admission, Verdict, ordering, timing

NOW = 1_700_000_000_000_000_000
FUTURE = 50_000_000    # 50 ms
AGE = 500_000_000      # 0.5 s


def test_timing_admits_stamps_inside_the_window_bounds_included():
    for stamp in (NOW, NOW + FUTURE, NOW - AGE):
        assert timing(stamp, NOW, FUTURE, AGE) == ADMITTED
        assert timing(stamp, NOW, FUTURE, AGE).admitted


def test_timing_rejects_a_stamp_further_ahead_than_max_future_as_future():
    v = timing(NOW + FUTURE + 1, NOW, FUTURE, AGE)
    assert (v.admitted, v.reason) == (False, "future")
    assert "in the future" in v.detail and "50.0 ms" in v.detail


def test_timing_rejects_a_stamp_older_than_max_age_as_stale():
    v = timing(NOW - AGE - 1, NOW, FUTURE, AGE)
    assert (v.admitted, v.reason) == (False, "stale")
    assert "500.0 ms old" in v.detail


def test_ordering_admits_the_first_message_and_the_next_one_without_event():
    assert ordering(0, NOW, -1, -1) == ADMITTED
    assert ordering(7, NOW, -1, -1) == ADMITTED           # no gap before the first message
    assert ordering(8, NOW + 1, 7, NOW) == ADMITTED


def test_ordering_same_seq_and_stamp_is_replayed():
    v = ordering(5, NOW, 5, NOW)
    assert (v.reason, v.event, v.lost) == ("replayed", None, 0)
    assert "not newer than the last accepted (seq 5" in v.detail


@pytest.mark.parametrize("seq, stamp", [(6, NOW), (4, NOW), (6, NOW - 1), (5, NOW - 1)])
def test_ordering_a_stamp_not_newer_is_out_of_order(seq, stamp):
    assert ordering(seq, stamp, 5, NOW).reason == "out_of_order"


@pytest.mark.parametrize("seq", [0, 4, 5])
def test_ordering_a_newer_stamp_with_a_seq_not_above_the_last_is_a_publisher_restart(seq):
    assert ordering(seq, NOW + 1, 5, NOW) == Verdict(event="publisher_restart")


def test_ordering_a_seq_gap_counts_the_missing_messages_as_lost():
    v = ordering(10, NOW + 1, 5, NOW)
    assert (v.admitted, v.event, v.lost) == (True, "seq_gap", 4)


def test_ordering_skipped_samples_are_not_lost():
    assert ordering(10, NOW + 1, 5, NOW, skipped=4) == ADMITTED        # all explained
    assert ordering(10, NOW + 1, 5, NOW, skipped=6) == ADMITTED        # more than enough
    assert ordering(10, NOW + 1, 5, NOW, skipped=3) == Verdict(event="seq_gap", lost=1)


def test_ordering_a_gap_up_to_max_lost_gap_is_lost_beyond_it_a_jump():
    assert ordering(MAX_LOST_GAP + 1, NOW + 1, 0, NOW) == Verdict(event="seq_gap", lost=MAX_LOST_GAP)
    assert ordering(MAX_LOST_GAP + 2, NOW + 1, 0, NOW) == Verdict(event="seq_jump")
    assert ordering(MAX_LOST_GAP + 2, NOW + 1, 0, NOW, skipped=1) == Verdict(event="seq_gap", lost=MAX_LOST_GAP)
    assert ordering(4, NOW + 1, 0, NOW, max_lost_gap=2) == Verdict(event="seq_jump")


def test_admission_keeps_the_last_committed_message_only():
    adm = Admission()
    assert (adm.last_seq, adm.last_stamp) == (-1, -1)
    assert adm.ordering(0, NOW) == ADMITTED
    assert (adm.last_seq, adm.last_stamp) == (-1, -1)     # ordering records nothing
    adm.commit(0, NOW)
    assert adm.ordering(0, NOW).reason == "replayed"
    assert adm.ordering(3, NOW + 1) == Verdict(event="seq_gap", lost=2)
    assert adm.ordering(3, NOW + 1, skipped=2) == ADMITTED
    adm.commit(3, NOW + 1)
    assert adm.ordering(1, NOW + 2).event == "publisher_restart"
    small = Admission(max_lost_gap=1)
    small.commit(3, NOW)
    assert small.ordering(5, NOW + 1) == Verdict(event="seq_gap", lost=1)
    assert small.ordering(6, NOW + 1).event == "seq_jump"


def test_inbound_counts_the_verdicts_under_the_kind_of_its_key():
    """Inbound (services/inputs.py) turns verdicts into rejections, events and lost counts."""
    import threading
    import time

    from common import schema
    from services.runtime import Inbound, Stats

    class StandIn:
        max_age_ns, max_future_ns = int(10e9), int(1e9)

        def __init__(self):
            self.stats, self.stop = Stats(), threading.Event()

        def reject(self, key, exc, table="rejected"):
            self.stats.count(table, exc.reason)

    svc = StandIn()
    inbound = Inbound(svc, "clarke/demo/0/goal", "goal", 0, None)
    t = time.time_ns()

    def goal(seq, stamp):
        return schema.encode("goal", seq, stamp, position=[0.0, 0.0], start_stamp=stamp, duration=1.0)

    assert inbound.accept(goal(0, t), t) is not None
    assert inbound.accept(goal(0, t), t) is None and inbound.last_reason == "replayed"
    assert inbound.accept(goal(4, t + 1), t + 1) is not None                    # 3 lost
    assert inbound.accept(goal(9, t + 2), t + 2, skipped=4) is not None         # explained
    assert inbound.accept(goal(9 + MAX_LOST_GAP + 2, t + 3), t + 3) is not None  # a jump
    assert inbound.accept(goal(1, t + 4), t + 4) is not None                    # restart
    assert inbound.accept(goal(2, t + int(5e9)), t) is None and inbound.last_reason == "future"
    assert inbound.accept(goal(2, t - int(20e9)), t) is None and inbound.last_reason == "stale"
    snap = svc.stats.snapshot()
    assert snap["received"] == {"goal": 5}
    assert snap["rejected"] == {"replayed": 1, "future": 1, "stale": 1}
    assert snap["dropped"] == {"lost:goal": 3}
    assert snap["events"] == {"goal_seq_gap": 1, "goal_seq_jump": 1, "goal_publisher_restart": 1}
