"""The Zenoh floor of the chain's CPU: what a delivered message and a put cost with nothing else.

Two processes on the chain's transport (peer sessions that meet at a router, multicast off,
loopback): one puts 90-byte payloads on ``keys`` keys at ``rate_hz`` each, the other receives
them with an empty callback. Each measures its own CPU time over the same window, so
``deliver_us`` is the CPU of one delivered message (Zenoh's receive path, the hand-over to
Python, the GIL) and ``put_us`` that of one ``put``. :func:`account` splits a service's measured
CPU into this floor (its deliveries and puts in the same window, from its stats) and the rest:
the work of the service's own Python code, its threads' wake-ups and its stats.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

from orchestration.deploy import free_port

_PEER = """
import json, sys, time, zenoh
role, ep, n_keys, rate, seconds = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
c = zenoh.Config()
c.insert_json5("mode", '"peer"'); c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("connect/endpoints", '["%s"]' % ep)
with zenoh.open(c) as s:
    count = [0]
    if role == "sub":
        def on_sample(sample):
            count[0] += 1
        ents = [s.declare_subscriber("bench/floor/%d" % i, on_sample) for i in range(n_keys)]
    else:
        ents = [s.declare_publisher("bench/floor/%d" % i) for i in range(n_keys)]
    sys.stdout.write("ready\\n"); sys.stdout.flush()
    sys.stdin.readline()                     # go
    t0, c0, n0 = time.monotonic(), time.process_time(), count[0]
    if role == "sub":
        sys.stdin.readline()                 # stop
    else:
        payload, period, t = bytes(90), 1.0 / rate, t0
        while t - t0 < seconds:
            for p in ents:
                p.put(payload)
            count[0] += len(ents)
            t += period
            time.sleep(max(0.0, t - time.monotonic()))
    wall, cpu = time.monotonic() - t0, time.process_time() - c0
    sys.stdout.write(json.dumps({"messages": count[0] - n0, "cpu_s": cpu, "wall_s": wall}) + "\\n")
    sys.stdout.flush()
"""


def delivery_cost(endpoint: str, rate_hz: float = 100.0, keys: int = 8, seconds: float = 5.0,
                  env: dict | None = None) -> dict:
    """CPU per delivered message and per put [us], ``keys`` keys at ``rate_hz`` each, via ``endpoint``'s router.

    Returns ``{deliver_us, put_us, messages_per_s, sub_cpu_pct, pub_cpu_pct, keys, rate_hz}``.
    ``env``: the two processes' environment (default this one's).
    """
    args = [endpoint, str(keys), str(rate_hz), str(seconds)]
    sub, pub = (subprocess.Popen([sys.executable, "-c", _PEER, role, *args], stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, text=True, env=env) for role in ("sub", "pub"))
    try:
        for p in (sub, pub):
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError("the delivery-cost processes did not start")
        time.sleep(1.0)            # the subscription has reached the publisher
        for p in (sub, pub):
            p.stdin.write("go\n")
            p.stdin.flush()
        put = json.loads(pub.stdout.readline())
        time.sleep(0.2)            # the last messages arrive
        sub.stdin.write("stop\n")
        sub.stdin.flush()
        got = json.loads(sub.stdout.readline())
    finally:
        finish((sub, pub))
    if not got["messages"] or not put["messages"]:
        raise RuntimeError(f"no messages delivered (put {put['messages']}, received {got['messages']})")
    return {"deliver_us": 1e6 * got["cpu_s"] / got["messages"], "put_us": 1e6 * put["cpu_s"] / put["messages"],
            "messages_per_s": got["messages"] / got["wall_s"], "sub_cpu_pct": 100.0 * got["cpu_s"] / got["wall_s"],
            "pub_cpu_pct": 100.0 * put["cpu_s"] / put["wall_s"], "keys": keys, "rate_hz": rate_hz}


def finish(procs) -> None:
    """End bench processes that read their orders from stdin: close it, wait 5 s, then kill."""
    for p in procs:
        if p.poll() is None:
            p.stdin.close()
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()


def zenoh_counts(stats: dict) -> tuple[int, int]:
    """(messages delivered to the service's subscribers, messages it put) from its stats counters:
    accepted, rejected and dropped on arrival; inferred losses (``lost:``) were never delivered."""
    delivered = (sum(stats.get("received", {}).values()) + sum(stats.get("rejected", {}).values())
                 + sum(v for k, v in stats.get("dropped", {}).items() if not k.startswith("lost:")))
    return delivered, sum(stats.get("published", {}).values())


def account(cpu_pct: float, delivered_per_s: float, put_per_s: float, cost: dict) -> dict:
    """Split a service's CPU [% of a core] into the Zenoh floor of its traffic and the rest."""
    floor = (delivered_per_s * cost["deliver_us"] + put_per_s * cost["put_us"]) * 1e-4
    return {"cpu_pct": cpu_pct, "delivered_per_s": delivered_per_s, "put_per_s": put_per_s,
            "zenoh_floor_pct": floor, "rest_pct": cpu_pct - floor}


def start_router(env: dict | None = None) -> tuple[subprocess.Popen, str]:
    """The project's router on a free loopback port: (process, endpoint)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "cli.main", "run", "router"],
                            env=dict(env or os.environ, CLARKE_ZENOH_CONNECT=endpoint, CLARKE_LOG_LEVEL="WARNING"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(0.3)
    return proc, endpoint


def stop(proc: subprocess.Popen) -> None:
    """SIGTERM, then kill after 5 s."""
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
