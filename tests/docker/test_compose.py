"""The compose system in real containers (host networking), checked from outside by a plain Zenoh peer.

Needs a Docker engine with Compose v2 and the image (``.ci/docker/build.sh`` builds
``clarke-framework:ci``). Without them the tests skip, unless ``CLARKE_REQUIRE_DOCKER=1``
(CI), which turns the skip into a failure.
"""

from __future__ import annotations

import json
import os
import subprocess
import time

import msgpack
import pytest

from common import keys
from docker_harness import IMAGE, at_goals, clarke_goals, docker_unavailable
from zenoh_harness import ROOT, Bus, free_port, wait_for

pytestmark = pytest.mark.docker
GOALS_A = {0: (1.0, 0.5), 1: (0.6, 2.0), 2: (0.8, -1.2), 3: (0.5, 3.0)}   # bend phi, plane theta [rad]
GOALS_B = {0: (0.4, -2.0), 1: (1.1, 0.3), 2: (0.3, 1.0), 3: (0.9, -0.5)}


class Compose:
    def __init__(self, port: int):
        self.env = dict(os.environ, CLARKE_IMAGE=IMAGE, CLARKE_ZENOH_PORT=str(port), CLARKE_STATS_PERIOD_S="0.5")
        self.base = ["docker", "compose", "-f", str(ROOT / "docker" / "compose.yaml"), "-p", f"clarketest{port}"]

    def __call__(self, *args, timeout=180, check=True):
        proc = subprocess.run(self.base + list(args), env=self.env, capture_output=True, text=True, timeout=timeout)
        if check and proc.returncode != 0:
            raise AssertionError(f"docker compose {' '.join(args)} failed:\n{proc.stdout}\n{proc.stderr}")
        return proc


@pytest.fixture(scope="module")
def system():
    problem = docker_unavailable()
    if problem:
        if os.environ.get("CLARKE_REQUIRE_DOCKER") == "1":
            pytest.fail(f"CLARKE_REQUIRE_DOCKER=1 but {problem}", pytrace=False)
        pytest.skip(problem)
    port = free_port()
    compose = Compose(port)
    t_up = time.monotonic()
    compose("up", "-d")
    bus = Bus(f"tcp/127.0.0.1:{port}")
    bus.subscribe("clarke/demo/**")
    try:
        wait_for(lambda: (s := bus.stats("demo", "bridge")) and s["detail"].get("frames_sent", 0) > 0 and s,
                         120, "the bridge's first command frame")
        # frames_sent > 0 is seen at the next stats message: at most one stats period after the frame.
        bus.time_to_first_frame_s = time.monotonic() - t_up
        yield compose, bus
    finally:
        logs = compose("logs", "--no-color", check=False).stdout
        out = ROOT / "out" / "docker"
        out.mkdir(parents=True, exist_ok=True)
        (out / "compose.log").write_text(logs)
        bus.close()
        compose("down", "-v", "--timeout", "5", check=False)


def _goto(bus, goals) -> dict:
    request = msgpack.packb({"v": 1, "goals": clarke_goals(goals)})
    for _ in range(50):
        replies = [msgpack.unpackb(r.ok.payload.to_bytes()) for r in
                   bus.session.get(keys.planner_request_key("demo"), payload=request, timeout=3) if r.ok is not None]
        if replies:
            return replies[0]
        time.sleep(0.2)
    raise AssertionError("the planner container never answered")


def test_all_four_segments_reach_their_goals(system):
    """compose up brings up router, recorder, bridge, controller, trajectory and planner; a goto moves all four segments to their goals."""
    compose, bus = system
    print(f"compose up -> first command frame: {bus.time_to_first_frame_s:.1f} s")
    reply = _goto(bus, GOALS_A)
    assert reply["ok"], reply
    wait_for(lambda: at_goals(bus, GOALS_A), reply["duration"] + 15, "all segments at their goals")
    ps = compose("ps", "--format", "json").stdout
    names = {json.loads(line)["Service"] for line in ps.splitlines() if line.strip()} if ps.lstrip().startswith("{") \
        else {c["Service"] for c in json.loads(ps)}
    assert {"router", "recorder", "bridge", "controller", "trajectory", "planner"} <= names


def test_stopping_and_restarting_the_controller_container_holds_then_resumes(system):
    """While the controller container is stopped the bridge holds; started again, the system resumes and reaches new goals."""
    compose, bus = system
    reply = _goto(bus, GOALS_B)
    assert reply["ok"], reply
    time.sleep(1.0)
    compose("stop", "--timeout", "5", "controller")
    st = wait_for(lambda: (s := bus.stats("demo", "bridge")) and s["status"].startswith("holding") and s, 10,
                  "the bridge holding")
    assert set(st["detail"]["holding"]) == {0, 1, 2, 3}
    n = len(bus.get(keys.segment_key("demo", 0, "command")))
    time.sleep(1.0)
    assert len(bus.get(keys.segment_key("demo", 0, "command"))) == n, "no commands while the controller is stopped"
    compose("start", "controller")
    wait_for(lambda: bus.stats("demo", "bridge")["status"] == "ok", 60, "the bridge commanding again")
    reply = _goto(bus, GOALS_B)                           # from wherever the hold left the robot
    assert reply["ok"], reply
    wait_for(lambda: at_goals(bus, GOALS_B), reply["duration"] + 20, "all segments at the new goals")


def test_containers_report_healthy_through_their_liveliness(system):
    """Docker's health check (clarke health, the service's liveliness token) turns every container healthy."""
    compose, _ = system

    def health():
        ids = compose("ps", "-q").stdout.split()
        states = [subprocess.run(["docker", "inspect", "--format", "{{.State.Health.Status}}", i],
                                 capture_output=True, text=True).stdout.strip() for i in ids]
        return states if states and all(s == "healthy" for s in states) else None
    assert wait_for(health, 90, "healthy containers", interval=2)
