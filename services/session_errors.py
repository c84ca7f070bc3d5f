"""Why a Zenoh session did not open, in one line: the endpoint, the setting, and who holds a busy port.

zenoh 1.x raises ``zenoh.ZError`` from ``zenoh.open`` with the Rust source location of every
layer appended (``... at /root/.cargo/.../unicast.rs:338.``). What it says, as tried with
eclipse-zenoh 1.10:

==========================================  =======================================================
cause                                       message (locations removed)
==========================================  =======================================================
listen port in use                          ``Can not create a new TCP listener bound to
                                            tcp/127.0.0.1:7447: [127.0.0.1:7447: Address already in
                                            use (os error 98)]``
listen address not on this host             same, ``Cannot assign requested address (os error 99)``
client mode, nothing at the connect         ``Unable to connect to any of [Single(tcp/...)]!``
endpoint without a port, port > 65535       ``invalid socket address``, ``invalid port value``
unknown protocol                            ``Unicast not supported for foo protocol``
==========================================  =======================================================

The last two never reach Zenoh: :func:`common.config.check_endpoint` refuses them first. A
port in use is traced to the process that listens on it through Linux ``/proc`` (best effort:
``/proc/net/tcp*`` gives the socket's inode, ``/proc/<pid>/fd`` the process that has it open).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

_LOCATION = re.compile(r"\s+at \S+\.rs:\d+\.?")
_OS_ERROR = re.compile(r"\(os error (\d+)\)")
_BOUND_TO = re.compile(r"bound to (\S+?):\s*\[")
#: /proc/net files and the state of a socket that waits for peers (TCP LISTEN, UDP unconnected).
_PROC_NET = {"tcp": (("tcp", "tcp6"), "0A"), "udp": (("udp", "udp6"), "07")}


def without_locations(text: str) -> str:
    """``text`` on one line without the Rust source locations zenoh appends."""
    return " ".join(_LOCATION.sub("", text).split())


def describe_open_error(settings, text: str) -> str:
    """One line on why ``zenoh.open`` failed with ``settings`` (a :class:`common.config.Settings`)."""
    clean = without_locations(text)
    mode = settings.zenoh_mode
    errno = _OS_ERROR.search(clean)
    reason = os.strerror(int(errno.group(1))).lower() if errno else None
    bound = _BOUND_TO.search(clean)
    if bound or "listener" in clean:
        endpoint = bound.group(1) if bound else ", ".join(settings.zenoh_listen)
        setting = "zenoh_listen, or zenoh_connect for the router" if mode == "router" else "zenoh_listen"
        line = f"cannot listen on {endpoint} ({setting}): {reason or clean}"
        if errno and int(errno.group(1)) == 98:
            holder = port_holder(endpoint)
            line += f"; held by {holder}" if holder else "; by another process"
        return line
    if "Unable to connect" in clean:
        return (f"cannot connect to {', '.join(settings.zenoh_connect) or 'nothing'} (zenoh_connect, {mode} mode): "
                f"no router or peer answers there")
    return (f"cannot open the Zenoh session ({mode} mode, zenoh_connect {list(settings.zenoh_connect)}, "
            f"zenoh_listen {list(settings.zenoh_listen)}): {clean}")


def port_holder(endpoint: str, proc: Path = Path("/proc")) -> str | None:
    """``pid <pid>: <command>`` of the process listening on the port of ``endpoint`` (``tcp/host:port``), if known."""
    protocol, _, address = endpoint.partition("/")
    _, _, port = address.split("?", 1)[0].split("#", 1)[0].rpartition(":")
    if protocol not in ("tcp", "tls", "ws", "udp", "quic") or not port.isdigit():
        return None
    files, state = _PROC_NET["udp" if protocol in ("udp", "quic") else "tcp"]
    inodes = set()
    for name in files:
        try:
            lines = (proc / "net" / name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            if len(cols) > 9 and cols[3] == state and int(cols[1].rpartition(":")[2], 16) == int(port):
                inodes.add(f"socket:[{cols[9]}]")
    if not inodes:
        return None
    for pid in sorted((p for p in os.listdir(proc) if p.isdigit()), key=int):
        try:
            fds = os.listdir(proc / pid / "fd")
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(proc / pid / "fd" / fd) in inodes:
                    return f"pid {pid}: {_command(proc / pid)}"
            except OSError:
                continue
    return None


def _command(folder: Path) -> str:
    """A short command line: ``clarke run router`` for ``python -m cli.main run router`` or ``bin/clarke run router``."""
    try:
        argv = [a.decode(errors="replace") for a in (folder / "cmdline").read_bytes().split(b"\0") if a]
    except OSError:
        return "?"
    if "cli.main" in argv:
        argv = ["clarke", *argv[argv.index("cli.main") + 1:]]
    elif len(argv) > 1 and Path(argv[1]).name == "clarke":
        argv = ["clarke", *argv[2:]]
    elif argv:
        argv = [Path(argv[0]).name, *argv[1:]]
    line = " ".join(argv)
    return line if len(line) <= 80 else line[:77] + "..."
