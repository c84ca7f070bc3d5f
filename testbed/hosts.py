"""Hosts as network namespaces: several "machines" on one Linux box for multi-host tests and demos.

``Hosts(("robot", "ops", "view"))`` makes one network namespace per host
(``clk<pid>-robot`` ...) and one more, ``clk<pid>-lan``, holding a Linux bridge ``br0``.
Each host has ``lo`` and ``eth0`` (10.213.k.(i+1)/24, k from the pid); the other end of
its veth pair, ``veth<i>``, is a port of ``br0`` in the lan namespace. Every veth is
created inside the namespaces, so the root namespace never gets an interface, an address
or a route, and deleting the namespaces removes everything. A host cannot reach the root
namespace's network at all: there is no route out of the bridge.

Faults are made where a real network would make them, on the host's link:
``partition(a)`` takes ``veth<i>`` down (a loses carrier, like a pulled cable);
``partition(a, b)`` and ``set_loss`` are nftables rules in host a's namespace (table
``inet clarke_faults``), so they cover IP traffic only, not ARP. The kernel here has no
netem; ``numgen random`` gives independent per-packet loss but no delay.

Cleanup runs from ``close()``, the ``with`` block, ``atexit`` and a SIGTERM handler
(SIGINT arrives as KeyboardInterrupt and unwinds through the first three). A run killed
with SIGKILL leaves its namespaces behind; ``remove_stale()``, which every ``Hosts`` calls
first, deletes those whose pid is gone.

Measured here (2 cores, kernel 6.18, iproute2 6.1, nft 1.0.6; ``/tmp`` scripts, not tests):

- ``Hosts()`` with 3 hosts: 18-64 ms (median 27 ms, 10 runs); ``close()`` with no
  processes: 2.5-5.5 ms. That is until the names are gone from ``ip netns``; the kernel
  frees the namespaces and their veths asynchronously after it.
- Round trip ops -> robot, ``ping -c 20 -i 0.05`` inside ops: rtt min/avg/max about
  0.04/0.055/0.09 ms (3 runs). ``Hosts.ping`` reads 0.09-0.16 ms for the same: its
  timestamps include waking a Python process.
- Loss: ``set_loss("robot", 5)``, then 1000 echo requests ops -> robot
  (``ping -i 0.01 -c 1000 -q -W 1``). A request is dropped on robot's input with
  p = 0.05 and its reply on robot's output with p = 0.05, so a round trip fails with
  1 - 0.95**2 = 9.75% (sd 0.94% over 1000). ``ping`` reported 9.1-10.3% over 5 runs;
  ``Hosts.ping`` 8.2-10.6% for ops -> robot and 9.7-10.5% for robot -> ops (its
  requests then meet robot's output rule first: ``sendto`` fails with EPERM, as in ping).
"""

from __future__ import annotations

import atexit
import ipaddress
import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

from common.errors import ClarkeError

_NETNS_DIR = "/run/netns"
_TABLE = "clarke_faults"
_NAME = re.compile(r"[A-Za-z0-9_]{1,32}")
_live: set["Hosts"] = set()
_handlers_installed = False
_prev_sigterm = signal.SIG_DFL


def check_root(what: str = "clarke demo --hosts") -> None:
    """Raise ClarkeError naming ``what`` unless namespaces can be made (root and a working ``ip netns``)."""
    msg = f"{what} needs root (network namespaces); run it as root"
    if os.geteuid() != 0:
        raise ClarkeError(msg)
    try:
        subprocess.run(["ip", "netns", "list"], check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError) as e:
        raise ClarkeError(f"{msg} with iproute2 installed ({e})") from None


def _ip(*args: str, batch: str | None = None) -> None:
    argv = ["ip", *args] + (["-batch", "-"] if batch is not None else [])
    r = subprocess.run(argv, input=batch, capture_output=True, text=True)
    if r.returncode != 0:
        raise ClarkeError(f"{' '.join(argv)} failed: {r.stderr.strip()}")


def _netns_list() -> list[str]:
    try:
        return sorted(os.listdir(_NETNS_DIR))
    except FileNotFoundError:
        return []


def _kill_inside(netns: list[str]) -> None:
    """SIGKILL every process whose network namespace is one of ``netns``: a deleted namespace lives on while a process holds it."""
    inodes = set()
    for ns in netns:
        try:
            inodes.add(os.stat(os.path.join(_NETNS_DIR, ns)).st_ino)
        except OSError:
            pass
    if not inodes:
        return
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            if os.stat(f"/proc/{pid}/ns/net").st_ino in inodes and int(pid) != os.getpid():
                os.kill(int(pid), signal.SIGKILL)
        except OSError:
            pass


def _delete_netns(netns: list[str]) -> None:
    _kill_inside(netns)
    if netns:
        # -force: go on past a namespace already gone (a second close, a racing cleanup).
        subprocess.run(["ip", "-force", "-batch", "-"], input="".join(f"netns del {n}\n" for n in netns),
                       capture_output=True, text=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def remove_stale(prefix: str = "clk") -> list[str]:
    """Delete the namespaces ``<prefix><pid>-*`` whose pid is gone (left by a killed run); return their names.

    This process's own pid counts as gone unless one of its live ``Hosts`` uses the
    prefix: the namespaces then came from an earlier process that had the same pid.
    """
    pat = re.compile(rf"{re.escape(prefix)}(\d+)-")
    ours = {ns for h in _live for ns in h.namespaces}
    stale = []
    for ns in _netns_list():
        m = pat.match(ns)
        if m and ns not in ours:
            pid = int(m.group(1))
            if pid == os.getpid() or not _pid_alive(pid):
                stale.append(ns)
    _delete_netns(stale)
    return stale


def _close_all() -> None:
    for h in list(_live):
        h.close()


def _on_sigterm(signum, frame) -> None:
    _close_all()
    prev = _prev_sigterm
    if callable(prev):
        prev(signum, frame)
        return
    signal.signal(signum, prev if prev is not None else signal.SIG_DFL)
    os.kill(os.getpid(), signum)


def _install_handlers() -> None:
    global _handlers_installed, _prev_sigterm
    if _handlers_installed:
        return
    _handlers_installed = True
    atexit.register(_close_all)
    try:
        _prev_sigterm = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread: the with-block and atexit still clean up
        pass


# Runs inside a host namespace (``ip netns exec ... python -c``): no ping binary is needed.
_PING = r"""
import json, os, select, socket, struct, sys, time
dst, count, interval, wait = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
s = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_ICMP)
ident = os.getpid() & 0xFFFF
def packet(seq):
    body = struct.pack("!BBHHH", 8, 0, 0, ident, seq) + b"clarke-hosts-ping!"
    c = sum(struct.unpack("!%dH" % (len(body) // 2), body))
    while c >> 16:
        c = (c & 0xFFFF) + (c >> 16)
    return body[:2] + struct.pack("!H", ~c & 0xFFFF) + body[4:]
sent, rtt = {}, {}
seq, nxt = 0, time.monotonic()
while True:
    now = time.monotonic()
    if seq < count and now >= nxt:
        sent[seq] = now
        try:
            s.sendto(packet(seq), (dst, 0))
        except PermissionError:  # dropped by an nft output rule: lost, as for ping
            pass
        seq, nxt = seq + 1, nxt + interval
        continue
    end = sent[count - 1] + wait if seq == count else nxt
    if now >= end or len(rtt) == count:
        break
    if select.select([s], [], [], end - now)[0]:
        data, t = s.recv(2048), time.monotonic()
        typ, _, _, rid, rseq = struct.unpack_from("!BBHHH", data, (data[0] & 15) * 4)
        if typ == 0 and rid == ident and rseq in sent and t - sent[rseq] <= wait:
            rtt.setdefault(rseq, t - sent[rseq])
print(json.dumps(sorted(rtt.values())))
"""


@dataclass(frozen=True)
class PingResult:
    """Echo requests sent and round-trip times (s) of the replies that came back in time."""

    sent: int
    rtts: list[float]

    @property
    def received(self) -> int:
        """How many replies came back."""
        return len(self.rtts)

    @property
    def loss(self) -> float:
        """Round-trip loss fraction: the request or the reply was lost (or late)."""
        return 1.0 - self.received / self.sent


class Hosts:
    """Hosts as network namespaces on one bridge; a context manager, cleaned up by ``close()``.

    One ``Hosts`` per prefix and process at a time: the namespace names carry the pid so
    that parallel runs (other pids) do not collide and stale ones can be found.
    ``namespaces`` lists every namespace it made, the lan one first.
    """

    def __init__(self, names: tuple[str, ...] | list[str] = ("robot", "ops", "view"), prefix: str = "clk",
                 subnet: str | None = None):
        names = list(names)
        if len(set(names)) != len(names) or not all(_NAME.fullmatch(n) and n != "lan" for n in names):
            raise ClarkeError(f"host names must be unique, [A-Za-z0-9_]{{1,32}} and not 'lan', got {names}")
        if not re.fullmatch(r"[A-Za-z][A-Za-z_]{0,15}", prefix):
            # A trailing digit would read as part of the pid in remove_stale().
            raise ClarkeError(f"prefix must be letters or '_' (1-16), got {prefix!r}")
        try:
            net = ipaddress.ip_network(subnet or f"10.213.{os.getpid() % 256}.0/24")
        except ValueError as e:
            raise ClarkeError(f"subnet: {e}") from None
        if net.num_addresses < len(names) + 2:
            raise ClarkeError(f"subnet {net} is too small for {len(names)} hosts")
        check_root()
        base = f"{prefix}{os.getpid()}-"
        if any(ns.startswith(base) for h in _live for ns in h.namespaces):
            raise ClarkeError(f"a Hosts with prefix {prefix!r} is already open in this process; close it or use another prefix")
        remove_stale(prefix)
        self.names = names
        self._ns = {n: base + n for n in names}
        self._lan = base + "lan"
        self.namespaces = [self._lan, *self._ns.values()]
        self._addr = {n: str(net.network_address + i + 1) for i, n in enumerate(names)}
        self._prefixlen = net.prefixlen
        self._port = {n: f"veth{i}" for i, n in enumerate(names)}
        self._loss: dict[str, float] = {}
        self._blocked: dict[str, set[str]] = {n: set() for n in names}
        self._procs: list[subprocess.Popen] = []
        _live.add(self)
        _install_handlers()
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    def _build(self) -> None:
        _ip(batch="".join(f"netns add {ns}\n" for ns in self.namespaces))
        lan = ["link set lo up", "link add br0 type bridge forward_delay 0 mcast_snooping 0", "link set br0 up"]
        for n in self.names:
            lan += [f"link add {self._port[n]} type veth peer name eth0 netns {self._ns[n]}",
                    f"link set {self._port[n]} master br0 up"]
        _ip("-n", self._lan, batch="\n".join(lan) + "\n")
        for n in self.names:
            _ip("-n", self._ns[n], batch=f"link set lo up\naddr add {self._addr[n]}/{self._prefixlen} dev eth0\n"
                                         "link set eth0 up\n")

    def __enter__(self) -> Hosts:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _check(self, name: str) -> str:
        if name not in self._ns:
            raise ClarkeError(f"unknown host {name!r}; hosts are {self.names}")
        return name

    def address(self, name: str) -> str:
        """The host's IPv4 address on the lan, e.g. ``10.213.7.1``."""
        return self._addr[self._check(name)]

    def netns(self, name: str) -> str:
        """The host's namespace name (for ``ip netns exec`` or ``ip -n``)."""
        return self._ns[self._check(name)]

    def cmd(self, name: str, argv: list[str]) -> list[str]:
        """``argv`` wrapped to run inside the host (``ip netns exec`` execs it: same pid, signals reach it)."""
        return ["ip", "netns", "exec", self.netns(name), *argv]

    def popen(self, name: str, argv: list[str], **kw) -> subprocess.Popen:
        """Start a process inside the host; ``close()`` stops it."""
        proc = subprocess.Popen(self.cmd(name, argv), **kw)
        self._procs.append(proc)
        return proc

    def run(self, name: str, argv: list[str], **kw) -> subprocess.CompletedProcess:
        """``subprocess.run`` inside the host."""
        return subprocess.run(self.cmd(name, argv), **kw)

    def ping(self, src: str, dst: str, count: int = 5, interval: float = 0.05, timeout: float = 1.0) -> PingResult:
        """ICMP echo from host ``src`` to host ``dst``, like ``ping -c count -i interval -W timeout``.

        Runs a Python raw socket in ``src``'s namespace: no ping binary (the machine image has none).
        A reply later than ``timeout`` after its request counts as lost.
        """
        if not 0 < count <= 65536:
            raise ClarkeError(f"ping count must be in 1..65536, got {count}")
        r = self.run(src, [sys.executable, "-c", _PING, self.address(dst), str(count), str(interval), str(timeout)],
                     capture_output=True, text=True)
        if r.returncode != 0:
            raise ClarkeError(f"ping {src} -> {dst} failed: {r.stderr.strip()[-500:]}")
        return PingResult(count, json.loads(r.stdout))

    def partition(self, a: str, b: str | None = None) -> None:
        """Cut host ``a`` off everyone (its bridge port down), or only ``a`` from ``b`` (nft in a's namespace, both directions)."""
        if b is None:
            _ip("-n", self._lan, "link", "set", self._port[self._check(a)], "down")
        else:
            self._check(b)
            self._blocked[self._check(a)].add(b)
            self._apply_nft(a)

    def heal(self, a: str, b: str | None = None) -> None:
        """Undo ``partition(a)`` or ``partition(a, b)`` (``heal(b, a)`` also undoes the latter)."""
        if b is None:
            _ip("-n", self._lan, "link", "set", self._port[self._check(a)], "up")
            return
        for x, y in ((self._check(a), self._check(b)), (b, a)):
            if y in self._blocked[x]:
                self._blocked[x].discard(y)
                self._apply_nft(x)

    def set_loss(self, name: str, percent: float) -> None:
        """Drop each packet of host ``name``'s eth0 with probability ``percent``/100, in and out (0 removes it)."""
        if not 0 <= percent <= 100:
            raise ClarkeError(f"loss percent must be in [0, 100], got {percent}")
        self._loss[self._check(name)] = percent
        self._apply_nft(name)

    def _apply_nft(self, name: str) -> None:
        """Replace the host's fault table in one nft transaction (or delete it when no fault is left)."""
        n = round(self._loss.get(name, 0.0) * 100)
        rules_in = [f"ip saddr {self._addr[b]} drop" for b in sorted(self._blocked[name])]
        rules_out = [f"ip daddr {self._addr[b]} drop" for b in sorted(self._blocked[name])]
        if n:
            rules_in.append(f'meta iifname "eth0" numgen random mod 10000 < {n} drop')
            rules_out.append(f'meta oifname "eth0" numgen random mod 10000 < {n} drop')
        script = f"add table inet {_TABLE}\ndelete table inet {_TABLE}\n"
        if rules_in:
            chain = "chain {} {{ type filter hook {} priority 0; policy accept;\n{}\n}}\n"
            script += (f"table inet {_TABLE} {{\n" + chain.format("input", "input", "\n".join(rules_in))
                       + chain.format("output", "output", "\n".join(rules_out)) + "}\n")
        r = self.run(name, ["nft", "-f", "-"], input=script, capture_output=True, text=True)
        if r.returncode != 0:
            raise ClarkeError(f"nft in {self._ns[name]} failed: {r.stderr.strip()}")

    def close(self, timeout: float = 5.0) -> None:
        """Stop the processes from ``popen`` (SIGTERM, SIGKILL after ``timeout`` s), kill whatever else runs in
        the namespaces, delete them (with their veths, bridge and nft tables). Idempotent.

        Each step removes what it finished only afterwards, so a close interrupted by
        SIGTERM is completed by the handler's own close.
        """
        for p in self._procs:
            if p.poll() is None:
                p.terminate()
        end = time.monotonic() + timeout
        for p in list(self._procs):
            try:
                p.wait(timeout=max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            self._procs.remove(p)
        _delete_netns(self.namespaces)
        _live.discard(self)
