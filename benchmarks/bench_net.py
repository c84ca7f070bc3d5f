"""``clarke bench-net``: latency per hop and the segment count the chain sustains at 1 kHz.

Figures, not tests. Everything runs as real processes on loopback: a router, the stand-in
plant, the controller and the trajectory service (one process each, serving all segments),
plus this process as an observer.

Latency of a hop is measured by its receiver as ``receipt time - stamp`` (CLOCK_REALTIME,
one host), read from the receivers' stats: it covers the publisher's work after its tick, the
Zenoh transport and the receiver's decoding and validation, so it bounds the bare
publish -> receive time from above. The sustained-rate run counts, per service, cycles that
started more than one period late (``late_cycles``) and the controller's commands per
measurement.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import zenoh

from common import keys
from common.errors import SchemaError
from common.stats_identity import decode_stats

from .bench_floor import account, delivery_cost, start_router, stop, zenoh_counts
from .bench_lean_chain import describe as describe_lean
from .bench_lean_chain import lean_chain
from orchestration.deploy import free_port

ROBOT = "bench"


def _cpu_s(pid: int) -> float:
    """User + system CPU time of a process [s] (Linux /proc)."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _System:
    """One robot's chain as real processes: a router (unless ``endpoint`` names one to join),
    the plant, controller, trajectory and planner, and an observer session reading its stats."""

    def __init__(self, segments: int, sample_time_s: float, plant: str = "sim-plant", robot: str = ROBOT,
                 endpoint: str | None = None, controllers: int = 1):
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
        self.robot, self.segments = robot, segments
        env = dict(os.environ, CLARKE_ZENOH_CONNECT=self.endpoint, CLARKE_ROBOT=robot,
                   CLARKE_SAMPLE_TIME_S=str(sample_time_s), CLARKE_STATS_PERIOD_S="0.5",
                   CLARKE_LOG_LEVEL="WARNING")
        self.env = env
        self.plant = plant
        self.robot_file = _robot_file(segments)
        env["CLARKE_ROBOT_FILE"] = self.robot_file
        self.procs = []
        self.pids = {}
        # controllers > 1: one controller instance per contiguous group of segments (the paper runs
        # one framework instance per segment), named "controller <first>-<last>"
        groups = [list(g) for g in _split(range(segments), controllers)] if controllers > 1 else [None]
        chain = [(plant, None)] + [("controller", g) for g in groups] + [("trajectory", None), ("planner", None)]
        for service, group in chain if endpoint else [("router", None), *chain]:
            proc_env = env if group is None else dict(env, CLARKE_SEGMENTS=f"{group[0]}-{group[-1]}")
            self.procs.append(subprocess.Popen([sys.executable, "-m", "cli.main", "run", service], env=proc_env,
                                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            self.pids[service if group is None else f"{service} {group[0]}-{group[-1]}"] = self.procs[-1].pid
            if service == "router":
                time.sleep(0.3)
        self.controllers = [name for name in self.pids if name.startswith("controller")]
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", f'["{self.endpoint}"]')
        self.session = zenoh.open(conf)
        self.stats: dict[str, dict] = {}
        self.by_instance: dict[str, dict] = {}
        self.sub = self.session.declare_subscriber(keys.stats_pattern(robot), self._on_stats)

    def _on_stats(self, sample):
        """Keep each instance's last stats, named by its key (common/stats_identity.py), never its payload."""
        try:
            who, msg = decode_stats(str(sample.key_expr), sample.payload.to_bytes())
        except SchemaError:
            return
        self.stats[who.service] = msg
        self.by_instance[who.instance] = msg

    def controller_counts(self) -> tuple[int, int, int]:
        """(commands published, measured received, measured rejected as stale) summed over every
        controller instance."""
        mine = [m for m in self.by_instance.values() if m["service"] == "controller"]
        return (sum(m["published"].get("command", 0) for m in mine),
                sum(m["received"].get("measured", 0) for m in mine),
                sum(m["rejected"].get("stale", 0) for m in mine))

    def wait_ready(self, timeout=30.0):
        """Wait until every service of the chain publishes stats."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            c = self.stats.get("controller", {})
            if all(s in self.stats for s in (self.plant, "controller", "trajectory", "planner")) and \
                    c.get("published", {}).get("command"):
                return
            time.sleep(0.1)
        raise RuntimeError(f"services did not come up: have stats of {sorted(self.stats)}")

    def goto_all(self, segments: int):
        """Send every segment to the same goal (a motion to keep the chain busy)."""
        args = []
        for s in range(segments):
            args += ["--bend", str(s), "1.0", str(0.7 * s)]
        subprocess.run([sys.executable, "-m", "cli.main", "goto", *args], env=self.env, check=True,
                       capture_output=True, timeout=30)

    def close(self):
        """Stop every process of the chain."""
        self.sub.undeclare()
        self.session.close()
        for p in reversed(self.procs):
            p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
        os.unlink(self.robot_file)


def _robot_file(segments: int) -> str:
    import tempfile

    seg = "[[segments]]\nn = 5\nlength_m = 0.07\ndistance_m = 0.01\n"
    fd, path = tempfile.mkstemp(suffix=".toml", prefix="clarke-bench-")
    with os.fdopen(fd, "w") as f:
        f.write(f'[robot]\nname = "{ROBOT}"\n\n' + seg * segments)
    return path


def _hops(stats) -> list[tuple[str, dict]]:
    c, p, t = (stats[k]["latency_us"] for k in ("controller", "sim-plant", "trajectory"))
    return [("plant -> controller (measured, event-driven)", c.get("measured", {})),
            ("measured stamp -> command published", c.get("measured_to_command", {})),
            ("desired: age when the controller uses it", c.get("desired_age", {})),
            ("command: age when the plant applies it", p.get("command_age", {})),
            ("measured: age when the trajectory reads it", t.get("measured_age", {}))]


_ECHO = """
import sys, time, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"peer"'); c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("connect/endpoints", '["%s"]' % sys.argv[1])
with zenoh.open(c) as s:
    pub = s.declare_publisher("bench/pong")
    sub = s.declare_subscriber("bench/ping", lambda x: pub.put(x.payload.to_bytes() + str(time.time_ns()).encode()))
    sys.stdout.write("ready\\n"); sys.stdout.flush()
    sys.stdin.read()
    sub.undeclare(); pub.undeclare()
"""


def hop_latency(count: int = 3000, rate_hz: float = 1000.0, payload_size: int = 90) -> dict:
    """Publish -> receive on loopback between two processes, by a ping and its echo.

    The ping carries its publish time; the echo process appends its receive time; the
    one-way latency is the difference (one host, one clock), the round trip is measured here.
    A 90-byte payload is the size of a ``desired`` message.
    """
    router, ep = start_router()
    echo = subprocess.Popen([sys.executable, "-c", _ECHO, ep], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    one_way, rtt = [], []
    try:
        echo.stdout.readline()
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", f'["{ep}"]')
        with zenoh.open(conf) as session:
            def on_pong(sample):
                """Record one round trip's time."""
                now = time.time_ns()
                data = sample.payload.to_bytes()
                sent = int(data[:19])
                one_way.append((int(data[payload_size:]) - sent) * 1e-3)
                rtt.append((now - sent) * 1e-3)
            sub = session.declare_subscriber("bench/pong", on_pong)
            pub = session.declare_publisher("bench/ping")
            time.sleep(1.0)
            period = 1.0 / rate_hz
            t_next = time.monotonic()
            for _ in range(count):
                pub.put(str(time.time_ns()).encode().ljust(payload_size, b" "))
                t_next += period
                time.sleep(max(0.0, t_next - time.monotonic()))
            time.sleep(0.5)
            sub.undeclare()
            pub.undeclare()
    finally:
        echo.stdin.close()
        echo.wait(timeout=5)
        stop(router)
    import numpy as np

    ow, rt = np.array(one_way[100:]), np.array(rtt[100:])  # skip the warm-up
    return {"count": int(ow.size), "one_way_us": {"p50": float(np.percentile(ow, 50)), "p99": float(np.percentile(ow, 99))},
            "round_trip_us": {"p50": float(np.percentile(rt, 50)), "p99": float(np.percentile(rt, 99))}}


def _bridge_hops(stats) -> list[tuple[str, dict]]:
    """The hops of the chain with the bridge as the plant, in the order a sample travels them."""
    b, c, t = (stats[k]["latency_us"] for k in ("bridge", "controller", "trajectory"))
    return [("feedback frame -> measured published (bridge)", b.get("feedback_to_measured", {})),
            ("measured: bridge -> controller", c.get("measured", {})),
            ("measured stamp -> command published", c.get("measured_to_command", {})),
            ("command: controller -> bridge", b.get("command", {})),
            ("command stamp -> frame written (bridge)", b.get("command_to_frame", {})),
            ("desired: age when the controller uses it", c.get("desired_age", {})),
            ("measured: age when the trajectory reads it", t.get("measured_age", {}))]


def _measure_bridge_chains(systems: list[_System], seconds: float) -> list[dict]:
    """Measure chains with the bridge as the plant that run at the same time, during a motion.

    Per chain: ``sense_to_frame_us`` (the bridge's ``sense_to_frame``: first feedback frame of a
    measured set -> the last frame of the command computed from it written),
    ``command_to_frame_us``, ``hops_us`` (every hop, from the receivers' stats) and ``cpu_pct``
    per process in percent of one core, with the simulated bus (the ``actuator-sim`` thread, its
    own CPU clock) taken out of the bridge's figure.
    """
    for system in systems:
        system.goto_all(system.segments)
    time.sleep(1.0)   # the motions are under way
    cpu0 = [{name: _cpu_s(pid) for name, pid in system.pids.items()} for system in systems]
    sim0 = [system.stats["bridge"]["detail"].get("actuator_sim_cpu_s", 0.0) for system in systems]
    frames0 = [system.stats["bridge"]["detail"].get("frames_sent", 0) for system in systems]
    traffic0 = [{name: zenoh_counts(st) for name, st in system.stats.items()} for system in systems]
    t0 = time.monotonic()
    time.sleep(seconds)
    wall = time.monotonic() - t0
    rows = []
    for system, c0, s0, f0, z0 in zip(systems, cpu0, sim0, frames0, traffic0):
        cpu = {name: 100.0 * (_cpu_s(pid) - c0[name]) / wall for name, pid in system.pids.items()}
        traffic = {name: tuple((b - a) / wall for a, b in zip(z0[name], zenoh_counts(system.stats[name])))
                   for name in z0 if name in system.stats}
        st = system.stats["bridge"]
        sim_pct = 100.0 * (st["detail"].get("actuator_sim_cpu_s", 0.0) - s0) / wall
        cpu["bridge"] -= sim_pct
        cpu["actuator-sim (in the bridge)"] = sim_pct
        lat = st["latency_us"]
        rows.append({"robot": system.robot, "segments": system.segments,
                     "sense_to_frame_us": lat.get("sense_to_frame", {}),
                     "command_to_frame_us": lat.get("command_to_frame", {}),
                     "hops_us": dict(_bridge_hops(system.stats)),
                     "cpu_pct": cpu,
                     "services_cpu_pct": sum(v for k, v in cpu.items() if not k.startswith("actuator-sim")),
                     "zenoh_per_s": {name: {"delivered": d, "put": p} for name, (d, p) in traffic.items()},
                     "frames_per_s": (st["detail"].get("frames_sent", 0) - f0) / wall,
                     "node_silent": st["events"].get("node_silent", 0)})
    return rows


def _start_bridge_chains(robots: int, segments: int, sample_time_s: float) -> list[_System]:
    """``robots`` chains with the bridge as the plant on one router (the first chain's), all up."""
    systems: list[_System] = []
    try:
        for r in range(robots):
            endpoint = systems[0].endpoint if systems else None
            systems.append(_System(segments, sample_time_s, plant="bridge", robot=f"{ROBOT}{r or ''}",
                                   endpoint=endpoint))
        for system in systems:
            system.wait_ready()
    except BaseException:
        for system in reversed(systems):
            system.close()
        raise
    return systems


def bridge_bench(rates_hz=(100.0, 1000.0), segments: int = 4, seconds: float = 8.0, progress=print) -> list[dict]:
    """The chain with the bridge and its in-process simulated bus as the plant: latencies and CPU
    per rate (:func:`_measure_bridge_chains`). A rate the chain does not come up at is reported
    as an ``error`` row, not an exception.
    """
    rows = []
    for rate in rates_hz:
        try:
            systems = _start_bridge_chains(1, segments, 1.0 / rate)
        except RuntimeError as exc:
            rows.append({"rate_hz": rate, "segments": segments, "error": str(exc)})
            progress(f"  {rate:6.0f} Hz, {segments} segments: {exc}")
            continue
        try:
            row = {"rate_hz": rate, **_measure_bridge_chains(systems, seconds)[0]}
        finally:
            systems[0].close()
        rows.append(row)
        cpu, s2f = row["cpu_pct"], row["sense_to_frame_us"]
        progress(f"  {rate:6.0f} Hz, {segments} segments: sense -> frame p50 {s2f.get('p50', float('nan')):6.0f} us "
                 f"p99 {s2f.get('p99', float('nan')):6.0f} us; CPU: services {row['services_cpu_pct']:5.1f}% of a core "
                 f"({', '.join(f'{k} {v:.1f}' for k, v in cpu.items() if not k.startswith('actuator-sim'))}), "
                 f"simulated bus {cpu['actuator-sim (in the bridge)']:.1f}%; {row['frames_per_s']:.0f} frames/s")
    return rows


def scaling(segment_counts=(1, 4, 8, 16), robots: int = 2, robot_segments: int = 4, seconds: float = 8.0,
            progress=print) -> list[dict]:
    """CPU and ``sense_to_frame`` of the bridge chain at 100 Hz per segment count, and for
    ``robots`` robots of ``robot_segments`` segments each on one router (figures summed or worst
    over the robots). Each row: robots, segments (per robot), services_cpu_pct (every process
    but the simulated bus), sim_bus_cpu_pct, per_segment_cpu_pct, sense_to_frame_us (worst
    robot's p50 and p99), node_silent; or an ``error``.
    """
    rows = []
    for n_robots, segments in [(1, s) for s in segment_counts] + ([(robots, robot_segments)] if robots > 1 else []):
        try:
            systems = _start_bridge_chains(n_robots, segments, 0.01)
        except RuntimeError as exc:
            rows.append({"robots": n_robots, "segments": segments, "error": str(exc)})
            progress(f"  {n_robots} x {segments:>2} segments: {exc}")
            continue
        try:
            chains = _measure_bridge_chains(systems, seconds)
        finally:
            for system in reversed(systems):
                system.close()
        services = sum(c["services_cpu_pct"] for c in chains)
        sim = sum(c["cpu_pct"]["actuator-sim (in the bridge)"] for c in chains)
        s2f = {q: max(c["sense_to_frame_us"].get(q, float("nan")) for c in chains) for q in ("p50", "p99")}
        row = {"robots": n_robots, "segments": segments, "services_cpu_pct": services, "sim_bus_cpu_pct": sim,
               "per_segment_cpu_pct": services / (n_robots * segments), "sense_to_frame_us": s2f,
               "node_silent": sum(c["node_silent"] for c in chains), "chains": chains}
        rows.append(row)
        progress(f"  {n_robots} x {segments:>2} segments: services {services:5.1f}% of a core "
                 f"({row['per_segment_cpu_pct']:4.1f}% per segment), simulated bus {sim:5.1f}%, "
                 f"sense -> frame p50 {s2f['p50']:6.0f} us p99 {s2f['p99']:6.0f} us, node_silent {row['node_silent']}")
    return rows


#: The lean chain's runs in bench-net: (segments, sample time [s], feedback every so many samples). Every
#: second sample is the bridge chain's traffic (its embedded bus); every sample the stand-in plant's (rate_1khz).
LEAN_RUNS = ((4, 0.01, 2), (4, 0.001, 2), (4, 0.001, 1), (8, 0.001, 1))


def zenoh_floor(seconds: float = 5.0) -> dict:
    """:func:`benchmarks.bench_floor.delivery_cost` at the chain's 100 Hz on 8 keys, via a router of its own."""
    router, endpoint = start_router()
    try:
        return delivery_cost(endpoint, rate_hz=100.0, keys=8, seconds=seconds)
    finally:
        stop(router)


def cpu_accounting(row: dict, cost: dict) -> dict:
    """Per process of a bridge-chain row: measured CPU, the Zenoh floor of its traffic, the rest;
    plus ``services`` (their sum; the simulated bus is not in it)."""
    out = {}
    for name, pct in row["cpu_pct"].items():
        if name.startswith("actuator-sim"):
            continue
        z = row["zenoh_per_s"].get(name, {"delivered": 0.0, "put": 0.0})
        out[name] = account(pct, z["delivered"], z["put"], cost)
    out["services"] = {k: sum(a[k] for a in out.values()) for k in
                       ("cpu_pct", "delivered_per_s", "put_per_s", "zenoh_floor_pct", "rest_pct")}
    return out


def _multiple(lat: dict, bare_p50: float) -> str:
    p50 = lat.get("p50", float("nan"))
    return f"{p50 / bare_p50:6.1f} x bare" if bare_p50 > 0 else ""


def _split(items, parts: int) -> list[list]:
    """``items`` in ``parts`` contiguous groups of nearly equal size (the first ones one larger)."""
    items = list(items)
    size, extra = divmod(len(items), parts)
    out, start = [], 0
    for k in range(parts):
        end = start + size + (k < extra)
        out.append(items[start:end])
        start = end
    return [g for g in out if g]


def rate_1khz(segment_counts, seconds: float, progress=print, controllers: int = 1) -> list[dict]:
    """The stand-in plant's chain at 1 kHz per segment count: late cycles of the periodic services,
    commands per measurement; sustained = every periodic service under 0.1% late cycles.
    ``controllers`` > 1 splits the segments over that many controller instances."""
    rows = []
    progress(f"== segments at 1 kHz ({seconds:.0f} s each): late cycles = started more than one period late"
             + (f"; {controllers} controller instances" if controllers > 1 else ""))
    for S in segment_counts:
        system = _System(S, 0.001, controllers=min(controllers, S))
        try:
            system.wait_ready()
            system.goto_all(S)
            time.sleep(0.5)   # every controller instance has published stats
            base = {k: dict(v.get("detail", {})) for k, v in system.stats.items()}
            base_counts = system.controller_counts()
            base_published = system.stats["sim-plant"]["published"].get("measured", 0)
            cpu0, t0 = {name: _cpu_s(pid) for name, pid in system.pids.items()}, time.monotonic()
            time.sleep(seconds)
            wall = time.monotonic() - t0
            row = {"segments": S, "controllers": len(system.controllers),
                   "cpu_pct": {name: 100.0 * (_cpu_s(pid) - cpu0[name]) / wall for name, pid in system.pids.items()}}
            for service in ("trajectory", "sim-plant"):
                d = system.stats[service]["detail"]
                cycles = d["cycles"] - base[service].get("cycles", 0)
                late = d["late_cycles"] - base[service].get("late_cycles", 0)
                row[service] = {"cycles": cycles, "late": late, "late_pct": 100.0 * late / max(cycles, 1)}
            c = system.stats["controller"]
            commands, measured, stale = (b - a for a, b in zip(base_counts, system.controller_counts()))
            published = system.stats["sim-plant"]["published"].get("measured", 0) - base_published
            # stepped_pct: the share of the plant's measurements the controller stepped on; the rest
            # were too old when it got to them (stale), or superseded by a newer one
            row["controller"] = {"commands": commands, "measured": measured, "stale": stale,
                                 "plant_measured": published,
                                 "stepped_pct": 100.0 * commands / max(published, 1),
                                 "measured_to_command_p99_us": c["latency_us"].get("measured_to_command", {}).get("p99")}
            row["late_pct"] = {service: row[service]["late_pct"] for service in ("trajectory", "sim-plant")}
            ok = max(row["late_pct"].values()) < 0.1
            row["sustained"] = ok
            progress(f"  {S:>2} segments: trajectory late {row['trajectory']['late_pct']:.3f}% of "
                     f"{row['trajectory']['cycles']}, plant late {row['sim-plant']['late_pct']:.3f}% of "
                     f"{row['sim-plant']['cycles']}, controller stepped on {row['controller']['stepped_pct']:.1f}% "
                     f"of {published} measured ({stale} stale), "
                     f"p99 measured->command {row['controller']['measured_to_command_p99_us'] or float('nan'):.0f} us"
                     f"  {'sustained' if ok else 'NOT sustained'}; CPU "
                     + ", ".join(f"{k} {v:.1f}" for k, v in row["cpu_pct"].items()))
            rows.append(row)
        finally:
            system.close()
    return rows


def run(segment_counts=(1, 2, 4, 8, 12), seconds: float = 8.0, progress=print, realtime_priority: int = 0,
        only: str = "all", controllers: int = 1) -> dict:
    """The sustained-rate runs per segment count: late cycles, commands per measurement, CPU.

    Long because it is one measurement protocol (start, warm up, measure, read counters, stop) per
    segment count, kept together so the steps cannot drift apart.
    """
    results = {"latency_100hz": {}, "rate_1khz": []}
    if realtime_priority:
        os.environ["CLARKE_REALTIME_PRIORITY"] = str(realtime_priority)
        progress(f"control threads at SCHED_FIFO priority {realtime_priority}")
    hop = hop_latency()
    results["hop"] = hop
    results["bare_hop_us"] = hop["one_way_us"]
    bare = hop["one_way_us"]["p50"]
    progress(f"== publish -> receive between two processes on loopback, 1 kHz, 90-byte payload, n={hop['count']}")
    progress(f"  one way      p50 {hop['one_way_us']['p50']:8.0f} us   p99 {hop['one_way_us']['p99']:8.0f} us")
    progress(f"  round trip   p50 {hop['round_trip_us']['p50']:8.0f} us   p99 {hop['round_trip_us']['p99']:8.0f} us")
    cost = zenoh_floor()
    results["zenoh_floor"] = cost
    progress(f"== the Zenoh floor: {cost['keys']} keys x {cost['rate_hz']:g} Hz between two processes, empty callback")
    progress(f"  CPU per delivered message {cost['deliver_us']:6.1f} us, per put {cost['put_us']:6.1f} us "
             f"({cost['messages_per_s']:.0f} messages/s)")
    progress("== the lean chain: the chain's traffic with the least Python per message (benchmarks/bench_lean_chain.py)")
    results["lean_chain"] = []
    for segments, ts, feedback in LEAN_RUNS:
        row = lean_chain(segments, ts, feedback, seconds=min(seconds, 6.0), realtime_priority=realtime_priority)
        results["lean_chain"].append(row)
        progress("  " + describe_lean(row))
    if only in ("all", "bridge"):
        progress("== the chain with the robot bridge (simulated bus in-process) as the plant, during a motion")
        rows = bridge_bench(seconds=seconds, progress=progress)
        results["bridge"] = rows
        first = next((r for r in rows if r["rate_hz"] == 100.0 and "error" not in r), None)
        if first is not None:
            results["sense_to_frame_us"] = first["sense_to_frame_us"]
            results["hops_us"] = {k: {q: v[q] for q in ("p50", "p99") if q in v} for k, v in first["hops_us"].items()}
            results["cpu_pct"] = first["cpu_pct"]
            progress("  hops at 100 Hz x 4 segments (receipt - stamp; p50 as a multiple of the bare hop's p50):")
            for name, lat in first["hops_us"].items():
                progress(f"    {name:<48} p50 {lat.get('p50', float('nan')):8.0f} us  p99 {lat.get('p99', float('nan')):8.0f} us"
                         f"  {_multiple(lat, bare)}")
            progress(f"    {'sense -> frame (bridge)':<48} p50 {first['sense_to_frame_us'].get('p50', float('nan')):8.0f} us"
                     f"  p99 {first['sense_to_frame_us'].get('p99', float('nan')):8.0f} us  {_multiple(first['sense_to_frame_us'], bare)}")
            results["cpu_accounting"] = cpu_accounting(first, cost)
            progress("  CPU at 100 Hz x 4 segments, % of one core: measured = Zenoh floor of its traffic + the rest")
            for name, a in results["cpu_accounting"].items():
                progress(f"    {name:<12} {a['cpu_pct']:5.1f} = {a['zenoh_floor_pct']:4.1f} + {a['rest_pct']:5.1f}"
                         f"   ({a['delivered_per_s']:4.0f} delivered/s, {a['put_per_s']:4.0f} put/s)")
            lean = results["lean_chain"][0]
            services = results["cpu_accounting"]["services"]["cpu_pct"]
            progress(f"    the services take {services / lean['services_cpu_pct']:.1f} x the lean chain's "
                     f"{lean['services_cpu_pct']:.1f}%; sense -> frame p50 "
                     f"{first['sense_to_frame_us'].get('p50', float('nan')) / lean['sense_to_frame_us']['p50']:.1f} x its "
                     f"{lean['sense_to_frame_us']['p50']:.0f} us")
        if only == "bridge":
            return results
    if only == "1khz":
        results["rate_1khz"] = rate_1khz(segment_counts, seconds, progress, controllers)
        return results
    if only in ("all", "scaling"):
        progress("== scaling at 100 Hz, bridge chain: CPU and sense -> frame per segment count, and 2 robots x 4 "
                 "segments on one router")
        results["scaling"] = scaling(seconds=seconds, progress=progress)
        if only == "scaling":
            return results
    progress("== receipt - stamp per hop in the running chain, 4 segments at 100 Hz, during a motion")
    progress("   (polled inputs, i.e. command at the plant and measured at the trajectory, wait for the next tick)")
    system = _System(4, 0.01)
    try:
        system.wait_ready()
        system.goto_all(4)
        time.sleep(seconds)
        for name, lat in _hops(system.stats):
            progress(f"  {name:<40} p50 {lat.get('p50', float('nan')):8.0f} us   p99 {lat.get('p99', float('nan')):8.0f} us"
                     f"   (n={lat.get('count', 0)})")
            results["latency_100hz"][name] = lat
    finally:
        system.close()
    results["rate_1khz"] = rate_1khz(segment_counts, seconds, progress, controllers)
    return results
