"""Three hosts as network namespaces, secured: the paper's motion with an intruder on the ``view`` host.

Real parts throughout: ``ip netns`` hosts on a bridge (:mod:`testbed.hosts`), two Zenoh routers
linked by mutual TLS, every service a separate process authenticated by its own user, the
access control generated from :data:`common.security.ROLES`. The intruder
(``intruder.py``) runs in the ``view`` namespace while the segments move; the test then
checks what it achieved against what the services counted, what the recorder (subscribed to
everything) recorded, and where the motion ended.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import pytest

from certificates.certs import make_certs
from orchestration.demo import run_demo
from orchestration.deploy import status_report

from zenoh_harness import ROOT

pytestmark = [pytest.mark.integration, pytest.mark.netns]
INTRUDER = Path(__file__).with_name("intruder.py")
MARK_SEQ = 1_000_000_000
LEGIT = ["bridge", "controller", "planner", "recorder", "router", "router", "trajectory"]


def _root_namespace() -> tuple[str, str]:
    links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout
    addrs = subprocess.run(["ip", "-o", "addr"], capture_output=True, text=True).stdout
    return re.sub(r"\s+", " ", links), addrs


def _listeners(net, host: str) -> list[tuple[str, int]]:
    """(local address:port, pid) of every listening TCP socket inside ``host``."""
    out = net.run(host, ["ss", "-ltnpH"], capture_output=True, text=True).stdout
    found = []
    for line in out.splitlines():
        parts = line.split()
        pid = re.search(r"pid=(\d+)", line)
        found.append((parts[3], int(pid.group(1)) if pid else -1))
    return found


def _intruder(net, spec: dict, wait: bool = True):
    argv = [sys.executable, str(INTRUDER), json.dumps(spec), str(ROOT)]
    proc = net.popen(spec.pop("_host", "view"), argv, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    line = proc.stdout.readline()
    if wait:
        proc.wait(timeout=60)
    assert line, f"the intruder printed nothing (exit {proc.poll()})"
    return json.loads(line), proc


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    out = tmp_path_factory.mktemp("secured")
    rogue = make_certs(out / "rogue", {"rogue": []}, ca_name="not the deployment's CA", clients=["view"])["ca"]["cert"].parent
    before_root = _root_namespace()
    found: dict = {}

    def attack(run):
        net, placement = run.net, run.placement
        env = dict(os.environ)
        found["before"] = status_report(placement, env, wait_s=1.0)
        routers = {run.procs.get(n).pid for n in ("router-robot", "router-ops")}
        found["listeners"] = {h: _listeners(net, h) for h in ("robot", "ops")}
        found["router_pids"] = routers
        sec = str(out / "security")
        probes = {}
        for host in ("robot", "ops"):
            eps = [("tls/" if port.endswith(":7448") else "tcp/") + port for port, _ in found["listeners"][host]]
            probes[host], _ = _intruder(net, {"probe": eps, "security": sec, "_host": host})
        found["probes"] = probes
        spec = {"security": sec, "rogue": str(rogue), "robot": "demo", "hold_s": 4.0,
                "tls_endpoints": [f"tls/{net.address('ops')}:7448", f"tls/{net.address('robot')}:7448"]}
        t = time.monotonic()
        found["intruder"], proc = _intruder(net, spec, wait=False)
        found["attack_s"] = time.monotonic() - t
        time.sleep(1.0)
        found["during"] = status_report(placement, env, wait_s=1.0)
        proc.wait(timeout=60)
        time.sleep(1.2)  # the services' next stats
        found["after"] = status_report(placement, env, wait_s=1.0)
        found["namespaces"] = list(net.namespaces)

    summary = run_demo(out, seed=0, hosts=3, security="on", during_motion=attack, settle_s=2.0)
    found["after_root"] = _root_namespace()
    found["before_root"] = before_root
    return out, summary, found


def _by_service(report) -> dict[str, dict]:
    return {f"{s['service']}/{s['instance']}": s["stats"] for s in report["services"]}


def test_the_secured_motion_across_three_hosts_reaches_its_goals(secured):
    """Bridge and controller on `robot`, planner, trajectory and recorder on `ops`: goals reached within limits."""
    out, summary, found = secured
    o = summary["overall"]
    assert o["hosts"] == 3 and o["security"] == "on"
    assert o["synchronized"] and o["all_within_limits"], o
    for seg in summary["segments"]:
        assert seg["closed_loop"]["final_m"] < 2e-4, seg
        assert seg["closed_loop"]["rms_m"] < seg["open_loop"]["rms_m"], seg
    routers = (out / "router-robot.log").read_text() + (out / "router-ops.log").read_text()
    assert routers.count("security on") == 2 and "linking to tls/" in routers


def test_an_intruder_without_valid_credentials_or_certificate_is_refused_everywhere(secured):
    """No credentials, a wrong password, an unknown user, no or a foreign certificate, plain TCP: all refused, on both routers."""
    _, _, found = secured
    refused = found["intruder"]["refused"]
    assert len(refused) == 2
    for endpoint, tries in refused.items():
        assert tries == {k: True for k in tries} and len(tries) == 6, (endpoint, tries)
    assert all(found["intruder"]["accepted_viewer"].values()), found["intruder"]["accepted_viewer"]


def test_no_service_listens_and_every_listener_needs_a_password(secured):
    """Only the routers listen on `robot` and `ops`; no listener there takes a client without a password."""
    _, _, found = secured
    for host, listeners in found["listeners"].items():
        assert listeners, host
        assert {pid for _, pid in listeners} <= found["router_pids"], (host, listeners)
        assert found["probes"][host] == {ep: True for ep in found["probes"][host]}, (host, found["probes"][host])


def test_a_viewer_can_declare_no_token_or_stats_of_another_role(secured):
    """The intruder's tokens named bridge/controller/planner/recorder never appear in `clarke status`.

    (The viewer role may declare its own token: `clarke run viewer` is a service.)"""
    _, _, found = secured
    assert found["intruder"]["tokens"] == 4
    listed = sorted(s["service"] for s in found["during"]["services"])
    assert listed == LEGIT, listed
    assert not any("intruder" in s["instance"] for s in found["during"]["services"])


def test_an_authenticated_viewer_changes_nothing(secured):
    """10,000 well-formed messages and queries from the viewer: no counter moves, no reply, nothing recorded."""
    out, _, found = secured
    sent = found["intruder"]["sent"]
    assert sum(sent.values()) == 10_000
    assert found["intruder"]["replies"] == {"goto": 0, "faults": 0, "description": 0}
    before, after = _by_service(found["before"]), _by_service(found["after"])
    assert set(before) == set(after)
    for name, stats in before.items():
        # What the intruder's messages would leave if any got through: out of order or replayed
        # (stamps), future, a key not ours; a seq jump or publisher restart (its seq from 1e9);
        # a fault request or goal. `stale` is left out: a loaded machine makes real ones.
        for reason in set(after[name]["rejected"]) | set(stats["rejected"]):
            if reason != "stale":
                assert after[name]["rejected"].get(reason) == stats["rejected"].get(reason), (name, reason)
        for event in set(after[name]["events"]) | set(stats["events"]):
            # (a seq gap is left out like stale: real samples are lost on a loaded machine; the
            # intruder's seq from 1e9 would be a jump)
            if event.endswith(("_seq_jump", "_publisher_restart")) or event.startswith("fault") \
                    or event.startswith("goal"):
                assert after[name]["events"].get(event) == stats["events"].get(event), (name, event)
    traj = [v for k, v in after.items() if k.startswith("trajectory/")][0]
    traj_before = [v for k, v in before.items() if k.startswith("trajectory/")][0]
    assert traj["received"].get("goal") == traj_before["received"].get("goal")
    from mcap.reader import make_reader

    seen = 0
    with open(out / "recording.mcap", "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            seen += 1
            try:
                msg = msgpack.unpackb(message.data, raw=False)
            except Exception:
                continue
            if isinstance(msg, dict) and isinstance(msg.get("seq"), int):
                assert msg["seq"] < MARK_SEQ, (channel.topic, msg)
    assert seen > 10_000


def test_the_namespaces_are_gone_and_the_root_namespace_is_untouched(secured):
    """Every namespace of the run is deleted afterwards; the root namespace's links and addresses are as before."""
    _, _, found = secured
    left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not any(ns in left for ns in found["namespaces"]), left
    assert found["after_root"] == found["before_root"]

