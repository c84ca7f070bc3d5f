"""Profile the bridge chain's processes with py-spy while it runs (issue 12's "profile first").

``python -m benchmarks.profile_chain [--segments 4] [--seconds 10] [--rate 100] [--plant bridge|sim-plant]
[--out DIR]`` starts the chain of ``clarke bench-net`` (router, bridge with its simulated bus or the
stand-in plant of its 1 kHz rows, controller, trajectory, planner), sends every segment on a motion, and samples each service at once with
``py-spy record --gil --format raw`` (py-spy is a test dependency), which samples the thread
that holds the GIL: the process's Python work, Zenoh callbacks included. It prints, per
service, its CPU over the same window, the share of it spent in Python, and the samples by the
innermost frame in project code (what runs, or what called into a library) and by the
innermost frame at all; the raw stacks stay in ``DIR`` for a flame graph. What is not Python is
native: Zenoh's own (Rust) threads and the system calls. Run as root (ptrace).
"""

from __future__ import annotations

import argparse
import collections
import re
import subprocess
import sys
import time
from pathlib import Path

from .bench_net import _cpu_s, _start_bridge_chains, _System

PROJECT = ("common/", "services/", "robot_bridge/", "simulators/", "orchestration/", "recordings/", "benchmarks/",
           "testbed/", "certificates/", "cli/")


def _frames(line: str) -> tuple[list[str], int]:
    """One raw line's frames, each ``function (file)`` (the line number dropped), and its count."""
    stack, _, count = line.rpartition(" ")
    return [re.sub(r":\d+\)$", ")", f) for f in stack.split(";")], int(count)


def _project(frame: str) -> bool:
    return any(f"/{p}" in frame or frame.startswith(p) or f"({p}" in frame for p in PROJECT)


def summarize(raw: str, top: int = 12) -> dict:
    """Shares of the samples in a py-spy raw file: ``{samples, project_leaf: [(frame, %)], leaf: [...]}``.

    ``project_leaf``: the innermost frame of project code in each stack (outside it: ``(no project
    frame)``); ``leaf``: the innermost frame of all.
    """
    own, leaf = collections.Counter(), collections.Counter()
    total = 0
    for line in raw.splitlines():
        if not line.strip():
            continue
        frames, n = _frames(line)
        total += n
        leaf[frames[-1]] += n
        mine = [f for f in frames if _project(f)]
        own[mine[-1] if mine else "(no project frame)"] += n
    pct = lambda c: [(f, 100.0 * n / total) for f, n in c.most_common(top)]  # noqa: E731
    return {"samples": total, "project_leaf": pct(own) if total else [], "leaf": pct(leaf) if total else []}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--segments", type=int, default=4)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--rate", type=float, default=100.0, help="sample rate of the chain [Hz]")
    p.add_argument("--spy-rate", type=int, default=200, help="py-spy samples per second")
    p.add_argument("--out", default="out/profile", help="directory for the raw stacks")
    p.add_argument("--plant", choices=("bridge", "sim-plant"), default="bridge",
                   help="the bridge with its simulated bus (default), or the stand-in plant of bench-net's 1 kHz rows")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    spy = Path(sys.executable).with_name("py-spy")
    if args.plant == "bridge":
        system = _start_bridge_chains(1, args.segments, 1.0 / args.rate)[0]
    else:
        system = _System(args.segments, 1.0 / args.rate)
    try:
        system.wait_ready()   # returns at once for the bridge chain, which waited already
        system.goto_all(args.segments)
        time.sleep(1.0)
        procs = {}
        cpu0, t0 = {name: _cpu_s(pid) for name, pid in system.pids.items()}, time.monotonic()
        for name, pid in system.pids.items():
            procs[name] = subprocess.Popen([str(spy), "record", "--format", "raw", "-r", str(args.spy_rate),
                                            "-d", str(int(args.seconds)), "-o", str(out / f"{name}.txt"),
                                            "-p", str(pid), "--nonblocking", "--gil"],
                                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        for name, proc in procs.items():
            _, err = proc.communicate(timeout=args.seconds + 60)
            if proc.returncode != 0:
                print(f"{name}: py-spy failed: {err.strip()[-300:]}")
        wall = time.monotonic() - t0
        cpu = {name: 100.0 * (_cpu_s(pid) - cpu0[name]) / wall for name, pid in system.pids.items()}
    finally:
        system.close()
    for name in system.pids:
        path = out / f"{name}.txt"
        if not path.exists():
            continue
        s = summarize(path.read_text())
        seconds = s["samples"] / args.spy_rate
        print(f"== {name}: CPU {cpu[name]:.1f}% of a core; Python holding the GIL {100.0 * seconds / args.seconds:.1f}% "
              f"({s['samples']} samples), the rest native (Zenoh's threads, system calls)")
        print("   innermost project frame:")
        for frame, pct in s["project_leaf"]:
            print(f"     {pct:5.1f}%  {frame}")
        print("   innermost frame:")
        for frame, pct in s["leaf"][:6]:
            print(f"     {pct:5.1f}%  {frame}")
    print(f"raw stacks in {out}/ (py-spy raw format: one stack and its count per line)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
