"""The CANopen HIL system (candump, router, drive-sim, bridge, chain on one vcan interface), shared
by test_canopen_hil.py and test_canopen_startup_errors.py; time scale as in test_hil.py."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import msgpack

from common import keys
from common.drives import robot_drives
from common.robot import paper_demo
from robot_bridge.canopen402 import cia402
from robot_bridge.tools.canopen_log import pdo_values, read_log
from zenoh_harness import ROOT, Bus, Processes, free_port, wait_for

IN_VM = os.environ.get("CLARKE_IN_VM") == "1"
# With the control chain: 40 in the VM, twice test_hil.py's 20. A CANopen cycle is 41 frames
# (SYNC, 20 RPDOs, 20 TPDOs) against about 18 of the project's protocol, and at 20 the emulated
# CPUs fell behind: the bridge's receive lagged by seconds and judged drives silent whose
# heartbeats were on time (drive-sim counted 0 missed). CLARKE_CANOPEN_TIME_SCALE overrides it.
TIME_SCALE = float(os.environ.get("CLARKE_CANOPEN_TIME_SCALE", "40" if IN_VM else "1"))
# Without the chain (bridge and drives only: the fault tests), half of that suffices.
FAULT_TIME_SCALE = float(os.environ.get("CLARKE_CANOPEN_FAULT_TIME_SCALE", "20" if IN_VM else "1"))
F = TIME_SCALE
ROBOT = paper_demo()
DRIVES = {d.node_id: d for d in robot_drives(ROBOT)}
TS = 0.01 * F
V_MAX, A_MAX = 0.01 / F, 0.01 / F**2
HEARTBEAT = 0.1 * F
GOALS = {0: (0.35, 0.3), 1: (0.3, 2.0), 2: (0.35, -1.5), 3: (0.25, 3.0)}
# As in test_hil.py: in the VM the chain's data path lags at times; 0.1 mm on a host.
FINAL_TOLERANCE_M = 1e-4 if F == 1 else 1e-3
# Loop gain as in test_hil.py: k_p = 10 (Table I) on a host, 2 in the VM, where the measurements
# the controller closes the loop on are often several samples old; with k_p = 10 the loop is
# unstable from 3 samples of delay (docs/canopen.md), with 2 it is stable to 11.
K_P = 2.0 if IN_VM else 10.0
RESULTS = Path(os.environ.get("CLARKE_VM_RESULTS") or str(ROOT / "out" / "vm"))


def k(segment, kind):
    return keys.segment_key("demo", segment, kind)


def _robot_file(path: Path, f: float) -> Path:
    path.write_text(f"""[robot]
name = "demo"
[framework]
v_max_m_s = {0.01 / f!r}
a_max_m_s2 = {0.01 / f**2!r}
sample_time_s = {0.01 * f!r}
k_p = {K_P!r}
[plant]
time_constant_s = {0.2 * f!r}
noise_amplitude_m = 0.0001
""" + "[[segments]]\nn = 5\nlength_m = 0.07\ndistance_m = 0.01\n" * 4)
    return path


class CanopenSystem:
    """candump, router, drive-sim, the CANopen bridge and the control chain on one vcan interface."""

    def __init__(self, tmp: Path, channel: str, candump: str, chain: bool = True, scale: float = F,
                 heartbeat_samples: float = 10, **extra):
        """``scale``: the time scale of this system (sample time 10 ms x scale, ...);
        ``heartbeat_samples``: the drives' heartbeat period in sample times (10 = 100 ms unscaled).

        In the VM the emulated machine stalls for seconds at times (drive-sim's heartbeats were
        7.7 s apart during a start-up in CI, and the bridge's receive fell behind by more than
        two periods once): the tests that are not about heartbeats use a longer period, so a
        stall is not taken for a dead drive."""
        self.tmp, self.channel = tmp, channel
        self.F = F = scale
        self.TS, self.HEARTBEAT = 0.01 * F, 0.01 * F * heartbeat_samples
        self.procs = Processes(f"tcp/127.0.0.1:{free_port()}", tmp)
        self.settings = dict(
            robot_file=str(_robot_file(tmp / "robot.toml", F)), bus_protocol="canopen", can_interface="socketcan",
            can_channel=channel, command_timeout_s=0.1 * F, heartbeat_period_s=self.HEARTBEAT,
            measured_timeout_s=0.1 * F, desired_timeout_s=0.1 * F, max_age_s=0.5 * F, max_future_s=0.05 * F,
            stats_period_s=0.25 * F, canopen_sdo_timeout_s=0.5 * F, canopen_startup_timeout_s=10.0 * F,
            measured_max_age_samples=3 if F == 1 else 50, log_level="INFO", **extra)
        self.candump_log = tmp / "candump.log"
        self.candump = subprocess.Popen([candump, "-L", channel], stdout=open(self.candump_log, "w"),
                                        stderr=subprocess.DEVNULL)
        self.bus = None
        try:    # a start that fails stops what it started (and keeps the logs): nothing lingers in the VM
            self.procs.start("router", **self.settings)
            time.sleep(0.3 + self.F / 20)
            self.bus = Bus(self.procs.endpoint)
            self.bus.subscribe("clarke/demo/**")
            self.sim = self.procs.start("drive-sim", **self.settings)
            wait_for(lambda: self.alive("drive-sim", self.sim), 60 + 10 * self.F, "drive-sim alive")
            self.bridge = self.procs.start("bridge", **self.settings)
            if chain:
                for name in ("controller", "trajectory", "planner"):
                    self.procs.start(name, **self.settings)
        except BaseException:
            self.close()
            raise

    def alive(self, service: str, proc) -> bool:
        """True once ``service`` publishes stats; AssertionError with its log when it has exited."""
        if proc.poll() is not None:
            raise AssertionError(f"{service} exited with {proc.returncode}: {self.procs.log(proc)[-2000:]}")
        return bool(self.bus.stats("demo", service))

    def stats(self, service, newer_than: float | None = None):
        st = self.bus.stats("demo", service)
        if st and newer_than is not None and st["stamp"] * 1e-9 <= newer_than:
            return None
        return st

    def frames(self):
        return read_log(self.candump_log)

    def ask(self, key: str, request: dict, timeout: float) -> dict:
        for reply in self.bus.session.get(key, payload=msgpack.packb(request, use_bin_type=True), timeout=timeout):
            if reply.ok is not None:
                return msgpack.unpackb(reply.ok.payload.to_bytes(), raw=False)
        raise AssertionError(f"no answer on {key}")

    def fault(self, request: dict) -> dict:
        reply = self.ask(keys.drive_faults_key("demo"), request, timeout=10 + self.F)
        assert reply["ok"], reply
        return reply

    def reset_faults(self) -> dict:
        proc = self.procs.run_cli("reset-faults", "--timeout", str(30 + 5 * self.F), timeout=60 + 10 * self.F,
                                  **self.settings)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        return json.loads(proc.stdout)

    def close(self):
        if self.bus is not None:
            self.bus.close()
        times = self.procs.stop_all()
        if self.candump.poll() is None:
            self.candump.send_signal(signal.SIGINT)
            self.candump.wait(timeout=5)
        if RESULTS.is_dir():
            for f in self.tmp.glob("*.log"):
                (RESULTS / f"canopen-{self.tmp.name}-{f.name}").write_bytes(f.read_bytes())
        return times


def assert_rpdos_only_to_enabled_drives(frames):
    """No RPDO to a drive whose last statusword (TPDO or SDO upload of 0x6041) is not operation enabled."""
    last: dict[int, cia402.State | None] = {}
    for f in frames:
        if f.kind == "tpdo1":
            last[f.node] = cia402.state_of(pdo_values(f)[0])
        elif f.kind == "sdo_tx" and f.data[:1] in (b"\x4b", b"\x4f") and f.data[1:3] == b"\x41\x60":
            last[f.node] = cia402.state_of(int.from_bytes(f.data[4:6], "little"))
        elif f.kind == "heartbeat" and f.fields.get("state") == cia402.NMT_BOOTUP:
            last[f.node] = None
        elif f.kind == "rpdo1":
            assert last.get(f.node) is cia402.State.OPERATION_ENABLED, (f.t, f.node, last.get(f.node))
