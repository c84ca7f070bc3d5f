"""A recorder killed with kill -9 loses at most the last second: real router, real recorder processes, real Zenoh on loopback.

The test publishes valid ``measured`` messages at about 400 msg/s with known ``seq`` and
``stamp`` from an in-test peer, kills ``clarke run recorder`` with SIGKILL at seeded random
times between 1.5 s and 6 s after the first message, runs ``clarke recover`` on what the
recorder left, and requires every message published more than 1 s before the kill in the
recovered file, byte for byte, and nothing that was not published.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from common import keys, schema
from zenoh_harness import ROOT, wait_for

pytestmark = pytest.mark.integration
KEY = keys.segment_key("demo", 0, "measured")
RATE_HZ = 400.0
RUNS = 5
LOSS_BOUND_S = 1.0


def _publish_until_killed(publisher, recorder: subprocess.Popen, kill_after_s: float, seq0: int):
    """Publish at RATE_HZ, SIGKILL the recorder after ``kill_after_s``; return ({seq: (monotonic put time, payload)}, kill time)."""
    sent = {}
    t0 = time.monotonic()
    k = 0
    while (now := time.monotonic()) - t0 < kill_after_s:
        seq = seq0 + k
        payload = schema.encode("measured", seq, time.time_ns(), position=[1e-3, -2e-3], joints=[0.0] * 5)
        publisher.put(payload)
        sent[seq] = (now, payload)
        k += 1
        time.sleep(max(0.0, t0 + k / RATE_HZ - time.monotonic()))
    killed_at = time.monotonic()
    recorder.send_signal(signal.SIGKILL)
    recorder.wait(timeout=5)
    return sent, killed_at


def test_kill_9_of_the_recorder_loses_nothing_older_than_one_second(net, bus, tmp_path):
    """After SIGKILL at any of five random times, `clarke recover` returns every message published more than 1 s before the kill."""
    rng = np.random.default_rng(20261216)
    kill_times = rng.uniform(1.5, 6.0, RUNS)
    publisher = bus.session.declare_publisher(KEY, congestion_control=zenoh.CongestionControl.BLOCK)
    recoveries, report = [], []
    try:
        seq0 = 0
        for run, kill_after_s in enumerate(kill_times):
            path = tmp_path / f"run{run}.mcap"
            recorder = net.start("recorder", recorder_path=str(path))
            wait_for(lambda: publisher.matching_status.matching, 20.0, f"run {run}: the recorder's subscription")
            sent, killed_at = _publish_until_killed(publisher, recorder, float(kill_after_s), seq0)
            assert recorder.returncode == -signal.SIGKILL
            seq0 += len(sent)
            recover = subprocess.Popen([sys.executable, "-m", "cli.main", "recover", str(path), "--out",
                                        str(tmp_path / f"run{run}-fixed.mcap")], cwd=ROOT, text=True,
                                       stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            recoveries.append((run, kill_after_s, sent, killed_at, recover))
            wait_for(lambda: not publisher.matching_status.matching, 10.0, f"run {run}: the killed recorder to vanish")
    finally:
        publisher.undeclare()

    for run, kill_after_s, sent, killed_at, recover in recoveries:
        out, err = recover.communicate(timeout=60)
        assert recover.returncode == 0, f"run {run}: clarke recover failed: {out}{err}"
        assert "is truncated" in out and "recovered" in out, out
        recovered = {}
        with open(tmp_path / f"run{run}-fixed.mcap", "rb") as f:
            reader = make_reader(f)
            assert reader.get_summary() is not None
            assert any(m.name == "clarke.robot" for m in reader.iter_metadata())
            for _, channel, message in reader.iter_messages(topics=[KEY]):
                recovered[msgpack.unpackb(message.data)["seq"]] = message.data
        old = [seq for seq, (t, _) in sent.items() if t < killed_at - LOSS_BOUND_S]
        missing = [seq for seq in old if seq not in recovered]
        assert not missing, (f"run {run} (kill after {kill_after_s:.2f} s): {len(missing)} of {len(old)} messages "
                             f"older than {LOSS_BOUND_S} s are missing, first {missing[:5]}")
        assert all(seq in sent and sent[seq][1] == data for seq, data in recovered.items())
        newest = max((sent[seq][0] for seq in recovered), default=killed_at - kill_after_s)
        report.append(f"kill after {kill_after_s:.2f} s: {len(recovered)}/{len(sent)} recovered, "
                      f"newest {killed_at - newest:.3f} s before the kill")
    print("\n".join(report))
