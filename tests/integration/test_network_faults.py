"""The secured three-host motion under network faults: delay, loss, partition, a frozen controller, a router restart.

Each case runs the paper's motion (``run_demo(hosts=3, security="on")``) and injects its fault
1.5 s into the motion, from the ``during_motion`` hook:

- delay with jitter on the routers' TLS link (``testbed/delay_proxy.py`` between them; this
  kernel has no netem): every message between ``ops`` and ``robot`` (desired states one way,
  measurements the other) is held that long, in order;
- loss: nftables drops packets of ``robot``'s link at random, both ways. The link is TCP, so a
  lost segment is retransmitted: loss shows as delay spikes of a retransmission timeout;
- partition: nftables drops everything between ``ops`` and ``robot`` for 2 s;
- a frozen controller: SIGSTOP for 2 s, then SIGCONT;
- the ``ops`` router killed (SIGKILL) and started again.

Measured per case and printed (``-s`` shows them; the session note has the table): RMS and
final tracking error per segment, the controller's and bridge's reactions (holds, stale
rejections) and the hold / recovery times. Asserted: the goals are reached within limits, and
each fault gets the reaction the design promises.
"""

from __future__ import annotations

import json
import os
import re
import signal
import time
from datetime import datetime, timezone

import pytest

from orchestration.demo import run_demo
from orchestration.deploy import status_report

pytestmark = [pytest.mark.integration, pytest.mark.netns]
FAULT_AT_S = 1.5
RESULTS: dict[str, dict] = {}


def _stats(report, service: str) -> dict:
    return next(s["stats"] for s in report["services"] if s["service"] == service)


def _delta(before: dict, after: dict, table: str) -> dict:
    keys = set(before.get(table, {})) | set(after.get(table, {}))
    out = {k: after.get(table, {}).get(k, 0) - before.get(table, {}).get(k, 0) for k in keys}
    return {k: v for k, v in out.items() if v}


def _log_times(path, pattern: str) -> list[float]:
    """Wall-clock times of the log lines matching ``pattern`` (the service log's timestamp, UTC)."""
    times = []
    for line in path.read_text().splitlines():
        if re.search(pattern, line):
            stamp = datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").replace(tzinfo=timezone.utc)
            times.append(stamp.timestamp())
    return times


def _run(tmp_path, name: str, inject, link_proxy: bool = False, settle_s: float = 3.0):
    marks: dict = {}

    def hook(run):
        env = dict(os.environ)
        time.sleep(FAULT_AT_S)
        marks["before"] = status_report(run.placement, env, wait_s=0.6)
        inject(run, marks)
        marks["after"] = status_report(run.placement, env, wait_s=0.6)

    summary = run_demo(tmp_path, seed=0, hosts=3, security="on", link_proxy=link_proxy, during_motion=hook,
                       settle_s=settle_s)
    segs = summary["segments"]
    result = {"rms_mm": [round(s["closed_loop"]["rms_m"] * 1e3, 4) for s in segs],
              "final_mm": [round(s["closed_loop"]["final_m"] * 1e3, 4) for s in segs],
              "open_rms_mm": [round(s["open_loop"]["rms_m"] * 1e3, 4) for s in segs],
              **{k: v for k, v in marks.items() if k not in ("before", "after")}}
    if marks.get("before") and marks.get("after"):
        for service in ("controller", "bridge", "trajectory"):
            b, a = _stats(marks["before"], service), _stats(marks["after"], service)
            result[service] = {t: _delta(b, a, t) for t in ("events", "rejected", "dropped") if _delta(b, a, t)}
    RESULTS[name] = result
    print(f"\n== fault {name}: {json.dumps(result)}")
    assert summary["overall"]["synchronized"] and summary["overall"]["all_within_limits"], summary["overall"]
    return summary, result


def _link_fault(delay_ms: float, jitter_ms: float, hold_s: float = 4.0):
    def inject(run, marks):
        marks["proxy"] = run.placement.proxy(delay_ms=delay_ms, jitter_ms=jitter_ms)
        time.sleep(hold_s)
        marks["proxy_stats"] = {k: v for k, v in run.placement.proxy(stats=True).items()
                                if k in ("max_queued_delay_ms", "bytes_to_upstream", "bytes_from_upstream")}
        run.placement.proxy(delay_ms=0, jitter_ms=0)
    return inject


@pytest.mark.parametrize("delay_ms,jitter_ms", [(2.0, 1.0), (10.0, 0.0)], ids=["2ms+-1ms", "10ms"])
def test_delay_on_the_routers_link_keeps_the_motion(tmp_path, delay_ms, jitter_ms):
    """Desired states and measurements arrive that much later: the goals are still reached (figures printed)."""
    summary, result = _run(tmp_path, f"delay {delay_ms:g}+-{jitter_ms:g} ms", _link_fault(delay_ms, jitter_ms),
                           link_proxy=True)
    assert result["proxy_stats"]["max_queued_delay_ms"] >= delay_ms   # the fault was there
    for seg in summary["segments"]:
        assert seg["closed_loop"]["final_m"] < 2e-4, seg


@pytest.mark.parametrize("percent", [1.0, 5.0])
def test_packet_loss_on_the_robots_link_keeps_the_motion(tmp_path, percent):
    """TCP retransmits: a lost segment delays what follows by a retransmission timeout; the goals are still reached."""
    def inject(run, marks):
        run.net.set_loss("robot", percent)
        time.sleep(4.0)
        run.net.set_loss("robot", 0)

    summary, result = _run(tmp_path, f"loss {percent:g}%", inject)
    for seg in summary["segments"]:
        assert seg["closed_loop"]["final_m"] < 2e-4, seg


def test_a_partition_of_ops_from_robot_holds_then_resumes(tmp_path):
    """2 s without desired states: the controller holds the last one (no feed-forward), then follows again."""
    def inject(run, marks):
        run.net.partition("ops", "robot")
        marks["partition_at"] = time.time()
        time.sleep(2.0)
        run.net.heal("ops", "robot")
        marks["healed_at"] = time.time()
        time.sleep(2.0)

    summary, result = _run(tmp_path, "partition 2 s", inject, settle_s=4.0)
    assert result["controller"]["events"].get("desired_stale_hold", 0) > 0, result
    for seg in summary["segments"]:
        assert seg["closed_loop"]["final_m"] < 2e-4, seg


def test_a_frozen_controller_is_held_by_the_bridge_and_its_stale_output_is_not_acted_upon(tmp_path):
    """SIGSTOP 2 s: the bridge holds within command_timeout_s; after SIGCONT old measurements are rejected, not used."""
    def inject(run, marks):
        run.procs.kill("controller", signal.SIGSTOP)
        marks["stopped_at"] = time.time()
        time.sleep(2.0)
        run.procs.kill("controller", signal.SIGCONT)
        marks["continued_at"] = time.time()
        time.sleep(1.0)

    summary, result = _run(tmp_path, "controller SIGSTOP 2 s", inject)
    holds = [t for t in _log_times(tmp_path / "bridge.log", "holding the last safe target") if t >= result["stopped_at"]]
    resumed = [t for t in _log_times(tmp_path / "bridge.log", "commands resumed") if t >= result["continued_at"]]
    assert holds and resumed, (holds, resumed)
    result["hold_after_s"] = round(min(holds) - result["stopped_at"], 3)
    result["resumed_after_s"] = round(min(resumed) - result["continued_at"], 3)
    print(f"== frozen controller: held {result['hold_after_s']} s after SIGSTOP, "
          f"commanding again {result['resumed_after_s']} s after SIGCONT")
    assert result["hold_after_s"] <= 0.1 + 0.05 + 0.01, result   # command_timeout_s + a watchdog period + log ms
    # What the controller had queued while frozen is 2 s old: rejected as stale, never a command.
    assert result["controller"]["rejected"].get("stale", 0) > 0, result
    for seg in summary["segments"]:
        assert seg["closed_loop"]["final_m"] < 2e-4, seg


def test_the_services_reconnect_after_their_router_restarts(tmp_path):
    """kill -9 of the ops router, started again 1 s later: planner, trajectory and recorder are back by themselves."""
    def inject(run, marks):
        run.procs.kill("router-ops")
        killed = time.time()
        time.sleep(1.0)
        run.procs.restart("router-ops")
        restarted = time.time()
        env = dict(os.environ)
        want = ["bridge", "controller", "planner", "recorder", "router", "router", "trajectory"]
        while time.time() - restarted < 30:
            report = status_report(run.placement, env, wait_s=0.5)
            if report and sorted(s["service"] for s in report["services"]) == want and \
                    _stats(report, "controller").get("status") == "ok":
                break
        marks["reconnected_after_s"] = round(time.time() - restarted, 2)
        marks["outage_s"] = round(time.time() - killed, 2)

    summary, result = _run(tmp_path, "ops router kill -9 + restart", inject, settle_s=4.0)
    print(f"== router restart: every service listed and the controller ok {result['reconnected_after_s']} s "
          f"after the restart")
    assert result["reconnected_after_s"] < 20, result
    for seg in summary["segments"]:
        assert seg["closed_loop"]["final_m"] < 2e-4, seg
