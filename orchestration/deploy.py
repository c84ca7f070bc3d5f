"""Where a networked run's processes go, how they reach Zenoh, and how to talk to them.

Shared by ``clarke demo`` and the multi-host tests: one host on loopback (:class:`Placement`)
or three hosts as network namespaces (:class:`HostsPlacement`, on :mod:`testbed.hosts`), with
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
    """A loopback TCP port that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Procs:
    """The demo's processes, each on its host (a network namespace of ``hosts``, or this one)."""

    def __init__(self, env: dict, logs: Path, progress, placement: "Placement | None" = None):
        self.env, self.logs, self.progress = env, logs, progress
        self.placement = placement or Placement()
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self._specs: dict[str, tuple[list[str] | None, tuple, dict]] = {}
        self._stopped: set[int] = set()   # pids stopped on purpose (kill, restart): not a failure

    def start(self, name: str, *args: str, argv: list[str] | None = None, **env) -> subprocess.Popen:
        """Start ``clarke run <name> *args`` (or ``argv``) on ``name``'s host; its output goes to ``<name>.log``."""
        self._specs[name] = (argv, args, env)
        log = open(self.logs / f"{name}.log", "a")
        full = self.placement.argv(name, argv or [sys.executable, "-m", "cli.main", "run", name, *args])
        proc = subprocess.Popen(full, env={**self.env, **self.placement.env(name), **env}, stdout=log,
                                stderr=subprocess.STDOUT)
        log.close()
        self.procs = [(n, p) for n, p in self.procs if n != name] + [(name, proc)]
        return proc

    def get(self, name: str) -> subprocess.Popen:
        """The running process ``name``."""
        return dict(self.procs)[name]

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` to ``name``; when it ends the process, that is no failure of the run."""
        proc = self.get(name)
        if sig in (signal.SIGKILL, signal.SIGTERM, signal.SIGINT):
            self._stopped.add(proc.pid)
        proc.send_signal(sig)
        if sig == signal.SIGKILL:
            proc.wait(timeout=10)

    def restart(self, name: str) -> subprocess.Popen:
        """kill -9 ``name`` and start it again as before."""
        self.kill(name)
        argv, args, env = self._specs[name]
        return self.start(name, *args, argv=argv, **env)

    def check(self) -> None:
        """Raise ClarkeError with its log's tail if a process ended that was not stopped on purpose."""
        for name, proc in self.procs:
            if proc.poll() is not None and proc.pid not in self._stopped:
                tail = (self.logs / f"{name}.log").read_text()[-2000:]
                raise ClarkeError(f"{name} exited with {proc.returncode}:\n{tail}")

    def stop_all(self) -> dict[str, float]:
        """SIGTERM every process (last started first), SIGKILL after 5 s; seconds each took."""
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


def security_env(security_dir: Path | None, name: str, host: str | None = None, tls: bool = False) -> dict:
    """The security settings of process ``name``: the files it gets, and no others (docs/security.md).

    Every process gets its role's credentials. A router (``name == "router"``) also gets the
    users' dictionary, the CA and ``host``'s router certificates: the listen pair and the link
    pair. Any other process gets no certificate and no key, unless it reaches its router over
    TLS from another host (``tls``): then the CA and ``host``'s client certificate. No service
    ever gets a router's key.
    """
    if security_dir is None:
        return {"CLARKE_SECURITY": "off"}
    from common.security import role_of

    d = security_dir
    out = {"CLARKE_SECURITY": "on", "CLARKE_SECURITY_CREDENTIALS_FILE": str(d / "users" / f"{role_of(name)}.cred")}
    if name == "router":
        out["CLARKE_SECURITY_DICTIONARY_FILE"] = str(d / "users" / "dictionary.txt")
        if host:
            out.update(CLARKE_SECURITY_CA_FILE=str(d / "ca.pem"),
                       CLARKE_SECURITY_CERT_FILE=str(d / f"{host}.pem"), CLARKE_SECURITY_KEY_FILE=str(d / f"{host}.key"),
                       CLARKE_SECURITY_LINK_CERT_FILE=str(d / f"{host}.link.pem"),
                       CLARKE_SECURITY_LINK_KEY_FILE=str(d / f"{host}.link.key"))
    elif tls:
        if not host:
            raise ClarkeError(f"{name} connects over TLS: name the host whose client certificate it gets")
        out.update(CLARKE_SECURITY_CA_FILE=str(d / "ca.pem"),
                   CLARKE_SECURITY_CERT_FILE=str(d / "clients" / f"{host}.pem"),
                   CLARKE_SECURITY_KEY_FILE=str(d / "clients" / f"{host}.key"))
    return out


class Placement:
    """Where each process runs and how it reaches Zenoh: one host on loopback (the default).

    ``env(name)``: the settings of process ``name`` (endpoints, security profile);
    ``argv(name, argv)``: its command line (prefixed to enter its host's namespace);
    ``tool(name, argv)``: a one-shot command (``clarke status``/``goto``) as ``name``'s role.
    """

    def __init__(self, endpoint: str = "", security_dir: Path | None = None):
        self.endpoint, self.security_dir = endpoint, security_dir

    def env(self, name: str) -> dict:
        """The environment of process ``name``: its endpoints and security settings."""
        out = {"CLARKE_ZENOH_CONNECT": self.endpoint}
        if name == "router":
            out["CLARKE_ZENOH_LISTEN"] = self.endpoint
        return {**out, **self._security_env(name)}

    def _security_env(self, name: str, host: str | None = None, tls: bool = False) -> dict:
        return security_env(self.security_dir, name, host, tls)

    def argv(self, name: str, argv: list[str]) -> list[str]:
        """The command line of process ``name`` (entering its host where there are hosts)."""
        return argv

    def tool(self, role: str, argv: list[str]) -> tuple[list[str], dict]:
        """A one-shot tool's command line and environment, run as ``role``."""
        return argv, {"CLARKE_ZENOH_CONNECT": self.endpoint, **self._security_env(role)}


class HostsPlacement(Placement):
    """Three hosts as network namespaces (:mod:`testbed.hosts`), a router on ``robot`` and ``ops``.

    Services are Zenoh clients of their host's router on ``tcp/127.0.0.1:7447`` inside the
    host: all of a host's traffic passes its router, the one place that authenticates and
    checks it. (As peers they would also gossip their loopback listeners to peers on other
    hosts, which then fail to reach them directly: a peer on ``view`` connected to ``ops``'s
    router listed only the other host's services. Measured; client mode listed all.) The ``ops`` router links to the ``robot`` router on port
    7448 (TLS with mutual authentication under the security profile); the ``view`` host has
    no router and connects to ``ops``'s.
    """

    HOST = {"router-robot": "robot", "bridge": "robot", "controller": "robot", "actuator-sim": "robot", "drive-sim": "robot",
            "router-ops": "ops", "planner": "ops", "trajectory": "ops", "recorder": "ops", "operator": "ops",
            "viewer": "view", "link-proxy": "ops"}
    LOCAL = "tcp/127.0.0.1:7447"
    PROXY_PORT, PROXY_CONTROL_PORT = 7450, 7451

    def __init__(self, hosts, security_dir: Path | None = None, link_proxy: bool = False):
        super().__init__("", security_dir)
        self.hosts = hosts
        self.link = "tls" if security_dir is not None else "tcp"
        self.link_proxy = link_proxy

    def proxy_argv(self) -> list[str]:
        """The delay proxy on ``ops`` that the ``ops`` router's link to ``robot`` passes (with ``link_proxy``)."""
        return [sys.executable, "-m", "testbed.delay_proxy", "--listen", f"127.0.0.1:{self.PROXY_PORT}",
                "--upstream", f"{self.hosts.address('robot')}:7448", "--control", f"127.0.0.1:{self.PROXY_CONTROL_PORT}"]

    def proxy(self, **cmd) -> dict:
        """Send one command to the link's delay proxy (from inside ``ops``); its reply."""
        code = ("import json, sys; from testbed.delay_proxy import control; "
                f"print(json.dumps(control('127.0.0.1', {self.PROXY_CONTROL_PORT}, **json.loads(sys.argv[1]))))")
        done = self.hosts.run("ops", [sys.executable, "-c", code, json.dumps(cmd)], capture_output=True, text=True,
                              timeout=20)
        if done.returncode != 0:
            raise ClarkeError(f"delay proxy command {cmd} failed: {done.stderr.strip()[-300:]}")
        return json.loads(done.stdout)

    def link_endpoint(self, host: str) -> str:
        """Where ``host``'s router listens for the other router."""
        return f"{self.link}/{self.hosts.address(host)}:7448"

    def env(self, name: str) -> dict:
        """The environment of process ``name``: its endpoints and security settings."""
        if name == "link-proxy":
            return {}
        host = self.HOST[name]
        role = "router" if name.startswith("router-") else name
        out = {"CLARKE_ZENOH_CONNECT": self.LOCAL if host != "view" else self.link_endpoint("ops"),
               "CLARKE_ZENOH_MODE": "client"}
        if role == "router":
            out["CLARKE_ZENOH_LISTEN"] = f"{self.LOCAL},{self.link_endpoint(host)}"
            out["CLARKE_ZENOH_MODE"] = "router"
            via = f"{self.link}/127.0.0.1:{self.PROXY_PORT}" if self.link_proxy else self.link_endpoint("robot")
            out["CLARKE_ZENOH_ROUTER_CONNECT"] = via if host == "ops" else ""
            out["CLARKE_SECURITY_ROUTERS"] = "robot,ops"
        return {**out, **self._security_env(role, host, tls=host == "view")}

    def argv(self, name: str, argv: list[str]) -> list[str]:
        """The command line of process ``name`` (entering its host where there are hosts)."""
        if name.startswith("router-"):
            argv = [a if a != name else "router" for a in argv]
        return self.hosts.cmd(self.HOST[name], argv)

    def tool(self, role: str, argv: list[str]) -> tuple[list[str], dict]:
        """A one-shot tool's command line and environment, run as ``role``."""
        env = self.env(role)
        return self.hosts.cmd(self.HOST[role], argv), env


def run_tool(placement: Placement, role: str, args: list[str], env: dict, timeout: float) -> subprocess.CompletedProcess:
    """Run ``clarke <args>`` as ``role`` on its host; the completed process."""
    argv, extra = placement.tool(role, [sys.executable, "-m", "cli.main", *args])
    return subprocess.run(argv, env={**env, **extra}, capture_output=True, text=True, timeout=timeout)


def status_report(placement: Placement, env: dict, wait_s: float = 0.5) -> dict | None:
    """``clarke status --json`` as the viewer, on the viewer's host (None if it failed)."""
    done = run_tool(placement, "viewer", ["status", "--json", "--wait", str(wait_s)], env, timeout=30)
    if done.returncode != 0:
        return None
    return json.loads(done.stdout)


def live_services(placement: Placement, env: dict) -> set[str]:
    """The names of the services ``clarke status`` lists (empty if it failed)."""
    report = status_report(placement, env)
    return {s["service"] for s in report["services"]} if report else set()



def prepare_security(folder: Path, net=None) -> Path:
    """A CA, the routers' certificates (with the hosts' addresses), ``view``'s client certificate and every role's credentials in ``folder``."""
    from common.security import ROLES

    from certificates.certs import make_certs, make_credentials

    names = {h: ([net.address(h)] if net else []) for h in ("robot", "ops")}
    make_certs(folder, names, overwrite=True, clients=["view"])
    make_credentials(folder, list(ROLES), overwrite=True)
    return folder
