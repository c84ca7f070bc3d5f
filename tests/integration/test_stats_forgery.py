"""Every role tries to speak for every other service's status, against a secured system (issue 26, finding 3).

Real parts: one Zenoh router on loopback with the security profile on (users and the access
control generated from :data:`common.security.ROLES`; one router, so no TLS is needed), and the
bridge (its simulated bus in-process), controller, trajectory, planner, recorder and the
Foxglove viewer as processes, each authenticated as its own role. ``stats_forger.py``, another
process, opens one session per role (each with that role's credentials) and puts forged stats:
on its own stats key naming every other service and that service's real instance, on its own
key with the real bridge's instance as the instance chunk, on the other service's own key, and
below ``stats/`` through its other put rights.

Meanwhile ``clarke status --json``, ``clarke status``, ``clarke health``, the demo's calls
(:class:`services.status.LiveWatch`, :func:`services.status.collect_status`) and a Foxglove
WebSocket client on ``/status`` must show what they show without the forger: the real
instances, their real pids and statuses. Each attempt is counted: by ``clarke status`` per
sender its key names (``rejected_stats_from``), and by the viewer exactly (``rejected``
``stats_identity``: one per forged message the router let through).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
import zenoh
from websockets.sync.client import connect

from common.config import Settings
from common.robot import paper_demo
from common.security import ROLES, acl
from certificates.certs import make_credentials
from services.status import LiveWatch, collect_status
from zenoh_harness import ROOT, Processes, free_port, wait_for

pytestmark = pytest.mark.integration
FORGER = Path(__file__).with_name("stats_forger.py")
REAL = ("bridge", "controller", "planner", "recorder", "router", "trajectory", "viewer")
ROUNDS, PERIOD_S = 200, 0.1


def _allowed(role: str, key: str) -> bool:
    """Whether the access control lets ``role`` put on ``key`` (what reaches a subscriber)."""
    table = acl("demo", [])
    rules = {r["id"]: r for r in table["rules"]}
    policy = next(p for p in table["policies"] if p["subjects"] == [role])
    return any(zenoh.KeyExpr(e).intersects(zenoh.KeyExpr(key)) for rid in policy["rules"]
               for e in rules[rid]["key_exprs"]
               if "put" in rules[rid]["messages"] and "ingress" in rules[rid]["flows"] and rid != "egress-all")


def _viewer_rejected(settings) -> dict:
    report = collect_status(paper_demo(), settings, wait_s=0.6)
    viewer = next(s for s in report["services"] if s["service"] == "viewer")
    return viewer["stats"].get("rejected", {})


@pytest.fixture(scope="module")
def attacked(tmp_path_factory):
    from test_viewer import Client    # the Foxglove WebSocket client of the viewer's test

    tmp = tmp_path_factory.mktemp("stats-identity")
    users = make_credentials(tmp / "security", list(ROLES))
    procs = Processes(f"tcp/127.0.0.1:{free_port()}", tmp)
    secured = {"security": "on", "security_dictionary_file": users["dictionary.txt"]}
    procs.start("router", **secured)
    time.sleep(0.5)
    port = free_port()
    pids = {"router": procs.procs[0][1].pid}
    for name in REAL:
        if name == "router":
            continue
        extra = {"viewer_port": port} if name == "viewer" else {"recorder_path": tmp / "rec.mcap"} \
            if name == "recorder" else {}
        pids[name] = procs.start(name, **secured, security_credentials_file=users[name], **extra).pid
    as_viewer = {**secured, "security_credentials_file": users["viewer"]}
    settings = replace(Settings(), zenoh_connect=(procs.endpoint,), security="on",
                       security_credentials_file=str(users["viewer"]), stats_period_s=0.25)

    def status_json(wait="1.5"):
        done = procs.run_cli("status", "--json", "--wait", wait, **as_viewer)
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)

    found: dict = {"pids": pids}
    forger = None
    try:
        wait_for(lambda: {s["service"] for s in status_json("0.6")["services"] if s["stats"]} >= set(REAL), 90,
                 "every service live with stats")
        found["before"] = status_json()
        found["viewer_before"] = _viewer_rejected(settings)
        targets = {name: None for name, role in ROLES.items() if role.service}
        targets.update({s["service"]: s["instance"] for s in found["before"]["services"]})
        found["targets"] = targets
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                     open_timeout=10, max_size=None) as ws:
            client = Client(ws)
            client.pump(1.0)
            client.subscribe(["/status"])
            client.pump(1.0)
            spec = {"endpoint": procs.endpoint, "users": str(tmp / "security" / "users"), "robot": "demo",
                    "targets": targets, "rounds": ROUNDS, "period_s": PERIOD_S}
            forger = subprocess.Popen([sys.executable, str(FORGER), json.dumps(spec), str(ROOT)],
                                      stdout=subprocess.PIPE, text=True, cwd=ROOT)
            assert json.loads(forger.stdout.readline()) == {"ready": True}
            t_forging = time.time_ns()
            pump = threading.Thread(target=client.pump, args=(ROUNDS * PERIOD_S,), daemon=True)
            pump.start()
            time.sleep(0.5)
            found["during"] = status_json()
            text = procs.run_cli("status", "--wait", "1.5", **as_viewer)
            found["text"] = (text.returncode, text.stdout, text.stderr)
            health = procs.run_cli("health", "--service", "bridge", "--pid", str(pids["bridge"]), **as_viewer)
            found["health"] = (health.returncode, health.stdout, health.stderr)
            with LiveWatch(paper_demo(), settings) as watch:
                found["live"] = wait_for(lambda: watch.live() >= set(REAL) and watch.live(), 10, "LiveWatch")
            found["demo_report"] = collect_status(paper_demo(), settings, wait_s=1.0)
            found["forging_ended"] = forger.poll() is not None
            last = forger.stdout.readline()
            assert forger.wait(timeout=60) == 0
            found["sent"] = json.loads(last)["sent"]
            pump.join(timeout=ROUNDS * PERIOD_S + 10)
            found["status_messages"] = [m for t, lt, m in client.messages if t == "/status" and lt >= t_forging]
        expected = sum(n for role, sent in found["sent"].items() for key, n in sent.items() if _allowed(role, key))
        found["expected_viewer"] = expected
        deadline = time.monotonic() + 20     # until the viewer's stats have counted them all (tested below)
        while _viewer_rejected(settings).get("stats_identity", 0) < expected and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(0.6)
        found["viewer_final"] = _viewer_rejected(settings)
        found["after"] = status_json()
        yield found
    finally:
        if forger is not None and forger.poll() is None:
            forger.kill()
            forger.wait()
        times = procs.stop_all()
        assert all(t < 5 for t in times.values()), times


def _by_service(report) -> dict[str, dict]:
    return {s["service"]: s for s in report["services"]}


def test_the_forger_was_still_forging_while_the_tools_looked(attacked):
    assert not attacked["forging_ended"]
    sent = attacked["sent"]
    assert set(sent) == set(ROLES) and all(sum(v.values()) >= ROUNDS for v in sent.values())


@pytest.mark.parametrize("when", ["during", "after"])
def test_clarke_status_shows_the_real_instances_with_their_real_stats(attacked, when):
    """Same instances as before the forger; every service's stats carry its own process's pid and no forged status."""
    before, report = _by_service(attacked["before"]), _by_service(attacked[when])
    assert sorted(report) == sorted(REAL)
    for name, entry in report.items():
        assert entry["instance"] == before[name]["instance"], name
        assert entry["stats"]["pid"] == attacked["pids"][name], (name, entry["stats"].get("status"))
        assert entry["stats"]["service"] == name and entry["stats"]["instance"] == entry["instance"]
        assert "forged" not in entry["status"], (name, entry["status"])


def test_clarke_status_counts_each_attempt_by_the_sender_its_key_names(attacked):
    report = attacked["during"]
    counted, bridge = report["rejected_stats_from"], attacked["targets"]["bridge"]
    others = len([t for t in attacked["targets"]]) - 1
    for role, r in ROLES.items():
        if r.service:
            assert counted.get(f"{role}/forged-{role}", 0) >= others, (role, counted)
            if role != "bridge":
                assert counted.get(f"{role}/{bridge}", 0) >= 1, (role, counted)
        else:    # no stats rights at all: the router dropped every attempt, nothing arrived to count
            assert not any(k.startswith(f"{role}/") for k in counted), (role, counted)
    below = [k for k in counted if not k.split("/")[0] in ROLES]
    assert "clarke/demo/stats/external/bridge/state" in below and "clarke/demo/stats/measured" in below, below
    assert set(report["rejected_stats"]) <= {"service_mismatch", "not_a_stats_key"}, report["rejected_stats"]
    assert report["rejected_stats"]["service_mismatch"] > 0 and report["rejected_stats"]["not_a_stats_key"] > 0
    assert attacked["before"]["rejected_stats"] == {}


def test_the_text_of_clarke_status_names_the_rejections_and_no_forged_status(attacked):
    code, out, err = attacked["text"]
    assert code == 0, err
    assert not [x for x in out.splitlines() if "forged" in x and not x.startswith("stats rejected")], out
    line = [x for x in out.splitlines() if x.startswith("stats rejected")]
    assert len(line) == 1 and "service_mismatch" in line[0] and "viewer/forged-viewer" in line[0], out
    bridge = [x for x in out.splitlines() if x.strip().startswith("bridge ")]
    assert len(bridge) == 1 and attacked["targets"]["bridge"] in bridge[0], out


def test_clarke_health_is_unchanged(attacked):
    code, out, err = attacked["health"]
    assert code == 0 and "alive" in out and "NOT" not in out, (out, err)


def test_the_demos_wait_and_report_see_only_the_real_services(attacked):
    """The demo waits on LiveWatch and reports collect_status: the same services, real pids, counted forgeries."""
    assert attacked["live"] == set(REAL)
    report = _by_service(attacked["demo_report"])
    assert sorted(report) == sorted(REAL)
    for name, entry in report.items():
        assert entry["stats"]["pid"] == attacked["pids"][name] and "forged" not in entry["status"], name
    assert sum(attacked["demo_report"]["rejected_stats"].values()) > 0


def test_the_viewers_status_channel_shows_only_real_instances(attacked):
    real = {(s["service"], s["instance"]) for s in attacked["before"]["services"]}
    msgs = attacked["status_messages"]
    assert len(msgs) >= 10, len(msgs)
    assert {(m["service"], m["instance"]) for m in msgs} <= real
    assert not [m for m in msgs if "forged" in m["status"]]
    assert {m["service"] for m in msgs} >= {"bridge", "controller", "viewer"}


def test_the_viewer_counts_every_forgery_the_router_let_through_exactly(attacked):
    """One ``stats_identity`` rejection per forged message on a key the role may put; the router drops the rest."""
    expected = attacked["expected_viewer"]
    sent = sum(n for v in attacked["sent"].values() for n in v.values())
    assert 0 < expected < sent
    assert attacked["viewer_before"].get("stats_identity", 0) == 0
    assert attacked["viewer_final"].get("stats_identity", 0) == expected, (attacked["viewer_final"], expected)
