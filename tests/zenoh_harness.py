"""Helpers of the integration tests: service processes, an in-test Zenoh peer, waiting."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import json

import msgpack
import zenoh

ROOT = Path(__file__).resolve().parents[1]
STOP_BOUND_S = 2.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float, what: str, interval: float = 0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def wait_alive(bus, service: str, timeout: float = 20.0, robot: str = "demo"):
    """The first stats message of ``service`` on ``bus`` (the service is up and publishing)."""
    return wait_for(lambda: bus.stats(robot, service), timeout, f"stats of {service}")


class Processes:
    """Starts `clarke run <service>` processes against one router; stops them and checks they stopped."""

    def __init__(self, endpoint: str, tmp: Path):
        self.endpoint, self.tmp = endpoint, tmp
        self.procs: list[tuple[str, subprocess.Popen, Path]] = []

    def env(self, **settings) -> dict:
        env = dict(os.environ, CLARKE_ZENOH_CONNECT=self.endpoint, CLARKE_STATS_PERIOD_S="0.25",
                   PYTHONUNBUFFERED="1")
        env.update({f"CLARKE_{k.upper()}": str(v) for k, v in settings.items()})
        return env

    def start(self, service: str, *args: str, **settings) -> subprocess.Popen:
        log = self.tmp / f"{service}-{len(self.procs)}.log"
        proc = subprocess.Popen([sys.executable, "-m", "cli.main", "run", service, *args], cwd=ROOT,
                                env=self.env(**settings), stdout=open(log, "w"), stderr=subprocess.STDOUT)
        self.procs.append((service, proc, log))
        return proc

    def run_cli(self, *args, timeout: float = 30.0, **settings) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=ROOT, env=self.env(**settings),
                              capture_output=True, text=True, timeout=timeout)

    def log(self, proc) -> str:
        for _, p, log in self.procs:
            if p is proc:
                return log.read_text()
        return ""

    def stop(self, proc, sig=signal.SIGTERM) -> float:
        """Signal ``proc`` and return how long it took to exit (kills it after 5 s).

        A process that does not exit in time gets its threads' stacks dumped into its log
        first (py-spy, a test dependency), so that a hang seen once in CI says where it was.
        """
        t = time.monotonic()
        proc.send_signal(sig)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._dump_stacks(proc)
            proc.kill()
            proc.wait()
            return float("inf")
        return time.monotonic() - t

    def _dump_stacks(self, proc) -> None:
        spy = Path(sys.executable).with_name("py-spy")
        for _, p, log in self.procs:
            if p is proc and spy.exists():
                try:
                    out = subprocess.run([str(spy), "dump", "--pid", str(proc.pid)], capture_output=True, text=True,
                                         timeout=20)
                    text = out.stdout + out.stderr
                except (OSError, subprocess.TimeoutExpired) as exc:
                    text = f"py-spy dump failed: {exc}"
                with open(log, "a") as f:
                    f.write(f"\n==== not stopped 5 s after the signal; py-spy dump:\n{text}\n")
                print(f"{log.name}: not stopped 5 s after the signal; stacks:\n{text[-4000:]}")

    def stop_all(self) -> dict[str, float]:
        times = {}
        for name, proc, _ in reversed(self.procs):
            if proc.poll() is None:
                times[f"{name}:{proc.pid}"] = self.stop(proc)
        return times


class Bus:
    """An in-test Zenoh peer: collects messages by key and publishes raw payloads."""

    def __init__(self, endpoint: str):
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
        conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
        self.session = zenoh.open(conf)
        self.messages: dict[str, list] = {}
        self.lock = threading.Lock()
        self.subs = []
        self.pubs = {}

    def subscribe(self, pattern: str):
        def on(sample):
            try:
                msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            except Exception:
                msg = sample.payload.to_bytes()
            with self.lock:
                self.messages.setdefault(str(sample.key_expr), []).append((time.time_ns(), msg))
        self.subs.append(self.session.declare_subscriber(pattern, on))

    def get(self, key: str) -> list:
        with self.lock:
            return [m for _, m in self.messages.get(key, [])]

    def put(self, key: str, payload: bytes) -> None:
        if key not in self.pubs:
            self.pubs[key] = self.session.declare_publisher(key)
        self.pubs[key].put(payload)

    def stats(self, robot: str, service: str) -> dict | None:
        with self.lock:
            found = [m for k, v in self.messages.items() if k.startswith(f"clarke/{robot}/stats/{service}/")
                     for _, m in v]
        return found[-1] if found else None

    def close(self):
        for s in self.subs:
            s.undeclare()
        for p in self.pubs.values():
            p.undeclare()
        self.session.close()




def client_config(endpoint: str, user: str | None = None, password: str | None = None, ca: str | None = None,
                  cert: str | None = None, key: str | None = None) -> zenoh.Config:
    """A plain Zenoh client of ``endpoint`` (multicast scouting off) that fails at once when refused.

    Optionally with a user and password (usrpwd), the CA to trust (TLS) and a client
    certificate and key (mutual TLS): what a user's own program, or an intruder, would set.
    """
    conf = zenoh.Config()
    for path, value in {"mode": "client", "connect/endpoints": [endpoint], "listen/endpoints": [],
                        "scouting/multicast/enabled": False, "connect/timeout_ms": 0,
                        "connect/exit_on_failure": True}.items():
        conf.insert_json5(path, json.dumps(value))
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    if ca:
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(ca))
    if cert:
        conf.insert_json5("transport/link/tls/enable_mtls", "true")
        conf.insert_json5("transport/link/tls/connect_private_key", json.dumps(key))
        conf.insert_json5("transport/link/tls/connect_certificate", json.dumps(cert))
    return conf


def opens(conf: zenoh.Config) -> bool:
    """Whether a session of ``conf`` opens (closed again at once)."""
    try:
        session = zenoh.open(conf)
    except zenoh.ZError:
        return False
    session.close()
    return True
