"""clarke run viewer as a process: a Foxglove WebSocket client written against the published protocol.

The client (``websockets``, subprotocol ``foxglove.sdk.v1`` or ``foxglove.websocket.v1``) connects,
takes the advertised channels, subscribes to the scene, the tip frames, a plot channel and the
status during a motion of the networked chain (bridge with its simulated bus, controller,
trajectory, planner), and decodes every message with its channel's schema. Each scene's line
strips must match common/kinematics.py for measured states that were really published (seen
by an independent subscriber) within 0.1 mm.
"""

from __future__ import annotations

import base64
import json
import signal
import struct
import time

import numpy as np
import pytest
from websockets.sync.client import connect

from common import keys
from common.kinematics import chain_shape
from common.robot import paper_demo
from foxglove_decode import decoder
from zenoh_harness import Bus, Processes, free_port, wait_for

pytestmark = pytest.mark.integration
ROBOT = paper_demo()
S = len(ROBOT.segments)
TOLERANCE_M = 1e-4
WANTED = ["/scene", "/tf", "/clarke/S0/measured", "/joints/S3/measured", "/tracking_error/S1", "/status"]


def k(segment, kind):
    return keys.segment_key("demo", segment, kind)


class Client:
    """The Foxglove WebSocket protocol, client side: advertise, subscribe, binary message data."""

    def __init__(self, ws):
        self.ws = ws
        self.channels: dict[int, dict] = {}
        self.server_info = None
        self.subscriptions: dict[int, dict] = {}
        self.messages: list[tuple[str, int, dict]] = []

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "serverInfo":
                    self.server_info = msg
                elif msg["op"] == "advertise":
                    for ch in msg["channels"]:
                        self.channels[ch["id"]] = ch
            elif frame[0] == 1:                                      # message data
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                ch = self.subscriptions[sub_id]
                self.messages.append((ch["topic"], log_time, ch["decode"](frame[13:])))

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        for ch in self.channels.values():
            if ch["topic"] in topics:
                encoding = ch.get("schemaEncoding") or {"json": "jsonschema"}.get(ch["encoding"])
                data = base64.b64decode(ch["schema"]) if encoding == "protobuf" else ch["schema"].encode()
                sub_id = len(self.subscriptions) + 1
                self.subscriptions[sub_id] = {"topic": ch["topic"], "decode": decoder(ch["schemaName"], encoding, data)}
                subs.append({"id": sub_id, "channelId": ch["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))



@pytest.fixture(scope="module")
def live(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("viewer")
    procs = Processes(f"tcp/127.0.0.1:{free_port()}", tmp)
    port = free_port()
    procs.start("router")
    time.sleep(0.5)
    bus = Bus(procs.endpoint)
    bus.subscribe("clarke/demo/**")
    for name in ("bridge", "controller", "trajectory", "planner"):
        procs.start(name)
    viewer = procs.start("viewer", viewer_port=port)
    try:
        for name in ("bridge", "controller", "trajectory", "planner", "viewer"):
            wait_for(lambda: bus.stats("demo", name), 60, f"{name} alive")
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                     open_timeout=10, max_size=None) as ws:
            client = Client(ws)
            client.pump(1.0)
            client.subscribe(WANTED)
            args = []
            for s, (phi, theta) in {0: (0.5, 0.3), 1: (0.4, 2.0), 2: (0.6, -1.5), 3: (0.3, 3.0)}.items():
                args += ["--bend", str(s), str(phi), str(theta)]
            proc = procs.run_cli("goto", *args, timeout=60)
            assert proc.returncode == 0, proc.stdout + proc.stderr
            client.pump(3.0)
        yield procs, bus, client, viewer
    finally:
        bus.close()
        times = procs.stop_all()
        assert all(t < 5 for t in times.values()), times


def test_the_viewer_advertises_every_channel_with_a_schema(live):
    _, _, client, _ = live
    topics = {ch["topic"]: ch for ch in client.channels.values()}
    expected = {"/scene", "/tf", "/status"} | {f"/clarke/S{s}/{kind}" for s in range(S)
                                               for kind in ("goal", "desired", "command", "measured")}
    expected |= {f"/joints/S{s}/{kind}" for s in range(S) for kind in ("desired", "command", "measured")}
    expected |= {f"/tracking_error/S{s}" for s in range(S)}
    assert expected <= set(topics), expected - set(topics)
    assert all(ch["schemaName"] and ch["schema"] for ch in topics.values())
    assert topics["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert topics["/tf"]["schemaName"] == "foxglove.FrameTransforms"


def test_every_subscribed_channel_delivers_decodable_messages(live):
    _, _, client, _ = live
    got = {t for t, _, _ in client.messages}
    assert set(WANTED) <= got, set(WANTED) - got


def test_each_line_strip_matches_the_kinematics_of_published_measured_states(live):
    _, bus, client, _ = live
    published = {s: {m["stamp"]: m["position"] for m in bus.get(k(s, "measured"))} for s in range(S)}
    d = [seg.reference_distance_m for seg in ROBOT.segments]
    length = [seg.length_m for seg in ROBOT.segments]
    scenes = [(lt, m) for t, lt, m in client.messages if t == "/scene"]
    assert len(scenes) > 20, len(scenes)
    moving = 0
    for log_time, scene in scenes:
        for entity in scene["entities"]:
            if not entity["id"].startswith("measured/"):
                continue
            meta = {kv["key"]: kv["value"] for kv in entity["metadata"]}
            s = int(meta["segment"])
            rho = np.array([float(v) for v in meta["rho"].split(",")]).reshape(s + 1, 2)
            stamps = [int(v) for v in meta["stamps"].split(",")]
            for i, stamp in enumerate(stamps):       # drawn from states that were really published
                assert stamp in published[i], (s, i, stamp)
                np.testing.assert_allclose(rho[i], published[i][stamp], atol=1e-9)
            full = np.zeros((S, 2))
            full[: s + 1] = rho
            points, _ = chain_shape(full, d, length, 20)
            strip = np.array([[p.get("x", 0.0), p.get("y", 0.0), p.get("z", 0.0)] for p in entity["lines"][0]["points"]])
            assert np.abs(strip - points[s]).max() < TOLERANCE_M, (log_time, s)
            moving += bool(np.abs(rho).max() > 1e-4)
    assert moving > 0, "no scene showed a bent segment"


def test_the_plot_channel_carries_the_published_values(live):
    _, bus, client, _ = live
    published = {m["stamp"]: m["position"] for m in bus.get(k(0, "measured"))}
    plotted = [(lt, m) for t, lt, m in client.messages if t == "/clarke/S0/measured"]
    assert len(plotted) > 100
    for log_time, m in plotted:
        assert m["stamp"] == log_time and published[log_time] == [m["re"], m["im"]]
    joints = [m for t, _, m in client.messages if t == "/joints/S3/measured"]
    assert joints and all(len(m["joints"]) == ROBOT.segments[3].n for m in joints)


def test_the_status_channel_carries_every_services_published_status(live):
    _, bus, client, _ = live
    status = [m for t, _, m in client.messages if t == "/status"]
    services = {m["service"] for m in status}
    assert {"bridge", "controller", "trajectory", "planner", "viewer"} <= services, services
    published = {}
    with bus.lock:
        for key, msgs in bus.messages.items():
            if key.startswith("clarke/demo/stats/"):
                published.update({(m["service"], m["stamp"]): m for _, m in msgs})
    for m in status:
        src = published[m["service"], m["stamp"]]
        assert m["status"] == src["status"] and m["ok"] == (src["status"] == "ok")
        if m["service"] == "bridge":
            assert m["holding"] == src["detail"]["holding"] and m["silent"] == src["detail"]["silent_nodes"]


def test_malformed_input_is_counted_and_the_viewer_keeps_serving(live):
    """Garbage on a segment key and on a stats key: rejected and counted, the viewer stays up."""
    procs, bus, _, viewer = live
    before = bus.stats("demo", "viewer")
    for i in range(200):
        bus.put(k(i % S, "measured"), b"\xc1garbage")
        bus.put("clarke/demo/stats/intruder/x", b"\x93\x01\x02")
    wait_for(lambda: sum((bus.stats("demo", "viewer") or before)["rejected"].values())
             >= sum(before["rejected"].values()) + 400, 10, "viewer counted the malformed messages")
    after = bus.stats("demo", "viewer")
    assert viewer.poll() is None and after["status"] == "ok"
    assert after["received"].get("measured", 0) > before["received"].get("measured", 0)


def test_a_viewer_killed_with_sigkill_is_not_noticed_by_the_loop(live):
    procs, bus, _, viewer = live
    def window():
        """Commands of segment 0 and the bridge's holds over the next 1.5 s (stats every 0.25 s)."""
        commands, holds = len(bus.get(k(0, "command"))), bus.stats("demo", "bridge")["events"].get("hold", 0)
        time.sleep(1.5)
        return (len(bus.get(k(0, "command"))) - commands,
                bus.stats("demo", "bridge")["events"].get("hold", 0) - holds)

    commands_before, holds_before = window()
    viewer.send_signal(signal.SIGKILL)
    viewer.wait(timeout=5)
    commands_after, holds_after = window()
    print(f"1.5 s before / after the kill: segment 0 commands {commands_before} / {commands_after}, "
          f"bridge holds {holds_before} / {holds_after}")
    assert commands_before > 30 and commands_after >= 0.8 * commands_before
    # A loaded machine makes the bridge hold at times whether or not a viewer runs: the kill
    # must not add holds beyond that background.
    assert holds_after <= max(2, 2 * holds_before)
