"""Log floods from WebSocket clients are bounded, and the viewer counts every event exactly (issue 26.4).

Real parts: a router and ``clarke run viewer`` as processes on loopback, measured states
published by an in-test Zenoh peer, and plain ``websockets`` clients of the Foxglove protocol:

- one sends 20,000 binary frames on channels it never advertised (before the rate limit: one
  ERROR line each, 2.1 MB);
- forty subscribe to every channel, receive data, then vanish (the socket reset, no close
  handshake; before: four or more lines each, "Broken pipe" ones among them when the server
  was still sending).

The viewer's log may grow by less than :data:`MAX_GROWTH_BYTES` per flood; its ``events`` count
each frame and each client exactly, and at exit the log itself accounts for every line: the
written ones plus the counts of the summaries.
"""

from __future__ import annotations

import json
import os
import re
import socket
import struct
import threading
import time

import pytest
from websockets.sync.client import connect

from common import keys, schema
from common.robot import paper_demo
from zenoh_harness import Bus, Processes, free_port, wait_for

pytestmark = [pytest.mark.integration,
              pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager")]
ROBOT = paper_demo()
MAX_GROWTH_BYTES = 4096
FRAMES = 20_000
OUTSTANDING = 200
VANISHING = 40
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


@pytest.fixture(scope="module")
def viewer(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("log-floods")
    procs = Processes(f"tcp/127.0.0.1:{free_port()}", tmp)
    procs.start("router")
    time.sleep(0.5)
    bus = Bus(procs.endpoint)
    bus.subscribe("clarke/demo/stats/**")
    port = free_port()
    proc = procs.start("viewer", viewer_port=port)
    log = procs.procs[-1][2]
    try:
        wait_for(lambda: bus.stats("demo", "viewer"), 60, "viewer alive")
        yield {"procs": procs, "bus": bus, "proc": proc, "log": log, "url": f"ws://127.0.0.1:{port}"}
    finally:
        bus.close()
        times = procs.stop_all()
        assert all(t < 5 for t in times.values()), times


def events(v) -> dict:
    return (v["bus"].stats("demo", "viewer") or {}).get("events", {})


def wait_events(v, wanted: dict, timeout: float = 20.0) -> dict:
    """The viewer's events once every count in ``wanted`` is reached (AssertionError with them if not)."""
    got = {}

    def reached():
        nonlocal got
        got = events(v)
        return all(got.get(k, 0) >= n for k, n in wanted.items())
    try:
        wait_for(reached, timeout, f"viewer events {wanted}")
    except AssertionError:
        raise AssertionError(f"viewer events {got}, wanted at least {wanted}") from None
    return got


def test_frames_on_channels_a_client_never_advertised_are_counted_and_logged_a_few_times(viewer):
    log = viewer["log"]
    before_bytes, before = log.stat().st_size, events(viewer).get("client_unknown_channel", 0)
    answered = threading.Semaphore(0)
    with connect(viewer["url"], subprotocols=SUBPROTOCOLS, open_timeout=10, max_size=None) as ws:
        def read():     # the server answers each frame with an error status
            try:
                while True:
                    frame = ws.recv(timeout=30)
                    if isinstance(frame, str) and json.loads(frame).get("op") == "status":
                        answered.release()
            except Exception:  # noqa: BLE001 -- the connection closes at the end
                return
        threading.Thread(target=read, daemon=True).start()
        # At most OUTSTANDING frames unanswered: the server disconnects a client whose answers
        # fill its backlog (1024), and the frames after it would never be looked at.
        for i in range(FRAMES):          # opcode 1 (message data), a channel id never advertised
            if i >= OUTSTANDING:
                assert answered.acquire(timeout=30), f"no answer to frame {i - OUTSTANDING}"
            ws.send(struct.pack("<BI", 1, 1000 + i % 5000) + b"\x00" * 8)
        for i in range(min(OUTSTANDING, FRAMES)):
            assert answered.acquire(timeout=30), "the server did not answer every frame"
    time.sleep(0.5)     # the lines of the client's unregistration
    grown = log.stat().st_size - before_bytes
    assert grown < MAX_GROWTH_BYTES, f"the viewer's log grew by {grown} bytes for {FRAMES} frames"
    got = wait_events(viewer, {"client_unknown_channel": before + FRAMES})
    assert got["client_unknown_channel"] == before + FRAMES
    assert viewer["proc"].poll() is None


def _subscriber(url: str):
    """A client subscribed to every channel that has received message data."""
    ws = connect(url, subprotocols=SUBPROTOCOLS, open_timeout=10, max_size=None)
    channels = {}
    end = time.monotonic() + 10
    while time.monotonic() < end and len(channels) < 10:
        try:
            frame = ws.recv(timeout=0.5)
        except TimeoutError:
            continue
        if isinstance(frame, str) and json.loads(frame)["op"] == "advertise":
            channels.update({ch["id"]: ch for ch in json.loads(frame)["channels"]})
    ws.send(json.dumps({"op": "subscribe",
                        "subscriptions": [{"id": i + 1, "channelId": cid} for i, cid in enumerate(channels)]}))
    while time.monotonic() < end:
        try:
            frame = ws.recv(timeout=0.5)
        except TimeoutError:
            continue
        if isinstance(frame, bytes) and frame[0] == 1:
            return ws
    raise AssertionError("a subscriber got no message data")


def _vanish(ws) -> None:
    """Reset the connection: no close frame, no FIN (SO_LINGER 0), as a killed or unplugged client."""
    sock = ws.socket
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    os.close(sock.detach())


def test_subscribers_that_vanish_are_counted_exactly_and_logged_a_few_times(viewer):
    bus, log = viewer["bus"], viewer["log"]
    stop = threading.Event()

    def publish():      # the measured states of every segment at about 200 Hz: data for the subscribers
        seq = 0
        while not stop.is_set():
            seq += 1
            now = time.time_ns()
            for s, seg in enumerate(ROBOT.segments):
                bus.put(keys.segment_key("demo", s, "measured"),
                        schema.encode("measured", seq, now, position=[1e-4 * s, 0.0], joints=[0.0] * seg.n))
            time.sleep(0.005)
    publisher = threading.Thread(target=publish, daemon=True)
    publisher.start()
    try:
        base = events(viewer)
        before_bytes = log.stat().st_size
        clients = [_subscriber(viewer["url"]) for _ in range(VANISHING)]
        for ws in clients:
            _vanish(ws)
        wanted = {name: base.get(name, 0) + VANISHING for name in ("client_vanished", "client_disconnected")}
        try:
            wait_events(viewer, wanted)
            uncounted = None
        except AssertionError as exc:
            uncounted = exc
        time.sleep(1.0)     # anything the server still logs about them
        grown = log.stat().st_size - before_bytes
    finally:
        stop.set()
        publisher.join(5)
    assert grown < MAX_GROWTH_BYTES, f"the viewer's log grew by {grown} bytes for {VANISHING} vanished subscribers"
    if uncounted is not None:
        raise uncounted
    got = events(viewer)
    assert got["client_vanished"] - base.get("client_vanished", 0) == VANISHING, got
    assert got["client_disconnected"] - base.get("client_disconnected", 0) == VANISHING, got
    assert got["client_connected"] - base.get("client_connected", 0) == VANISHING, got
    assert got.get("client_receive_error", 0) - base.get("client_receive_error", 0) >= VANISHING, got
    assert viewer["proc"].poll() is None


def test_at_exit_the_log_accounts_for_every_frame(viewer, request):
    """Run last: SIGTERM writes the pending summaries; written lines plus counts = the frames sent."""
    if "test_frames_on_channels_a_client_never_advertised_are_counted_and_logged_a_few_times" not in \
            [item.name for item in request.session.items]:
        pytest.skip("needs the unadvertised-channel flood of this module")
    counted = events(viewer).get("client_unknown_channel", 0)
    viewer["procs"].stop(viewer["proc"])
    text = viewer["log"].read_text()
    lines = [line for line in text.splitlines() if "unknown channel" in line]
    total = 0
    for line in lines:
        summary = re.search(r"suppressed (\d+) like this in the last [\d.]+ s, the last: ", line)
        if summary:
            total += int(summary.group(1))
            continue
        more = re.search(r"\((\d+) more like this in the last [\d.]+ s\)$", line)
        total += 1 + (int(more.group(1)) if more else 0)
    assert total == counted == FRAMES, (total, counted, lines)
    assert len(lines) <= 4, lines


GARBAGE_CONNECTIONS = 500


def test_garbage_connections_to_the_router_are_counted_not_logged(viewer):
    """Zenoh's Rust logger writes to the fd, past Python logging: the router counts its lines of
    failed links (services/router_log.py) instead of passing them on (before: 181 KB for 500).

    A connection that finds ``accept_pending`` links already in their handshake is closed unread
    and counted as ``accept_pending_full`` (3 of 500 in one CI run): the two reasons add up to
    every connection."""
    procs, bus = viewer["procs"], viewer["bus"]
    _, router, log = procs.procs[0]
    assert router.poll() is None
    host, port = procs.endpoint.removeprefix("tcp/").rsplit(":", 1)

    def refused():
        counts = (bus.stats("demo", "router") or {}).get("detail", {}).get("refused") or {}
        return counts.get("link_error", 0) + counts.get("accept_pending_full", 0)
    before, before_bytes = refused(), log.stat().st_size
    payload = bytes(range(7, 71))           # 64 bytes that are no Zenoh handshake
    for _ in range(GARBAGE_CONNECTIONS):
        with socket.create_connection((host, int(port)), timeout=5) as s:
            s.sendall(payload)
    try:
        wait_for(lambda: refused() >= before + GARBAGE_CONNECTIONS, 20, "the router counting every failed link")
    except AssertionError:
        pass                                # the count is checked below, after the log
    time.sleep(0.5)
    grown = log.stat().st_size - before_bytes
    assert grown < MAX_GROWTH_BYTES, f"the router's log grew by {grown} bytes for {GARBAGE_CONNECTIONS} connections"
    assert refused() == before + GARBAGE_CONNECTIONS
    assert router.poll() is None
