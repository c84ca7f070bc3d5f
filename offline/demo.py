"""``clarke demo``: the paper's motion on the networked system, every service its own process.

Starts, on loopback with multicast scouting off: a router, a recorder (every ``clarke/**``
message to MCAP), the robot bridge with the simulated PT1 actuator bus (inside the bridge
process on python-can's virtual bus, or as its own ``actuator-sim`` process on SocketCAN
when ``--can-interface socketcan``), the controller, the trajectory generator and the planner
for all segments. The actuators start at the sampled start configuration of ``--seed`` (the
same as ``clarke simulate --seed``), the planner sends the sampled goals, and the run ends
``--settle`` seconds after the synchronized motion. The folder then gets the recording, the
bus log (candump format), the same figures and ``summary.json`` as ``clarke simulate``; the
open-loop column of Fig. 9 comes from the offline PT1 model on the same motion.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

from common.config import Settings
from common.errors import ClarkeError
from common.robot import load_robot
from common.simulation import plan_demo_motion, simulate
from robot_bridge.can_protocol import check_robot_fits_protocol

from services.goto import goto

from . import figures
from .recording import read_recording, write_simulation
from .summary import format_table, summarize


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Procs:
    def __init__(self, env: dict, logs: Path, progress):
        self.env, self.logs, self.progress = env, logs, progress
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, *args: str, **env) -> subprocess.Popen:
        log = open(self.logs / f"{name}.log", "w")
        proc = subprocess.Popen([sys.executable, "-m", "cli.main", "run", name, *args],
                                env={**self.env, **env}, stdout=log, stderr=subprocess.STDOUT)
        self.procs.append((name, proc))
        return proc

    def check(self) -> None:
        for name, proc in self.procs:
            if proc.poll() is not None:
                tail = (self.logs / f"{name}.log").read_text()[-2000:]
                raise ClarkeError(f"{name} exited with {proc.returncode}:\n{tail}")

    def stop_all(self) -> dict[str, float]:
        took = {}
        for name, proc in reversed(self.procs):
            if proc.poll() is None:
                t = time.monotonic()
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
                took[name] = time.monotonic() - t
        return took


def _wait_services(robot, settings, names: list[str], timeout: float, procs: _Procs, progress) -> None:
    """Wait until every named service has a liveliness token (what ``clarke status`` reads)."""
    from services.status import collect_status

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        procs.check()
        live = {s["service"] for s in collect_status(robot, settings, wait_s=0.5)["services"]}
        missing = [n for n in names if n not in live]
        if not missing:
            return
        progress(f"  waiting for {', '.join(missing)}")
    raise ClarkeError(f"services not live after {timeout} s: {names}")


def run_demo(out_dir: str | Path, seed: int = 0, mode: str | None = None, robot_file: str | None = None,
             settle_s: float = 2.0, can_interface: str = "virtual", can_channel: str = "vcan0",
             progress=print) -> dict:
    robot = load_robot(robot_file)
    check_robot_fits_protocol(robot)   # before any process starts: the bridge would refuse it
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    fw = robot.framework
    mode = mode or fw.trajectory_mode
    motion = plan_demo_motion(robot, seed, mode)
    S = len(robot.segments)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    env = dict(os.environ, CLARKE_ZENOH_CONNECT=endpoint, CLARKE_STATS_PERIOD_S="0.5", PYTHONUNBUFFERED="1",
               CLARKE_SIM_START_CLARKE_M=",".join(repr(float(x)) for x in motion.starts.reshape(-1)),
               CLARKE_PLANT_SEED=str(seed), CLARKE_CAN_INTERFACE=can_interface, CLARKE_CAN_CHANNEL=can_channel)
    if robot_file:
        env["CLARKE_ROBOT_FILE"] = str(robot_file)
    if mode != fw.trajectory_mode:
        raise ValueError("the networked demo uses the robot file's trajectory_mode; pass a robot file to change it")
    recording, bus_log = out / "recording.mcap", out / "bus.log"
    progress(f"clarke demo: robot {robot.name!r}, {S} segments, seed {seed}, mode {mode}, Zenoh router {endpoint}, "
             f"CAN {can_interface}:{can_channel if can_interface == 'socketcan' else 'in-process'}")
    procs = _Procs(env, out, progress)
    t_start = time.monotonic()
    try:
        procs.start("router")
        time.sleep(0.3)
        procs.start("recorder", CLARKE_RECORDER_PATH=str(recording))
        names = ["router", "recorder", "bridge", "controller", "trajectory", "planner"]
        if can_interface == "socketcan":
            procs.start("actuator-sim")
            names.append("actuator-sim")
        procs.start("bridge", CLARKE_BUS_LOG=str(bus_log))
        for name in ("controller", "trajectory", "planner"):
            procs.start(name)
        progress("started " + ", ".join(names) + "; waiting until all are live")
        settings = replace(Settings(), zenoh_connect=(endpoint,))
        _wait_services(robot, settings, names, 60.0, procs, progress)
        progress(f"all live after {time.monotonic() - t_start:.1f} s; holding the start configuration for 1 s")
        time.sleep(1.0)
        answer = goto(robot, settings, [(str(s), float(motion.goals[s, 0]), float(motion.goals[s, 1])) for s in range(S)],
                      [], [], [], timeout_s=10.0)
        if not answer.get("ok"):
            raise ClarkeError(f"the planner refused the goals: {answer.get('error')}")
        duration = answer["duration"]
        progress(f"goals sent: synchronized duration {duration:.3f} s (offline plan: {motion.trajectory.duration_s:.3f} s)")
        t_end = time.monotonic() + duration + settle_s + 0.1
        while time.monotonic() < t_end:
            procs.check()
            left = t_end - time.monotonic()
            progress(f"  moving: {max(0.0, duration + settle_s - left):5.1f} / {duration + settle_s:.1f} s")
            time.sleep(min(1.0, max(left, 0.0)))
    finally:
        took = procs.stop_all()
    progress("stopped every service: " + ", ".join(f"{n} {t:.2f} s" for n, t in took.items()))
    closed = read_recording(recording)
    open_res = simulate(robot, motion, seed, closed_loop=False, settle_s=settle_s)
    write_simulation(out / "open_loop_model.mcap", open_res, {"loop": "open", "seed": seed, "mode": mode,
                                                              "source": "clarke demo (offline PT1 model)"})
    open_loop = read_recording(out / "open_loop_model.mcap")
    paths = figures.draw_all(closed, out, open_loop=open_loop)
    summary = summarize(closed, open_loop)
    summary["overall"]["bus_log"] = str(bus_log)
    summary["overall"]["rejected_in_recording"] = closed.rejected
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    progress(format_table(summary))
    progress("wrote " + ", ".join(p.name for p in paths) + f", summary.json, {recording.name}, {bus_log.name} to {out}")
    return summary
