"""``clarke demo --viewer`` watched live, and the connect commands the demo prints, both with plain WebSocket clients.

One demo runs as a subprocess (``--viewer --viewer-wait 60 --settle 0.5``) while the test
reads its output line by line. From its first lines it takes the two commands that connect a
tool to the run's router and runs them as printed (``bash -c``, from the checkout):
``... bin/clarke status`` (with ``--json``) must list every service of the run, and ``...
bin/clarke run viewer`` (with ``--set viewer_port=<free>``, as the demo's own viewer holds
its port) starts a second viewer. Then two clients written against the Foxglove WebSocket
protocol (``websockets``, subprotocol ``foxglove.sdk.v1``) connect, one to the URL the demo
prints and one to the second viewer, subscribe to ``/scene`` and decode every scene with the
schema the channel advertises. The demo waits for the first client (``--viewer-wait``), then
moves; the scenes each client received during the motion (from the demo's "goals sent" line
for the synchronized duration it states) give the rate, which must be at least 20 per second.
"""

from __future__ import annotations

import base64
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from foxglove_decode import decoder
from zenoh_harness import ROOT, free_port

pytestmark = pytest.mark.integration
SERVICES = {"router", "recorder", "bridge", "controller", "trajectory", "planner", "viewer"}
MIN_SCENES_PER_S = 20.0


class Output:
    """The demo's stdout, line by line with the time each arrived (a reader thread)."""

    def __init__(self, proc: subprocess.Popen):
        self.proc, self.lines, self.cond = proc, [], threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self.cond:
                self.lines.append((time.monotonic(), line.rstrip("\n")))
                self.cond.notify_all()
        with self.cond:
            self.lines.append((time.monotonic(), None))
            self.cond.notify_all()

    def wait(self, pattern: str, timeout: float) -> tuple[float, re.Match]:
        """The first line matching ``pattern``: its arrival time and match."""
        rx, deadline = re.compile(pattern), time.monotonic() + timeout
        with self.cond:
            while True:
                for t, line in self.lines:
                    if line is None:
                        raise AssertionError(f"the demo ended before {pattern!r}:\n{self.text()}")
                    if m := rx.search(line):
                        return t, m
                left = deadline - time.monotonic()
                assert left > 0, f"no line {pattern!r} within {timeout} s:\n{self.text()}"
                self.cond.wait(left)

    def text(self) -> str:
        return "\n".join(line for _, line in self.lines if line is not None)[-4000:]


class SceneClient(threading.Thread):
    """A Foxglove WebSocket client on ``url``: subscribes to ``/scene`` once advertised and keeps the
    arrival time of every scene it decodes, until ``stop`` is set or the server closes the connection
    (``closed_at``: the demo stops its viewer with the rest)."""

    def __init__(self, url: str):
        super().__init__(daemon=True)
        self.url, self.stop, self.times, self.error = url, threading.Event(), [], None
        self.entities: set[str] = set()
        self.subprotocol = self.closed_at = None

    def run(self) -> None:
        try:
            with connect(self.url, subprotocols=["foxglove.sdk.v1"], open_timeout=10, max_size=None) as ws:
                self.subprotocol = ws.subprotocol
                decode = None
                while not self.stop.is_set():
                    try:
                        frame = ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    if isinstance(frame, str):
                        msg = json.loads(frame)
                        for ch in msg.get("channels", []) if msg["op"] == "advertise" else []:
                            if ch["topic"] == "/scene" and decode is None:
                                decode = decoder(ch["schemaName"], ch["schemaEncoding"], base64.b64decode(ch["schema"]))
                                ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": ch["id"]}]}))
                    elif frame[0] == 1:                       # message data: op, subscription id, log time, payload
                        scene = decode(frame[13:])
                        self.entities.update(e["id"] for e in scene.get("entities", []))
                        self.times.append(time.monotonic())
        except ConnectionClosed:
            self.closed_at = time.monotonic()
        except Exception as exc:  # noqa: BLE001 -- reported by the test
            self.error = exc

    def rate(self, start: float, seconds: float) -> float:
        return sum(start <= t <= start + seconds for t in self.times) / seconds


def _accepts(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def _shell(line: str, *more: str) -> list[str]:
    return ["bash", "-c", line + "".join(f" {m}" for m in more)]


@pytest.fixture(scope="module")
def watched(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo-viewer")
    env = {**{k: v for k, v in os.environ.items() if not k.startswith("CLARKE_")},
           "CLARKE_VENV": sys.prefix, "PYTHONUNBUFFERED": "1"}    # bin/clarke uses the venv running the tests
    t0 = time.monotonic()
    demo = subprocess.Popen([sys.executable, "-m", "cli.main", "demo", "--viewer", "--viewer-wait", "60", "--settle",
                             "0.5", "--out", str(out)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    output = Output(demo)
    second = None
    clients: list[SceneClient] = []
    try:
        _, status_line = output.wait(r"^  (CLARKE_ZENOH_CONNECT=\S+ \S*clarke status)$", 30)
        _, viewer_line = output.wait(r"^  (CLARKE_ZENOH_CONNECT=\S+ \S*clarke run viewer)$", 30)
        _, url = output.wait(r"Foxglove viewer: open (ws://127\.0\.0\.1:\d+)", 120)
        # The demo now waits for a client: its services are live; the printed commands must reach them.
        status = subprocess.run(_shell(status_line[1], "--json", "--wait", "1.5"), cwd=ROOT, env=env,
                                capture_output=True, text=True, timeout=60)
        port = free_port()
        second = subprocess.Popen(_shell(viewer_line[1], "--set", f"viewer_port={port}"), cwd=ROOT, env=env,
                                  stdout=subprocess.DEVNULL, stderr=open(out / "second-viewer.log", "w"),
                                  start_new_session=True)
        deadline = time.monotonic() + 60
        while not _accepts(port):
            assert second.poll() is None and time.monotonic() < deadline, (out / "second-viewer.log").read_text()[-2000:]
            time.sleep(0.2)
        clients = [SceneClient(url[1]), SceneClient(f"ws://127.0.0.1:{port}")]
        for c in clients:
            c.start()
        t_goals, goals = output.wait(r"goals sent: synchronized duration ([\d.]+) s", 120)
        duration = float(goals[1])
        output.wait(r"^stopped every service", duration + 60)
        for c in clients:
            c.stop.set()
            c.join(10)
        assert demo.wait(120) == 0, output.text()
        took = time.monotonic() - t0
        yield {"status": status, "clients": clients, "t_goals": t_goals, "duration": duration,
               "stdout": output.text(), "took": took, "out": out}
    finally:
        for c in clients:
            c.stop.set()
        for proc in (second, demo):
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()


def test_the_printed_status_command_reaches_the_demos_router_and_lists_every_service(watched):
    """``CLARKE_ZENOH_CONNECT=... bin/clarke status --json``, as the demo printed it, lists every service of the run."""
    status = watched["status"]
    assert status.returncode == 0, status.stdout[-2000:] + status.stderr[-2000:]
    services = {s["service"] for s in json.loads(status.stdout)["services"]}
    assert SERVICES <= services, SERVICES - services


def test_demo_viewer_serves_at_least_20_scenes_per_second_during_the_motion(watched):
    """A plain Foxglove WebSocket client on the URL ``clarke demo --viewer`` printed gets the robot's scene at >= 20/s over the motion."""
    client = watched["clients"][0]
    assert client.error is None, client.error
    assert client.subprotocol == "foxglove.sdk.v1"
    rate = client.rate(watched["t_goals"], watched["duration"])
    print(f"demo --viewer: {rate:.1f} scenes/s over the {watched['duration']:.2f} s motion "
          f"({len(client.times)} scenes in all; the demo took {watched['took']:.1f} s)")
    assert rate >= MIN_SCENES_PER_S, rate
    assert {f"measured/S{s}" for s in range(4)} <= client.entities, client.entities
    assert client.closed_at is None or client.closed_at > watched["t_goals"] + watched["duration"], "closed mid-motion"
    assert re.search(r"a Foxglove client connected after [\d.]+ s", watched["stdout"]), watched["stdout"]
    assert "viewer" in re.search(r"stopped every service: (.*)", watched["stdout"])[1]


def test_a_viewer_started_with_the_printed_command_serves_the_demo(watched):
    """``CLARKE_ZENOH_CONNECT=... bin/clarke run viewer``, as printed, shows the demo's robot: >= 20 scenes/s over the motion."""
    client = watched["clients"][1]
    assert client.error is None, client.error
    rate = client.rate(watched["t_goals"], watched["duration"])
    print(f"printed viewer command: {rate:.1f} scenes/s over the motion ({len(client.times)} scenes in all)")
    assert rate >= MIN_SCENES_PER_S, rate
    assert {f"measured/S{s}" for s in range(4)} <= client.entities, client.entities
