"""Hosts as network namespaces (testbed/hosts.py): real namespaces, veths, a bridge and nft rules; needs root.

Every packet stays inside namespaces the tests create; the root namespace is checked to
gain no interface, address or route, during a run and after it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from common.errors import ClarkeError
from testbed.hosts import Hosts, check_root, remove_stale
from zenoh_harness import ROOT, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.netns]




def _root_ns() -> tuple[set, set, str]:
    """Interface names, (interface, family, address) and the routes of the root namespace."""
    links = {line.split(":")[1].strip().split("@")[0]
             for line in subprocess.run(["ip", "-o", "link"], capture_output=True, text=True, check=True).stdout.splitlines()}
    addrs = {tuple(line.split()[1:4])
             for line in subprocess.run(["ip", "-o", "addr"], capture_output=True, text=True, check=True).stdout.splitlines()}
    routes = subprocess.run(["ip", "route"], capture_output=True, text=True, check=True).stdout
    return links, addrs, routes


def _netns() -> set[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True).stdout
    return {line.split()[0] for line in out.splitlines()}


def test_hosts_ping_each_other_and_root_namespace_gains_nothing():
    before = _root_ns()
    with Hosts() as h:
        assert _root_ns() == before
        subnet = h.address("robot").rsplit(".", 1)[0] + "."
        assert not any(a[2].startswith(subnet) for a in before[1])
        assert [h.address(n).rsplit(".", 1)[1] for n in h.names] == ["1", "2", "3"]
        assert {h.netns(n) for n in h.names} <= _netns()
        for a, b in (("robot", "ops"), ("ops", "view"), ("view", "robot")):
            r = h.ping(a, b, count=5, interval=0.02)
            assert r.received == 5, (a, b, r)
        eth0 = h.run("ops", ["ip", "-o", "-4", "addr", "show", "dev", "eth0"], capture_output=True, text=True).stdout
        assert f"{h.address('ops')}/24" in eth0
        names = set(h.namespaces)
    assert not names & _netns()
    assert _root_ns() == before


def test_partition_stops_ping_and_heal_restores_it():
    with Hosts() as h:
        h.partition("robot")
        assert h.ping("ops", "robot", count=3, interval=0.02, timeout=0.3).received == 0
        assert h.ping("ops", "view", count=3, interval=0.02).received == 3
        h.heal("robot")
        assert h.ping("ops", "robot", count=5, interval=0.02).received == 5

        h.partition("robot", "ops")
        assert h.ping("ops", "robot", count=3, interval=0.02, timeout=0.3).received == 0
        assert h.ping("robot", "ops", count=3, interval=0.02, timeout=0.3).received == 0
        assert h.ping("robot", "view", count=3, interval=0.02).received == 3
        assert h.ping("ops", "view", count=3, interval=0.02).received == 3
        h.heal("ops", "robot")
        assert h.ping("robot", "ops", count=5, interval=0.02).received == 5
        assert h.ping("ops", "robot", count=5, interval=0.02).received == 5


def test_set_loss_drops_about_the_set_fraction_both_ways():
    """5% each way on robot's link: a round trip fails with 1 - 0.95**2 = 9.75% (sd 0.9% over 1000)."""
    with Hosts() as h:
        h.set_loss("robot", 5)
        r = h.ping("ops", "robot", count=1000, interval=0.005, timeout=0.5)
        assert 0.03 <= r.loss <= 0.20, r.loss
        h.set_loss("robot", 0)
        assert h.ping("ops", "robot", count=200, interval=0.005).loss == 0.0
        assert "clarke_faults" not in h.run("robot", ["nft", "list", "tables"], capture_output=True, text=True).stdout


def test_close_removes_namespaces_when_the_block_raises():
    with pytest.raises(RuntimeError, match="boom"):
        with Hosts() as h:
            names = set(h.namespaces)
            assert names <= _netns()
            raise RuntimeError("boom")
    assert not names & _netns()
    h.close()  # idempotent


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def _comm(pid: int) -> str:
    with open(f"/proc/{pid}/comm") as f:
        return f.read().strip()


def test_close_stops_processes_started_in_hosts():
    with Hosts() as h:
        polite = h.popen("robot", ["sleep", "60"])
        # Ignores SIGTERM, and so does its child, which popen never saw.
        stubborn = h.popen("ops", ["sh", "-c", "trap '' TERM; sleep 60 & echo $!; wait"], stdout=subprocess.PIPE, text=True)
        orphan = int(stubborn.stdout.readline())
        # ip netns exec execs: the Popen becomes the process itself (``ip`` until it has entered
        # the namespace and exec'd, which took longer than reading the shell's line in one CI run)
        wait_for(lambda: _comm(polite.pid) == "sleep", 5, "ip netns exec replaced by sleep in the same pid")
        h.close(timeout=0.5)
    assert polite.returncode == -signal.SIGTERM
    assert stubborn.returncode == -signal.SIGKILL
    wait_for(lambda: _gone(orphan), 5, "the shell's child killed with its namespace")


def test_sigterm_cleans_up_a_process_using_hosts():
    code = ("import sys, time\nfrom testbed.hosts import Hosts\nh = Hosts(prefix='clksig')\n"
            "print(' '.join(h.namespaces), flush=True)\ntime.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        names = set(proc.stdout.readline().split())
        assert len(names) == 4 and names <= _netns()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == -signal.SIGTERM
    finally:
        proc.kill()
        proc.wait()
    assert not names & _netns()


def test_remove_stale_deletes_namespaces_of_dead_pids_only():
    dead = subprocess.Popen(["true"])
    dead.wait()
    gone, alive = f"clkst{dead.pid}-x", "clkst1-y"  # pid 1 is always alive
    for ns in (gone, alive):
        subprocess.run(["ip", "netns", "add", ns], check=True)
    try:
        assert remove_stale("clkst") == [gone]
        assert alive in _netns() and gone not in _netns()
    finally:
        subprocess.run(["ip", "-force", "-batch", "-"], input=f"netns del {gone}\nnetns del {alive}\n",
                       capture_output=True, text=True)


def test_check_root_names_the_need(monkeypatch):
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    with pytest.raises(ClarkeError, match=r"needs root \(network namespaces\); run it as root"):
        check_root()
