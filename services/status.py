"""``clarke status``: which services are alive, per segment, with their latest stats.

Who a stats message is from comes from its key, never from its payload
(:func:`common.stats_identity.stats_identity`): a message whose payload names another service,
instance or robot than its key, or other segments than the instance's liveliness token, is
left out and counted in the report's ``rejected_stats`` (by reason) and ``rejected_stats_from``
(by the sender its key names).
"""

from __future__ import annotations

import threading
import time

import zenoh

from common import keys
from common.config import Settings
from common.errors import ClarkeError, SchemaError, ValidationError
from common.robot import RobotConfig
from common.stats_identity import StatsIdentityError, decode_stats, stats_identity

from .session import instance_prefix, open_session


#: How long ``clarke status`` waits at least for a router or peer to answer before it says it cannot reach one [s].
CONNECT_WAIT_S = 1.0
#: At most this many senders are named in ``rejected_stats_from``; the rest are counted as ``other``.
MAX_REJECTED_SOURCES = 32


class Unreachable(ClarkeError):
    """No router or peer answered at the session's connect endpoints."""


def _connected(session) -> bool:
    """Whether the session has a router or a peer."""
    info = session.info
    return bool(list(info.routers_zid()) or list(info.peers_zid()))


class RejectedStats:
    """Stats messages left out of a report: counts by reason and by sender (not thread-safe)."""

    def __init__(self):
        self.by_reason: dict[str, int] = {}
        self.by_source: dict[str, int] = {}

    def count(self, key: str, exc: Exception) -> None:
        """Count one rejected message that arrived on ``key``.

        The sender is named by the key (``<service>/<instance>``), the only part the access
        control vouches for; a key that is not a stats key is named whole.
        """
        what = exc.what if isinstance(exc, StatsIdentityError) else "undecodable"
        self.by_reason[what] = self.by_reason.get(what, 0) + 1
        try:
            _robot, service, instance = keys.parse_stats_key(key)
            source = f"{service}/{instance}"
        except ValidationError:
            source = key[:200]
        if source not in self.by_source and len(self.by_source) >= MAX_REJECTED_SOURCES:
            source = "other"
        self.by_source[source] = self.by_source.get(source, 0) + 1


def unreachable_message(settings: Settings, waited_s: float) -> str:
    """``cannot reach <endpoints> ...``: what status says when nothing answered."""
    where = ", ".join(settings.zenoh_connect) or "no endpoint (zenoh_connect is empty)"
    return (f"cannot reach {where} (zenoh_connect, {settings.zenoh_mode} mode): no router or peer answered within "
            f"{waited_s:.1f} s; is `clarke run router` running there?")


def collect_status(robot: RobotConfig, settings: Settings, wait_s: float | None = None, session=None) -> dict:
    """Liveliness tokens plus one round of stats messages (``wait_s`` [s], default 1.5 stats periods).

    Only the services of ``settings.segments`` are reported (with those that serve no segment
    of their own, the router and the recorder); ``by_segment`` lists only those segments.
    ``session``: an open Zenoh session to look on (``clarke.Robot.status``, which ``clarke status``
    uses); None opens one as the viewer for this look and closes it again.

    Raises
    ------
    Unreachable
        No router or peer answered at ``settings.zenoh_connect`` (waited at least
        :data:`CONNECT_WAIT_S`).
    """
    wait_s = 1.5 * settings.stats_period_s if wait_s is None else wait_s
    stats: dict[str, dict] = {}
    rejected = RejectedStats()
    lock = threading.Lock()
    tokens: dict[str, bool] = {}

    def on_stats(sample):
        """Keep the last stats message of each instance, named by its key; count the others."""
        key = str(sample.key_expr)
        try:
            ident, msg = decode_stats(key, sample.payload.to_bytes(), robot.name)
        except SchemaError as exc:   # the payload disagrees with its key, or is no stats message
            with lock:
                rejected.count(key, exc)
            return
        with lock:
            stats[ident.name] = msg

    def on_token(sample):
        """Note a liveliness token appearing or going."""
        with lock:
            tokens[str(sample.key_expr)] = sample.kind == zenoh.SampleKind.PUT

    own = session is None
    if own:
        session = open_session(settings, "viewer", robot.name)
    try:
        # A liveliness subscriber with history sees the tokens already declared and those that
        # arrive while we wait (a plain get right after opening can miss routes still forming).
        live_sub = session.liveliness().declare_subscriber(keys.liveliness_pattern(robot.name), on_token,
                                                           history=True)
        sub = session.declare_subscriber(keys.stats_pattern(robot.name), on_stats)
        t0 = time.monotonic()
        try:
            time.sleep(wait_s)
            while not _connected(session) and time.monotonic() - t0 < CONNECT_WAIT_S:
                time.sleep(0.05)
            connected = _connected(session)
        finally:
            sub.undeclare()
            live_sub.undeclare()
    finally:
        if own:
            session.close()
    if not connected and not any(tokens.values()):
        raise Unreachable(unreachable_message(settings, time.monotonic() - t0))
    return build_report(robot, settings, tokens, stats, rejected)


def build_report(robot: RobotConfig, settings: Settings, tokens: dict[str, bool], stats: dict[str, dict],
                 rejected: RejectedStats | None = None) -> dict:
    """The report of :func:`collect_status` from what it gathered: the liveliness keys (present or
    gone) and the last stats message per ``service/instance`` of its key; only ``settings.segments``.

    A stats message whose ``segments`` are not those of its instance's liveliness token is left
    out and counted in ``rejected`` (``segments_mismatch``, once per instance).
    """
    rejected = RejectedStats() if rejected is None else rejected
    selected = set(settings.segment_indices(len(robot.segments)))
    alive = []
    for key, present in tokens.items():
        parsed = _liveliness(key) if present else None
        if parsed is not None:
            _robot, service, segments, instance = parsed
            alive.append({"service": service, "segments": segments, "instance": instance})
    services = []
    by_segment: dict[str, list[str]] = {}
    for a in sorted(alive, key=lambda x: (x["service"], x["instance"])):
        try:
            token_segs = keys.expand_segments(a["segments"])
        except ValueError:
            token_segs = []
        st = stats.get(f"{a['service']}/{a['instance']}", {})
        if st:
            key = keys.stats_key(robot.name, a["service"], a["instance"])
            try:
                stats_identity(key, {"service": a["service"], "instance": a["instance"], **st}, robot.name,
                               token_segs)
            except StatsIdentityError as exc:
                rejected.count(key, exc)
                st = {}
        segs = st.get("segments")
        if segs is None:
            segs = token_segs
        if segs and not selected & set(segs):
            continue    # serves only segments not asked for
        services.append({**a, "status": st.get("status", "no stats yet"), "stats": st})
        for s in segs:
            if s in selected:
                by_segment.setdefault(str(s), []).append(a["service"])
    return {"robot": robot.name, "connect": list(settings.zenoh_connect), "segments": sorted(selected),
            "all_segments": len(selected) == len(robot.segments), "services": services, "by_segment": by_segment,
            "rejected_stats": dict(sorted(rejected.by_reason.items())),
            "rejected_stats_from": dict(sorted(rejected.by_source.items())), "stamp": time.time_ns()}


class LiveWatch:
    """The services of a robot that are live, as ``clarke status`` sees them (liveliness tokens),
    kept current for as long as the watch is open.

    One session for the whole watch: tokens declared before it opened arrive as history, later
    ones as they are declared, and a token stays until it is undeclared. (A fresh session per
    look, each looking for a fixed half second, never adds up: inside a slow VM the tokens of
    busy services took longer than that to reach a new session, so ``clarke demo`` kept
    "waiting" for services that ``clarke status``, looking for 1.5 stats periods, listed.)
    """

    def __init__(self, robot: RobotConfig, settings: Settings):
        self.robot, self.settings = robot, settings
        self._tokens: dict[str, bool] = {}
        self._lock = threading.Lock()
        self._session = self._sub = None

    def __enter__(self) -> "LiveWatch":
        self._session = open_session(self.settings, "viewer", self.robot.name)
        try:
            self._sub = self._session.liveliness().declare_subscriber(
                keys.liveliness_pattern(self.robot.name), self._on_token, history=True)
        except BaseException:
            self._session.close()
            raise
        return self

    def _on_token(self, sample) -> None:
        with self._lock:
            self._tokens[str(sample.key_expr)] = sample.kind == zenoh.SampleKind.PUT

    def live(self) -> set[str]:
        """The names of the services with a liveliness token now."""
        with self._lock:
            keys_now = [k for k, present in self._tokens.items() if present]
        return {parsed[1] for parsed in map(_liveliness, keys_now) if parsed is not None}

    def __exit__(self, *exc) -> None:
        try:
            if self._sub is not None:
                self._sub.undeclare()
        finally:
            self._session.close()


def _liveliness(key: str) -> tuple[str, str, str, str] | None:
    """``(robot, service, segments, instance)`` of a liveliness key, None for any other key."""
    try:
        return keys.parse_liveliness_key(key)
    except ValidationError:
        return None


def _rate(st: dict, table: str) -> str:
    """Average message rates since the instance started: ``command 100/s, goal 0.2/s``."""
    period = st.get("uptime_s") or 0
    counts = st.get(table, {})
    if not counts or not period:
        return "-"
    return ", ".join(f"{k} {_per_s(v / period)}" for k, v in sorted(counts.items()))


def _per_s(rate: float) -> str:
    return f"{rate:.0f}/s" if rate >= 10 or rate == 0 else f"{rate:.2g}/s"


def _counts(table: dict | None) -> str:
    """A table of counters as ``stale 3, future 1`` (``none`` when empty)."""
    items = [(k, v) for k, v in sorted((table or {}).items()) if v]
    return ", ".join(f"{k} {v}" for k, v in items) if items else "none"


def _latencies(lat: dict) -> str:
    """``command_to_frame p50 120 us, p99 450 us; ...`` (``-`` when there are none)."""
    return "; ".join(f"{k} p50 {v['p50']:.0f} us, p99 {v['p99']:.0f} us" for k, v in sorted(lat.items())) or "-"


def _drive_lines(canopen: dict | None) -> list[str]:
    """The CANopen bridge's drives: states other than operation enabled, faults, the latest EMCY."""
    if not canopen:
        return []
    drives = canopen.get("drives", {})
    off = {name: state for name, state in drives.items() if state != "operation enabled"}
    lines = [f"      drives {len(drives) - len(off)}/{len(drives)} operation enabled"
             + (f"; others: {', '.join(f'{n} {s}' for n, s in sorted(off.items()))}" if off else "")]
    if canopen.get("faults"):
        lines.append("      faults " + ", ".join(f"{n} ({r})" for n, r in sorted(canopen["faults"].items()))
                     + ": clarke reset-faults clears them")
    for e in canopen.get("emcy", [])[-3:]:
        lines.append(f"      EMCY {e['drive']} (node {e['node']}): {e['name']} code {e['code']} register {e['register']}")
    return lines


def format_status(report: dict) -> str:
    """The report of :func:`collect_status` as the text ``clarke status`` prints (``--json``: the report itself)."""
    count = len(report["services"])
    where = f" at {', '.join(report['connect'])}" if report.get("connect") else ""
    which = "" if report.get("all_segments", True) else \
        f" for segment(s) {keys.compact_segments(report.get('segments', [])).replace('_', ',')}"
    lines = [f"robot {report['robot']}{where}: {count} live service instance{'' if count == 1 else 's'}{which}"]
    if not report["services"]:
        lines.append("  none: no liveliness token answered (no service of this robot runs, "
                     "or they use another robot name or router)")
    for e in report["services"]:
        st = e["stats"]
        segs = "none (robot-wide)" if e["segments"] == "none" else e["segments"].replace("_", ",")
        lines.append(f"  {e['service']:<12} segments {segs:<10} status {e['status']}   (instance {e['instance']})")
        if st:
            lines.append(f"      in: {_rate(st, 'received')}   out: {_rate(st, 'published')}")
            lines.append(f"      latency: {_latencies(st.get('latency_us', {}))}")
            lines.append(f"      rejected: {_counts(st.get('rejected'))}   dropped: {_counts(st.get('dropped'))}")
        lines += _drive_lines(st.get("detail", {}).get("canopen"))
    if report.get("rejected_stats"):
        n = sum(report["rejected_stats"].values())
        lines.append(f"stats rejected (the sender is the key's, not the payload's): {n} message{'' if n == 1 else 's'}"
                     f" ({_counts(report['rejected_stats'])}) from {_counts(report.get('rejected_stats_from'))}")
    if report["by_segment"]:
        lines.append("per segment:")
        lines += [f"  {s}: {', '.join(sorted(v))}" for s, v in sorted(report["by_segment"].items(), key=lambda x: int(x[0]))]
    return "\n".join(lines)


def healthy(robot: RobotConfig, settings: Settings, service: str, pid: int = 1, wait_s: float = 1.0) -> bool:
    """Whether a liveliness token of ``service`` run by process ``pid`` on this host is alive.

    For container health checks: the service is PID 1 of its container, and instance ids
    start with ``<hostname>-<pid>-`` (see :func:`services.session.instance_prefix`).
    """
    prefix = instance_prefix(pid)
    found = threading.Event()

    def on_token(sample):
        """Note a liveliness token appearing or going."""
        parsed = _liveliness(str(sample.key_expr)) if sample.kind == zenoh.SampleKind.PUT else None
        if parsed is not None and parsed[1] == service and parsed[3].startswith(prefix):
            found.set()

    with open_session(settings, "viewer", robot.name) as session:
        sub = session.liveliness().declare_subscriber(keys.liveliness_pattern(robot.name), on_token, history=True)
        try:
            found.wait(wait_s)
        finally:
            sub.undeclare()
    return found.is_set()
