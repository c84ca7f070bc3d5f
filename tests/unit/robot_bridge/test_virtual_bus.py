"""The lean in-process bus (robot_bridge/virtual_bus.py): our endpoints, python-can's, filters, bounds."""

from __future__ import annotations

import itertools
import threading
import time

import can
import pytest

from robot_bridge import virtual_bus
from robot_bridge.bus import BusError, open_bus
from robot_bridge.clarke_can.can_ids import Frame, Kind, acceptance_filter, frame_id

_channels = itertools.count()


@pytest.fixture
def channel():
    return f"test-virtual-bus-{next(_channels)}"


def _feedback(segment: int, joint: int, payload: bytes = b"\x00\x01\x02\x03") -> Frame:
    return Frame(frame_id(Kind.FEEDBACK, segment, joint), payload)


def test_frames_reach_every_other_endpoint_in_order_and_not_the_sender(channel):
    a, b, c = (open_bus("virtual", channel) for _ in range(3))
    try:
        frames = [_feedback(0, j) for j in range(5)]
        a.send_many(frames)
        for bus in (b, c):
            got = bus.recv_batch(0.1)
            assert [f for f, _ in got] == frames
            assert all(abs(stamp - time.time()) < 1.0 for _, stamp in got)
        assert a.recv(0.0) is None
    finally:
        for bus in (a, b, c):
            bus.close()


def test_filters_apply_on_hand_over(channel):
    tx = open_bus("virtual", channel)
    rx = open_bus("virtual", channel, filters=acceptance_filter((Kind.FEEDBACK,), None))
    try:
        command = Frame(frame_id(Kind.COMMAND, 0, 0), b"\x00\x00\x00\x00")
        tx.send(command)
        tx.send(_feedback(1, 2))
        got = rx.recv_batch(0.1)
        assert [f.arbitration_id for f, _ in got] == [frame_id(Kind.FEEDBACK, 1, 2)]
        assert rx.recv(0.0) is None
    finally:
        tx.close()
        rx.close()


def test_python_can_virtual_buses_on_the_channel_see_ours_and_we_see_theirs(channel):
    ours = open_bus("virtual", channel)
    theirs = can.Bus(interface="virtual", channel=channel)
    try:
        ours.send(_feedback(2, 3))
        msg = theirs.recv(1.0)
        assert msg is not None and msg.arbitration_id == frame_id(Kind.FEEDBACK, 2, 3)
        assert bytes(msg.data) == b"\x00\x01\x02\x03" and not msg.is_extended_id
        theirs.send(can.Message(arbitration_id=0x123, data=b"\x05\x06", is_extended_id=False))
        got = ours.recv(1.0)
        assert got is not None and got[0] == Frame(0x123, b"\x05\x06")
    finally:
        theirs.shutdown()
        ours.close()


def test_a_full_queue_replaces_its_oldest_frame_and_counts_it(channel, monkeypatch):
    monkeypatch.setattr(virtual_bus, "QUEUE_FRAMES", 3)
    tx, rx = open_bus("virtual", channel), open_bus("virtual", channel)
    try:
        tx.send_many([_feedback(0, j) for j in range(5)])
        got = rx.recv_batch(0.0)
        assert [f.arbitration_id & 0xF for f, _ in got] == [2, 3, 4]
        assert rx.overflows == 2
    finally:
        tx.close()
        rx.close()


def test_recv_waits_for_a_frame_and_a_closed_bus_refuses(channel):
    tx, rx = open_bus("virtual", channel), open_bus("virtual", channel)
    timer = threading.Timer(0.05, tx.send, args=(_feedback(0, 0),))
    timer.start()
    t0 = time.monotonic()
    got = rx.recv(2.0)
    assert got is not None and time.monotonic() - t0 < 1.0
    assert rx.recv(0.02) is None
    rx.close()
    with pytest.raises(BusError, match="closed"):
        rx.recv(0.0)
    tx.close()
    assert channel not in can.interfaces.virtual.channels


def test_the_log_holds_frames_sent_and_received(channel, tmp_path):
    tx, rx = open_bus("virtual", channel), open_bus("virtual", channel)
    log = tmp_path / "bus.log"
    tx.log_to(str(log))
    tx.send(_feedback(0, 1))
    rx.send(_feedback(3, 4))
    assert tx.recv(1.0) is not None
    tx.close()
    rx.close()
    ids = [m.arbitration_id for m in can.CanutilsLogReader(str(log))]
    assert ids == [frame_id(Kind.FEEDBACK, 0, 1), frame_id(Kind.FEEDBACK, 3, 4)]
