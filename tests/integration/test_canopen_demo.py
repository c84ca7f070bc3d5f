"""`clarke demo --bus-protocol canopen` as a user runs it: real processes, real Zenoh, simulated
CiA 402 drives on python-can's virtual bus inside the bridge process, and its bus log."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from common.drives import robot_drives
from common.robot import paper_demo
from robot_bridge.canopen402 import cia402
from robot_bridge.tools.canopen_log import pdo_values, read_log, summary

from zenoh_harness import ROOT

pytestmark = [pytest.mark.integration, pytest.mark.timing]
ROBOT = paper_demo()
FW = ROBOT.framework
DRIVES = {d.node_id: d for d in robot_drives(ROBOT)}


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("co")
    proc = subprocess.run([sys.executable, "-m", "cli.main", "demo", "--bus-protocol", "canopen", "--out", str(out),
                           "--seed", "1", "--settle", "1.5"], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, proc.stdout, json.loads((out / "summary.json").read_text()), read_log(out / "bus.log")


def test_the_canopen_demo_reaches_the_goals_within_limits(demo):
    out, stdout, summary_, _ = demo
    o = summary_["overall"]
    assert o["bus_protocol"] == "canopen" and o["synchronized"] and o["all_within_limits"], o
    for e in summary_["segments"]:
        assert e["closed_loop"]["final_m"] <= 1e-4, e
        assert e["peak_joint_velocity_m_s"] <= FW.v_max_m_s * (1 + 1e-9)
    assert "canopen protocol" in stdout
    bridge = next(s for s in summary_["services"] if s["service"] == "bridge")
    assert not bridge["stats"]["detail"]["canopen"]["faults"], bridge["stats"]["detail"]["canopen"]


def test_the_bus_log_holds_the_whole_canopen_exchange_and_decodes_with_the_eds(demo):
    _, _, _, frames = demo
    kinds = summary(frames)["frames"]
    for kind in ("nmt", "sync", "rpdo1", "tpdo1", "heartbeat", "sdo_rx", "sdo_tx"):
        assert kinds.get(kind, 0) > 0, kinds
    assert {f.node for f in frames if f.kind == "heartbeat" and f.fields["state"] == cia402.NMT_BOOTUP} == set(DRIVES)
    nmt = [f.fields["command"] for f in frames if f.kind == "nmt"]
    assert nmt[:2] == [0x82, 0x01], nmt          # reset communication, then start
    # Every drive answers SYNC: as many TPDOs per node as SYNCs after it was started, give or take the last.
    syncs = kinds["sync"]
    for node in DRIVES:
        count = sum(1 for f in frames if f.kind == "tpdo1" and f.node == node)
        assert count >= 0.95 * syncs, (node, count, syncs)


def test_rpdos_go_only_to_enabled_drives_and_stay_within_the_workspace(demo):
    _, _, _, frames = demo
    state: dict[int, cia402.State | None] = {}
    for f in frames:
        if f.kind == "tpdo1":
            state[f.node] = cia402.state_of(pdo_values(f)[0])
        elif f.kind == "sdo_tx" and f.data[:1] in (b"\x4b", b"\x4f") and f.data[1:3] == bytes([0x41, 0x60]):
            state[f.node] = cia402.state_of(int.from_bytes(f.data[4:6], "little"))   # SDO upload of 0x6041
        elif f.kind == "rpdo1":
            control, target = pdo_values(f)
            assert state.get(f.node) is cia402.State.OPERATION_ENABLED, (f.t, f.node, state.get(f.node))
            assert control in (cia402.CW_ENABLE_OPERATION, cia402.CW_QUICK_STOP)
            reach = ROBOT.segments[DRIVES[f.node].segment].distance_m[DRIVES[f.node].joint] * FW.phi_max_rad
            assert abs(DRIVES[f.node].metres(target)) <= reach + 1e-6


def test_the_sync_period_holds_on_average(demo):
    _, _, _, frames = demo
    syncs = np.array([f.t for f in frames if f.kind == "sync"])
    mean = np.diff(syncs).mean()
    print(f"SYNC: {len(syncs)} frames, mean interval {mean * 1e3:.3f} ms, {summary(frames)['sync_interval_ms']}")
    assert abs(mean - FW.sample_time_s) <= 0.1 * FW.sample_time_s
