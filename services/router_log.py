"""Counting what a router refuses and denies, from Zenoh's own log, without a log line per attempt.

What eclipse-zenoh 1.10.2 (Python) exposes, measured: no counter of refused links or of access
control denials in its API or admin space (``@/<zid>/**?_stats=true`` answers without stats:
the wheel is built without Zenoh's ``stats`` feature). Its Rust log has both:

- a refused link: one line per attempt, at DEBUG on the target
  ``zenoh_transport::unicast::establishment::accept`` (``Invalid password``, ``Invalid user``,
  ``Expected extension`` for no credentials; the user is not named) and at WARN on
  ``zenoh_link_tls::unicast`` (``invalid peer certificate: ...``, ``peer sent no certificates``);
  an accepted link is one DEBUG line there too (``New transport link accepted``);
- a link closed unread because ``accept_pending`` (100 by default) links are already in their
  handshake: one TRACE line on ``zenoh_transport::unicast::manager`` (``Closing link for
  preventing potential DoS``), and no line on the accept target. Measured: of 500 garbage
  connections opened back to back, 7 on an idle machine and 3 under CI load went this way. That
  target logs a few lines per link at TRACE (accepting, opened, closed), none per message;
- a denied message: one TRACE line on ``zenoh::net::routing::interceptor::access_control``, naming
  the user (``... Username(viewer) ... is unauthorized to Put (ingress) on <key>``). But that
  target logs every message at TRACE, allowed ones too (2,020 lines for 1,000 allowed and 1,000
  denied puts), so it is on only when asked for (``RUST_LOG``), never by default.

The router therefore sets Zenoh's log filter to :data:`DEFAULT_FILTER` (unless ``RUST_LOG`` is
set), points file descriptor 1, where Zenoh's logger writes, at a pipe, and counts each line
it recognises (:func:`classify`) instead of passing it on; every other line goes on to where
fd 1 pointed before, unchanged. Refused links are counted by reason, denials per user and
message kind. The counts go into the router's stats (``detail["refused"]``,
``detail["denied"]``; ``clarke status --json``).
"""

from __future__ import annotations

import fcntl
import os
import re
import threading
from collections import Counter

#: Zenoh's log filter for a router: errors, plus the lines of refused and accepted links.
DEFAULT_FILTER = ("error,zenoh_transport::unicast::establishment::accept=debug,zenoh_link_tls::unicast=warn,"
                  "zenoh_transport::unicast::manager=trace")
#: The target raised to TRACE for its one line of a link closed at the pending limit; its other
#: lines are dropped, neither counted nor passed on.
MANAGER_TARGET = "zenoh_transport::unicast::manager"
#: Where a router's denials are logged (TRACE; add ``<this>=trace`` to RUST_LOG to count them).
ACL_TARGET = "zenoh::net::routing::interceptor::access_control"

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_REFUSED = (("Invalid password", "invalid_password"), ("Invalid user", "unknown_user"),
            ("Recv InitSyn. Expected extension", "no_credentials"))
_TLS = (("extended key usage", "tls_wrong_key_usage"), ("UnknownIssuer", "tls_unknown_ca"),
        ("no certificates", "tls_no_certificate"), ("BadSignature", "tls_bad_signature"),
        ("Expired", "tls_expired"))
_DECISION = re.compile(r"(?:Using cached result: )?(?P<zid>[0-9a-f]+)(?: on (?P<subject>\S+))? "
                       r"is (?P<verdict>un)?authorized to (?P<kind>.+?) \((?P<flow>ingress|egress)\) on (?P<key>\S+)")
_CACHING = re.compile(r"ACL \((?P<flow>ingress|egress)\): caching permissions for `(?P<key>[^`]*)`")
_THREAD = re.compile(r"ThreadId\((\d+)\)")
_USER = re.compile(r"Username\(([^)]*)\)")


class LogState:
    """What :func:`classify` remembers between lines: session ids' users, and per thread the key whose
    permissions Zenoh is caching (it then evaluates, and logs, every message kind once for that key,
    although no such message was sent: those lines are not denials)."""

    def __init__(self):
        self.users: dict[str, str] = {}
        self.caching: dict[str, tuple[str, str]] = {}


def classify(line: str, state: LogState) -> tuple[str, str] | None:
    """What a line of Zenoh's log counts as: ``("refused", reason)``, ``("accepted", "")``,
    ``("denied", "<user>:<kind>")``, ``("allowed", "")``, ``("cache", "")``, ``("dropped", "")`` (a
    line of :data:`MANAGER_TARGET` that is not a refusal) or None (not ours: pass it on)."""
    line = _ANSI.sub("", line)
    if MANAGER_TARGET in line:
        if "preventing potential DoS" in line:
            return "refused", "accept_pending_full"
        return "dropped", ""
    if "zenoh_transport::unicast::establishment::accept" in line:
        if "New transport link accepted" in line:
            return "accepted", ""
        for text, reason in _REFUSED:
            if text in line:
                return "refused", reason
        # Any other line of that target, which DEFAULT_FILTER raised to DEBUG, is a link that failed
        # before it was established ("Read error on TCP link": a port scan, garbage bytes): counted,
        # never passed on (500 such connections were 181 KB of log; issue 26.4).
        return "refused", "link_error"
    if "zenoh_link_tls::unicast" in line and ("peer certificate" in line or "certificates" in line):
        for text, reason in _TLS:
            if text in line:
                return "refused", reason
        return "refused", "tls_other"
    if ACL_TARGET not in line:
        return None
    found = _THREAD.search(line)
    thread = found.group(1) if found else "?"
    caching = _CACHING.search(line)
    if caching:
        state.caching[thread] = (caching["flow"], caching["key"])
        return "cache", ""
    m = _DECISION.search(line)
    if not m:
        return None
    if state.caching.get(thread) == (m["flow"], m["key"]):
        return "cache", ""
    state.caching.pop(thread, None)
    user = None
    if m["subject"]:
        found = _USER.search(m["subject"])
        user = state.users[m["zid"]] = found.group(1) if found else "no-user"
    if not m["verdict"]:
        return "allowed", ""     # the price of counting denials: every allowed message logs too
    user = user or state.users.get(m["zid"], "unknown")
    return "denied", f"{user}:{m['kind'].lower().replace('/', '_').replace(' ', '_')}"


class ZenohLogCounter:
    """Counts Zenoh's refusal and denial lines read from a pipe on fd 1; passes every other line on.

    ``start()`` before the first Zenoh session, ``close()`` after the last (it points fd 1 back).
    The reader never raises: a line it cannot handle is passed on as it came.
    """

    def __init__(self):
        self.refused: Counter = Counter()
        self.denied: dict[str, Counter] = {}
        self.accepted = 0
        self._state = LogState()
        self._lock = threading.Lock()
        self._saved: int | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> "ZenohLogCounter":
        """Point fd 1 at a pipe read by a daemon thread; the old fd 1 receives what is not counted.

        Both ends of the pipe are moved above fd 2 first: with fd 1 closed at start (``clarke run
        router >&-``) ``os.pipe`` would hand out fd 1 itself, and the ``dup2`` below would close
        the read end under the reader. A closed fd 1 has nothing to pass lines on to: they are
        counted, or dropped.
        """
        read, write = (self._above_stdio(fd) for fd in os.pipe())
        try:
            self._saved = os.dup(1)
        except OSError:         # fd 1 closed
            self._saved = None
        os.dup2(write, 1)
        os.close(write)
        self._thread = threading.Thread(target=self._read, args=(read,), name="zenoh-log", daemon=True)
        self._thread.start()
        return self

    @staticmethod
    def _above_stdio(fd: int) -> int:
        """``fd`` moved to the lowest free descriptor above 2 (close-on-exec), the original closed."""
        if fd > 2:
            return fd
        moved = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 3)
        os.close(fd)
        return moved

    def _read(self, fd: int) -> None:
        try:
            with open(fd, "rb", buffering=0) as pipe:
                pending = b""
                while chunk := pipe.read(65536):
                    pending += chunk
                    *lines, pending = pending.split(b"\n")
                    for raw in lines:
                        self.feed(raw + b"\n")
                if pending:
                    self.feed(pending)
        except OSError:     # the pipe went away under the reader: nothing more to count
            pass

    def feed(self, raw: bytes) -> None:
        """Count one line, or pass it on to the saved fd 1."""
        try:
            found = classify(raw.decode("utf-8", "replace"), self._state)
        except Exception:  # noqa: BLE001 - a line that breaks the parser is passed on, never lost
            found = None
        if found is None:
            if self._saved is not None:
                try:
                    os.write(self._saved, raw)
                except OSError:
                    pass
            return
        what, detail = found
        with self._lock:
            if what == "refused":
                self.refused[detail] += 1
            elif what == "accepted":
                self.accepted += 1
            elif what == "denied":
                user, _, kind = detail.partition(":")
                self.denied.setdefault(user, Counter())[kind] += 1

    def snapshot(self) -> dict:
        """``{"accepted": n, "refused": {reason: n}, "denied": {user: {kind: n}}}`` so far."""
        with self._lock:
            return {"accepted": self.accepted, "refused": dict(self.refused),
                    "denied": {u: dict(c) for u, c in self.denied.items()}}

    def close(self) -> None:
        """Point fd 1 back where it was (closed again if it was closed); the reader ends with the pipe's last writer."""
        if self._thread is None:
            return
        if self._saved is not None:
            os.dup2(self._saved, 1)
        else:
            os.close(1)
        self._thread.join(timeout=1.0)
        self._thread = None
        saved, self._saved = self._saved, None
        if saved is not None:
            os.close(saved)
