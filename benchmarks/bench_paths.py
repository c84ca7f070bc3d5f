"""``clarke bench-paths``: what routers, TLS and the security profile add per message.

Figures, not tests. One publisher and one subscriber process exchange ``measured``-sized
messages (msgpack with a stamp, about 90 bytes) at ``rate_hz``; the subscriber takes
``receipt time - stamp`` (CLOCK_REALTIME; every process runs on this machine, so one clock).
The paths, from the bare transport to the deployed one:

- ``peer-peer``: two Zenoh peers on loopback, connected directly (the floor);
- ``client-router-client``: two clients of one router on loopback (one router hop);
- ``+security``: the same with users and access control on the router;
- ``3 hosts tcp``: the publisher a client on ``robot``, the subscriber a client on ``ops``,
  through both routers and the veth bridge between the namespaces (two router hops);
- ``3 hosts tls+security``: the same with mutual TLS between the routers, users and
  access control: the secured deployment of ``clarke demo --hosts 3 --security on``.

The publisher runs as the ``bridge`` role and the subscriber as the ``planner`` (the access
control lets the one put and the other subscribe to ``measured``).
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

KEY = "clarke/bench/0/measured"


def _settings_env(connect: str, mode: str, security_dir: Path | None, role: str, host: str | None) -> dict:
    from orchestration.deploy import security_env

    return {"CLARKE_ZENOH_CONNECT": connect, "CLARKE_ZENOH_MODE": mode, **security_env(security_dir, role, host)}


def _endpoint_main(argv: list[str]) -> int:
    """``python -m benchmarks.bench_paths pub|sub ROLE COUNT RATE``, settings from the environment."""
    import msgpack

    from common.config import load_settings
    from services.runtime import open_session

    what, role, count, rate = argv[0], argv[1], int(argv[2]), float(argv[3])
    settings, _ = load_settings({})
    with open_session(settings, role, "bench") as session:
        if what == "sub":
            got: list[float] = []

            def on_sample(sample):
                """Latency of one received message: receipt time minus its stamp."""
                got.append((time.time_ns() - msgpack.unpackb(sample.payload.to_bytes())["stamp"]) * 1e-9)

            sub = session.declare_subscriber(KEY, on_sample)
            print("ready", flush=True)
            deadline = time.monotonic() + count / rate + 20.0
            while len(got) < count and time.monotonic() < deadline:
                time.sleep(0.05)
            sub.undeclare()
            print(json.dumps(got), flush=True)
        else:
            pub = session.declare_publisher(KEY)
            time.sleep(1.0)   # routes to the subscriber
            period = 1.0 / rate
            t = time.monotonic()
            for i in range(count + 50):
                t += period
                delay = t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                pub.put(msgpack.packb({"v": 1, "seq": i, "stamp": time.time_ns(), "position": [0.0, 0.0],
                                       "joints": [0.0] * 5}))
            time.sleep(0.5)
            pub.undeclare()
    return 0


def _pair(sub_cmd, pub_cmd, sub_env, pub_env, count: int, rate: float) -> list[float]:
    argv = [sys.executable, "-m", "benchmarks.bench_paths"]
    base = dict(os.environ, PYTHONUNBUFFERED="1", CLARKE_LOG_LEVEL="WARNING")
    sub = subprocess.Popen(sub_cmd(argv + ["sub", "planner", str(count), str(rate)]), env={**base, **sub_env},
                           stdout=subprocess.PIPE, text=True)
    try:
        if sub.stdout.readline().strip() != "ready":
            raise RuntimeError("the subscriber did not start")
        pub = subprocess.run(pub_cmd(argv + ["pub", "bridge", str(count), str(rate)]), env={**base, **pub_env},
                             timeout=count / rate + 60)
        if pub.returncode != 0:
            raise RuntimeError(f"the publisher failed ({pub.returncode})")
        out, _ = sub.communicate(timeout=count / rate + 60)
        return json.loads(out.strip().splitlines()[-1])[50:] if out.strip() else []
    finally:
        if sub.poll() is None:
            sub.kill()


def _figures(name: str, lat: list[float]) -> dict:
    import numpy as np

    a = np.array(lat) * 1e6
    return {"path": name, "n": len(a), "p50_us": round(float(np.percentile(a, 50)), 1),
            "p99_us": round(float(np.percentile(a, 99)), 1), "max_us": round(float(a.max()), 1)}


def run(count: int = 2000, rate_hz: float = 200.0, hosts: bool = True, progress=print) -> list[dict]:
    """Measure every path; one row of figures per path (the three-host rows need root)."""
    from orchestration.deploy import Placement, Procs, free_port, prepare_security

    rows = []
    same = lambda argv: argv  # noqa: E731
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sec = prepare_security(tmp / "security")
        a, b = free_port(), free_port()
        rows.append(_figures("peer-peer (loopback)", _pair(
            same, same, {"CLARKE_ZENOH_LISTEN": f"tcp/127.0.0.1:{a}", "CLARKE_ZENOH_CONNECT": ""},
            {"CLARKE_ZENOH_CONNECT": f"tcp/127.0.0.1:{a}", "CLARKE_ZENOH_LISTEN": f"tcp/127.0.0.1:{b}"},
            count, rate_hz)))
        progress(rows[-1])
        for security in (None, sec):
            endpoint = f"tcp/127.0.0.1:{free_port()}"
            placement = Placement(endpoint, security)
            procs = Procs(dict(os.environ, CLARKE_LOG_LEVEL="WARNING", CLARKE_ROBOT="bench"), tmp, progress, placement)
            try:
                procs.start("router")
                time.sleep(0.5)
                rows.append(_figures("client-router-client" + (" +security" if security else ""), _pair(
                    same, same, _settings_env(endpoint, "client", security, "planner", None),
                    _settings_env(endpoint, "client", security, "bridge", None), count, rate_hz)))
                progress(rows[-1])
            finally:
                procs.stop_all()
        if hosts:
            rows += _three_hosts(tmp, count, rate_hz, progress)
    return rows


def _three_hosts(tmp: Path, count: int, rate_hz: float, progress) -> list[dict]:
    from orchestration.deploy import HostsPlacement, Procs, prepare_security
    from testbed.hosts import Hosts, check_root

    check_root("clarke bench-paths (three hosts)")
    rows = []
    for secure in (False, True):
        with contextlib.ExitStack() as stack:
            net = stack.enter_context(Hosts(("robot", "ops", "view")))
            sec = prepare_security(tmp / f"security-hosts-{secure}", net) if secure else None
            placement = HostsPlacement(net, sec)
            procs = Procs(dict(os.environ, CLARKE_LOG_LEVEL="WARNING", CLARKE_ROBOT="bench"), tmp, progress, placement)
            try:
                procs.start("router-robot")
                procs.start("router-ops")
                time.sleep(1.0)
                local = HostsPlacement.LOCAL
                rows.append(_figures("3 hosts " + ("tls+security" if secure else "tcp"), _pair(
                    lambda argv: net.cmd("ops", argv), lambda argv: net.cmd("robot", argv),
                    _settings_env(local, "client", sec, "planner", "ops"),
                    _settings_env(local, "client", sec, "bridge", "robot"), count, rate_hz)))
                progress(rows[-1])
            finally:
                procs.stop_all()
    return rows


def format_rows(rows: list[dict]) -> str:
    """The rows as a fixed-width table."""
    lines = [f"{'path':34} {'n':>6} {'p50 [us]':>10} {'p99 [us]':>10} {'max [us]':>10}"]
    lines += [f"{r['path']:34} {r['n']:6d} {r['p50_us']:10.1f} {r['p99_us']:10.1f} {r['max_us']:10.1f}" for r in rows]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(_endpoint_main(sys.argv[1:]))
