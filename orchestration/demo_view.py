"""Watching a running ``clarke demo``: the commands that reach its router, and ``--viewer``.

The demo's router listens on a free loopback port chosen at start
(:func:`orchestration.deploy.free_port`), so a tool started next to it with the default endpoint
finds nothing. :func:`connect_lines` are the exact commands, printed among the demo's first
lines, that connect ``clarke status`` or ``clarke run viewer`` to this run (with its robot file
and, under ``--security on``, the viewer role's credentials).

``--viewer`` starts the Foxglove viewer (``clarke run viewer``, :mod:`services.viewer`) as one
more process of the demo. Its port (:func:`viewer_port`): ``--viewer-port`` if given (refused
at once when taken), else ``viewer_port`` of the settings (8765) when free, else any free
port, which the viewer publishes in its stats (``detail.url``). :class:`ViewerWatch` reads the
viewer's stats as ``clarke status`` does (the instance the demo started, by its pid): the URL,
and the WebSocket clients it registered (``events.client_connected``, counted from
foxglove-sdk's own log records), for ``--viewer-wait``. With ``--hosts 3`` it is refused: the
view host is a network namespace that nothing outside it can reach.
"""

from __future__ import annotations

import os
import shlex
import socket
import time
from pathlib import Path

from common.errors import ClarkeError, ConfigError
from services.session import instance_prefix

from .deploy import Placement, status_report

#: Seconds between two looks at the viewer's stats (it publishes them every 0.5 s in the demo).
POLL_S = 0.5
#: Seconds of stats each look gathers.
LOOK_S = 0.6


def check_viewer_choices(viewer: bool, hosts: int, port: int | None, wait_s: float) -> None:
    """Refuse ``--viewer-port`` / ``--viewer-wait`` without ``--viewer`` and ``--viewer`` with ``--hosts 3``."""
    if not viewer:
        if port is not None or wait_s:
            raise ConfigError("--viewer-port and --viewer-wait need --viewer")
        return
    if hosts != 1:
        raise ConfigError("--viewer needs --hosts 1: with --hosts 3 the viewer's host is a network namespace that "
                          "no Foxglove outside it can reach (the demo prints the command that connects a tool there)")


def _port_free(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # as the viewer's server binds
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def viewer_port(host: str, requested: int | None, preferred: int) -> tuple[int, str | None]:
    """The port for the demo's viewer and, if it is not the one asked for, a note why.

    ``requested`` (``--viewer-port``): that port, a ConfigError if it is taken; 0 is any free
    port. Else ``preferred`` (the ``viewer_port`` setting, 8765) when it is free, else 0 (the
    viewer picks a free port and publishes it) with a note naming the taken port.
    """
    if requested is not None:
        if requested and not _port_free(host, requested):
            raise ConfigError(f"--viewer-port {requested}: {host}:{requested} is in use (another viewer?); "
                              f"give a free port, or 0 for any")
        return requested, None
    if preferred and _port_free(host, preferred):
        return preferred, None
    return 0, (f"port {preferred} is in use" if preferred else None)


def clarke_command() -> str:
    """How to call ``clarke`` here: ``bin/clarke`` of this checkout (relative to the working directory
    when inside it), else the installed ``clarke``."""
    script = Path(__file__).resolve().parents[1] / "bin" / "clarke"
    if not script.is_file():
        return "clarke"
    try:
        return str(script.relative_to(Path.cwd()))
    except ValueError:
        return str(script)


def connect_lines(placement: Placement, robot_file: str | None) -> list[str]:
    """The shell commands that connect ``clarke status`` and ``clarke run viewer`` to the demo's routers.

    Run as the ``viewer`` role on its host (:meth:`~orchestration.deploy.Placement.tool`): the endpoint,
    the security settings when security is on (a line with ``CLARKE_SECURITY=off`` only when the
    caller's environment says otherwise), and ``CLARKE_ROBOT_FILE`` for a robot file of one's own.
    """
    lines = []
    for args in (["status"], ["run", "viewer"]):
        argv, env = placement.tool("viewer", [clarke_command(), *args])
        if env.get("CLARKE_SECURITY") == "off" and os.environ.get("CLARKE_SECURITY", "off") == "off":
            env = {k: v for k, v in env.items() if k != "CLARKE_SECURITY"}
        if robot_file:
            env["CLARKE_ROBOT_FILE"] = str(Path(robot_file).resolve())
        assign = [f"{k}={v}" for k, v in env.items()]
        at = argv.index(clarke_command())
        if at:   # a command that enters the host (ip netns exec ...): the settings go through env(1)
            words = argv[:at] + ["env"] + assign + argv[at:]
        else:
            words = assign + argv
        lines.append(shlex.join(words))
    return lines


class ViewerWatch:
    """The stats of the viewer the demo started (pid ``pid``), through ``clarke status`` as the viewer role.

    ``tools`` None: in this process (:func:`services.status.collect_status`), else ``clarke
    status`` as a subprocess with that environment (security on).
    """

    def __init__(self, robot, settings, placement: Placement, tools: dict | None, pid: int):
        self.robot, self.settings, self.placement, self.tools = robot, settings, placement, tools
        self.prefix = instance_prefix(pid)

    def stats(self) -> dict:
        """The viewer's last stats message ({} if none arrived)."""
        if self.tools is None:
            from services.status import collect_status
            report = collect_status(self.robot, self.settings, wait_s=LOOK_S)
        else:
            report = status_report(self.placement, self.tools, wait_s=LOOK_S) or {"services": []}
        for s in report["services"]:
            if s["service"] == "viewer" and s["instance"].startswith(self.prefix) and s.get("stats"):
                return s["stats"]
        return {}

    def url(self, host: str, port: int, timeout_s: float, check) -> str:
        """The viewer's WebSocket URL: ``ws://host:port``, or, for port 0, the one its stats publish (within ``timeout_s``)."""
        if port:
            return f"ws://{host}:{port}"
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            check()
            url = (self.stats().get("detail") or {}).get("url")
            if isinstance(url, str) and url.startswith("ws://"):
                return url
            time.sleep(POLL_S)
        raise ClarkeError(f"the viewer published no URL within {timeout_s:g} s; see viewer.log in the output folder")

    def wait_client(self, wait_s: float, check) -> float | None:
        """Wait up to ``wait_s`` s until the viewer has registered a WebSocket client; the seconds it took, or None."""
        t0 = time.monotonic()
        while True:
            check()
            if (self.stats().get("events") or {}).get("client_connected", 0) > 0:
                return time.monotonic() - t0
            if time.monotonic() - t0 >= wait_s:
                return None
            time.sleep(POLL_S)
