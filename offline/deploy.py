"""Where a networked run's processes go, how they reach Zenoh, and how to talk to them.

Shared by ``clarke demo`` and the multi-host tests: one host on loopback (:class:`Placement`)
or three hosts as network namespaces (:class:`HostsPlacement`, on :mod:`offline.hosts`), with
or without the security profile (:func:`prepare_security`). Every process is ``clarke run
<service>`` with its settings in the environment; one-shot tools (``clarke status``, ``clarke
goto``) run as subprocesses on their role's host (:func:`run_tool`).
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from common.errors import ClarkeError


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Procs:
    """The demo's processes, each on its host (a network namespace of ``hosts``, or this one)."""

    def __init__(self, env: dict, logs: Path, progress, placement: "Placement | None" = None):
        self.env, self.logs, self.progress = env, logs, progress
        self.placement = placement or Placement()
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, *args: str, **env) -> subprocess.Popen:
        log = open(self.logs / f"{name}.log", "w")
        argv = self.placement.argv(name, [sys.executable, "-m", "cli.main", "run", name, *args])
        proc = subprocess.Popen(argv, env={**self.env, **self.placement.env(name), **env}, stdout=log,
                                stderr=subprocess.STDOUT)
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


class Placement:
    """Where each process runs and how it reaches Zenoh: one host on loopback (the default).

    ``env(name)``: the settings of process ``name`` (endpoints, security profile);
    ``argv(name, argv)``: its command line (prefixed to enter its host's namespace);
    ``tool(name, argv)``: a one-shot command (``clarke status``/``goto``) as ``name``'s role.
    """

    def __init__(self, endpoint: str = "", security_dir: Path | None = None):
        self.endpoint, self.security_dir = endpoint, security_dir

    def env(self, name: str) -> dict:
        out = {"CLARKE_ZENOH_CONNECT": self.endpoint}
        if name == "router":
            out["CLARKE_ZENOH_LISTEN"] = self.endpoint
        return {**out, **self._security_env(name)}

    def _security_env(self, name: str, host: str | None = None) -> dict:
        if self.security_dir is None:
            return {"CLARKE_SECURITY": "off"}
        from common.security import role_of

        d = self.security_dir
        out = {"CLARKE_SECURITY": "on", "CLARKE_SECURITY_CREDENTIALS_FILE": str(d / "users" / f"{role_of(name)}.cred"),
               "CLARKE_SECURITY_CA_FILE": str(d / "ca.pem")}
        if host:
            out.update(CLARKE_SECURITY_CERT_FILE=str(d / f"{host}.pem"), CLARKE_SECURITY_KEY_FILE=str(d / f"{host}.key"))
        if name == "router":
            out["CLARKE_SECURITY_DICTIONARY_FILE"] = str(d / "users" / "dictionary.txt")
        return out

    def argv(self, name: str, argv: list[str]) -> list[str]:
        return argv

    def tool(self, role: str, argv: list[str]) -> tuple[list[str], dict]:
        return argv, {"CLARKE_ZENOH_CONNECT": self.endpoint, **self._security_env(role)}


class HostsPlacement(Placement):
    """Three hosts as network namespaces (:mod:`offline.hosts`), a router on ``robot`` and ``ops``.

    Services are Zenoh clients of their host's router on ``tcp/127.0.0.1:7447`` inside the
    host: all of a host's traffic passes its router, the one place that authenticates and
    checks it. (As peers they would also gossip their loopback listeners to peers on other
    hosts, which then fail to reach them directly: a peer on ``view`` connected to ``ops``'s
    router listed only the other host's services. Measured; client mode listed all.) The ``ops`` router links to the ``robot`` router on port
    7448 (TLS with mutual authentication under the security profile); the ``view`` host has
    no router and connects to ``ops``'s.
    """

    HOST = {"router-robot": "robot", "bridge": "robot", "controller": "robot", "actuator-sim": "robot",
            "router-ops": "ops", "planner": "ops", "trajectory": "ops", "recorder": "ops", "operator": "ops",
            "viewer": "view"}
    LOCAL = "tcp/127.0.0.1:7447"

    def __init__(self, hosts, security_dir: Path | None = None):
        super().__init__("", security_dir)
        self.hosts = hosts
        self.link = "tls" if security_dir is not None else "tcp"

    def link_endpoint(self, host: str) -> str:
        return f"{self.link}/{self.hosts.address(host)}:7448"

    def env(self, name: str) -> dict:
        host = self.HOST[name]
        role = "router" if name.startswith("router-") else name
        out = {"CLARKE_ZENOH_CONNECT": self.LOCAL if host != "view" else self.link_endpoint("ops"),
               "CLARKE_ZENOH_MODE": "client"}
        if role == "router":
            out["CLARKE_ZENOH_LISTEN"] = f"{self.LOCAL},{self.link_endpoint(host)}"
            out["CLARKE_ZENOH_MODE"] = "router"
            out["CLARKE_ZENOH_ROUTER_CONNECT"] = self.link_endpoint("robot") if host == "ops" else ""
            out["CLARKE_SECURITY_ROUTERS"] = "robot,ops"
        return {**out, **self._security_env(role, host)}

    def argv(self, name: str, argv: list[str]) -> list[str]:
        if name.startswith("router-"):
            argv = [a if a != name else "router" for a in argv]
        return self.hosts.cmd(self.HOST[name], argv)

    def tool(self, role: str, argv: list[str]) -> tuple[list[str], dict]:
        env = self.env(role)
        return self.hosts.cmd(self.HOST[role], argv), env


def run_tool(placement: Placement, role: str, args: list[str], env: dict, timeout: float) -> subprocess.CompletedProcess:
    argv, extra = placement.tool(role, [sys.executable, "-m", "cli.main", *args])
    return subprocess.run(argv, env={**env, **extra}, capture_output=True, text=True, timeout=timeout)


def live_services(placement: Placement, env: dict) -> set[str]:
    done = run_tool(placement, "viewer", ["status", "--json", "--wait", "0.5"], env, timeout=30)
    if done.returncode != 0:
        return set()
    return {s["service"] for s in json.loads(done.stdout)["services"]}



def prepare_security(folder: Path, net=None) -> Path:
    """A CA, host certificates (with the hosts' addresses) and every role's credentials in ``folder``."""
    from common.security import ROLES

    from .certs import make_certs, make_credentials

    names = {h: ([net.address(h)] if net else []) for h in ("robot", "ops", "view")}
    make_certs(folder, names, overwrite=True)
    make_credentials(folder, list(ROLES), overwrite=True)
    return folder
