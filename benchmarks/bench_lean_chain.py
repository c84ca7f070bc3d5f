"""The lean chain: the chain's traffic with the least Python any process-per-service design needs.

Three processes on the chain's transport (peers that meet at a router, multicast off, loopback),
each with its own Zenoh session, with exactly the message pattern of the bridge chain at
``segments`` x ``1/sample_time_s`` (docs/performance.md):

- ``trajectory``: a periodic tick that puts one ``desired`` per segment; it receives every
  ``measured`` (as the trajectory service does) and keeps the newest;
- ``controller``: keeps the newest ``desired`` of each segment (unpacked), and for every
  ``measured`` unpacks it, computes ``u = d + k_p (d - m)`` in plain floats and puts a ``command``;
- ``bridge``: puts one ``measured`` per segment every ``feedback_samples`` samples (the embedded
  bus reports every second sample); for every ``command`` it unpacks it, decodes the target to
  the joints with precomputed coefficients and packs the two classic CAN payloads with
  ``struct.pack_into`` (nothing is sent: there is no bus).

The messages are the wire schema's msgpack maps; the command carries the stamp of the
measurement it answers, so the bridge times sense -> frame directly. There is no validation,
no admission, no stats, no locks, no limits, no E2E: whatever the services cost above this
figure is theirs; this figure is what the architecture (one Python interpreter per service,
one Zenoh delivery per message) costs before any of it. Each process reads its own CPU time
over the same window, and counts its late ticks (started more than one period late).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

from .bench_floor import finish, start_router, stop

ROLES = ("trajectory", "controller", "bridge")

_ROLE = r"""
import json, math, struct, sys, time, msgpack, zenoh
role, ep, segments, ts, fb_every = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5])
prio = int(sys.argv[6])
import os, threading
rt = threading.local()
def realtime():                                               # as Service.make_realtime: once per thread
    if prio and not getattr(rt, "done", False):
        rt.done = True
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
c = zenoh.Config()
c.insert_json5("mode", '"peer"'); c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("connect/endpoints", '["%s"]' % ep)
pack, unpack = msgpack.packb, msgpack.unpackb
RT, DROP = zenoh.Priority.REAL_TIME, zenoh.CongestionControl.DROP
key = lambda s, kind: "bench/lean/%d/%s" % (s, kind)
n = {"delivered": 0, "put": 0, "ticks": 0, "late": 0}
lat = []
with zenoh.open(c) as session:
    ents = []
    pub = lambda s, kind: session.declare_publisher(key(s, kind), priority=RT, congestion_control=DROP)
    if role == "trajectory":
        out = [pub(s, "desired") for s in range(segments)]
        latest = [None] * segments
        def on_measured(sample, n=n):
            realtime()
            n["delivered"] += 1
            latest[0] = sample.payload.to_bytes()
        ents += [session.declare_subscriber(key(s, "measured"), on_measured) for s in range(segments)]
    elif role == "controller":
        out = [pub(s, "command") for s in range(segments)]
        desired = [None] * segments
        seq = [0] * segments
        def on_desired(sample, n=n):
            realtime()
            n["delivered"] += 1
            d = unpack(sample.payload.to_bytes())
            desired[int(str(sample.key_expr).split("/")[2])] = d["position"]
        def on_measured(sample, n=n):
            realtime()
            n["delivered"] += 1
            s = int(str(sample.key_expr).split("/")[2])
            m = unpack(sample.payload.to_bytes())
            d = desired[s]
            if d is None:
                return
            (mr, mi), (dr, di) = m["position"], d
            u = [dr + 10.0 * (dr - mr), di + 10.0 * (di - mi)]
            seq[s] += 1
            try:
                out[s].put(pack({"v": 1, "seq": seq[s], "stamp": time.time_ns(), "position": u, "sensed": m["stamp"]}))
            except zenoh.ZError:   # the session is closing
                return
            n["put"] += 1
        ents += [session.declare_subscriber(key(s, "desired"), on_desired) for s in range(segments)]
        ents += [session.declare_subscriber(key(s, "measured"), on_measured) for s in range(segments)]
    else:
        out = [pub(s, "measured") for s in range(segments)]
        psi = [2 * math.pi * i / 5 for i in range(5)]
        coef = [(0.01 * math.cos(p), 0.01 * math.sin(p)) for p in psi]
        frame = bytearray(8)
        def on_command(sample, n=n):
            realtime()
            n["delivered"] += 1
            m = unpack(sample.payload.to_bytes())
            re, im = m["position"]
            q = [max(-32768, min(32767, round((a * re + b * im) * 1e6))) for a, b in coef]
            struct.pack_into("<BB3h", frame, 0, 0, 0, q[0], q[1], q[2])
            struct.pack_into("<BB2h", frame, 0, 0, 1, q[3], q[4])
            if measuring:
                lat.append(time.time_ns() - m["sensed"])
        ents += [session.declare_subscriber(key(s, "command"), on_command) for s in range(segments)]
    measuring = False
    sys.stdout.write("ready\n"); sys.stdout.flush()
    sys.stdin.readline()                                      # go
    measuring = True
    every = 1 if role != "bridge" else fb_every
    period = ts * every
    t0, c0 = time.monotonic(), time.process_time()
    base = dict(n)
    seqs, k = [0] * segments, 0
    realtime()
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.readline(), stop.set()), daemon=True).start()
    while role != "controller" and not stop.is_set():
        due = t0 + k * period
        now = time.monotonic()
        if due > now:
            time.sleep(due - now)
            now = time.monotonic()
        if now - due > period:
            n["late"] += 1
            k += int((now - due) // period)
        n["ticks"] += 1
        stamp = time.time_ns()
        for s in range(segments):
            seqs[s] += 1
            if role == "trajectory":
                out[s].put(pack({"v": 1, "seq": seqs[s], "stamp": stamp, "position": [0.001, 0.0005],
                                 "velocity": [0.0, 0.0], "acceleration": [0.0, 0.0]}))
            else:
                out[s].put(pack({"v": 1, "seq": seqs[s], "stamp": stamp, "position": [0.001, 0.0005],
                                 "joints": [0.001, 0.0003, -0.0008, -0.0008, 0.0003]}))
            n["put"] += 1
        k += 1
    stop.wait()
    wall, cpu = time.monotonic() - t0, time.process_time() - c0
    measuring = False
    lat.sort()
    q = lambda p: lat[min(len(lat) - 1, int(p * len(lat)))] / 1e3 if lat else None
    res = {k: n[k] - base[k] for k in n}
    res.update(cpu_s=cpu, wall_s=wall, sense_to_frame_us={"p50": q(0.5), "p99": q(0.99), "count": len(lat)})
    sys.stdout.write(json.dumps(res) + "\n"); sys.stdout.flush()
    for e in ents:
        e.undeclare()
"""


def lean_chain(segments: int = 4, sample_time_s: float = 0.01, feedback_samples: int = 2, seconds: float = 6.0,
               endpoint: str | None = None, realtime_priority: int = 0) -> dict:
    """Run the lean chain for ``seconds``; returns per role ``{cpu_pct, delivered_per_s, put_per_s, late_pct}``,
    ``services_cpu_pct`` (their sum) and ``sense_to_frame_us`` ``{p50, p99, count}`` (the bridge's).

    Starts its own router unless ``endpoint`` is given. ``realtime_priority`` > 0: each process's
    tick thread and callback threads run SCHED_FIFO at that priority, as the services' do with
    ``realtime_priority`` (needs root or CAP_SYS_NICE).
    """
    router = None
    if endpoint is None:
        router, endpoint = start_router()
    procs = {}
    try:
        for role in ROLES:
            procs[role] = subprocess.Popen(
                [sys.executable, "-c", _ROLE, role, endpoint, str(segments), str(sample_time_s), str(feedback_samples),
                 str(realtime_priority)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        for role, p in procs.items():
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError(f"the lean chain's {role} process did not start")
        time.sleep(1.0)  # subscriptions have reached the publishers
        for p in procs.values():
            p.stdin.write("go\n")
            p.stdin.flush()
        time.sleep(seconds)
        for p in procs.values():
            p.stdin.write("stop\n")
            p.stdin.flush()
        raw = {role: json.loads(p.stdout.readline()) for role, p in procs.items()}
    finally:
        finish(procs.values())
        if router is not None:
            stop(router)
    out = {"segments": segments, "rate_hz": 1.0 / sample_time_s, "feedback_samples": feedback_samples,
           "realtime_priority": realtime_priority, "roles": {}}
    for role, r in raw.items():
        wall = r["wall_s"]
        out["roles"][role] = {"cpu_pct": 100.0 * r["cpu_s"] / wall, "delivered_per_s": r["delivered"] / wall,
                              "put_per_s": r["put"] / wall,
                              "late_pct": 100.0 * r["late"] / r["ticks"] if r["ticks"] else None}
    out["services_cpu_pct"] = sum(r["cpu_pct"] for r in out["roles"].values())
    out["sense_to_frame_us"] = raw["bridge"]["sense_to_frame_us"]
    return out


def describe(row: dict) -> str:
    """One line per run, for the terminal."""
    roles = ", ".join(f"{k} {v['cpu_pct']:.1f}" for k, v in row["roles"].items())
    late = max((v["late_pct"] or 0.0) for v in row["roles"].values())
    s2f = row["sense_to_frame_us"]
    return (f"{row['rate_hz']:6.0f} Hz, {row['segments']:2d} segments, feedback every {row['feedback_samples']} "
            f"sample(s): CPU {row['services_cpu_pct']:5.1f}% of a core "
            f"({roles}); sense -> frame p50 {s2f['p50'] or float('nan'):6.0f} us p99 {s2f['p99'] or float('nan'):6.0f} us; "
            f"late ticks {late:.2f}%" + (f" (SCHED_FIFO {row['realtime_priority']})" if row.get("realtime_priority") else ""))


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--segments", default="4")
    ap.add_argument("--rates", default="100")
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--realtime-priority", type=int, default=0)
    args = ap.parse_args()
    for rate in (float(r) for r in args.rates.split(",")):
        for segs in (int(s) for s in args.segments.split(",")):
            print(describe(lean_chain(segs, 1.0 / rate, seconds=args.seconds, realtime_priority=args.realtime_priority)),
                  flush=True)
