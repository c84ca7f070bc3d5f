"""``clarke status``: which services are alive, per segment, with their latest stats."""

from __future__ import annotations

import threading
import time

import msgpack
import zenoh

from common import keys
from common.config import Settings
from common.errors import ValidationError
from common.robot import RobotConfig

from .session import instance_prefix, open_session


def collect_status(robot: RobotConfig, settings: Settings, wait_s: float | None = None) -> dict:
    """Liveliness tokens plus one round of stats messages (``wait_s``, default 1.5 stats periods)."""
    wait_s = 1.5 * settings.stats_period_s if wait_s is None else wait_s
    stats: dict[str, dict] = {}
    lock = threading.Lock()

    def on_stats(sample):
        """Keep the last stats message of each instance."""
        try:
            msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            if isinstance(msg, dict):
                with lock:
                    stats[f"{msg.get('service')}/{msg.get('instance')}"] = msg
        except Exception:  # a foreign or broken stats message is not ours to report
            pass

    tokens: dict[str, bool] = {}

    def on_token(sample):
        """Note a liveliness token appearing or going."""
        with lock:
            tokens[str(sample.key_expr)] = sample.kind == zenoh.SampleKind.PUT

    with open_session(settings, "viewer", robot.name) as session:
        # A liveliness subscriber with history sees the tokens already declared and those that
        # arrive while we wait (a plain get right after opening can miss routes still forming).
        live_sub = session.liveliness().declare_subscriber(keys.liveliness_pattern(robot.name), on_token,
                                                           history=True)
        sub = session.declare_subscriber(keys.stats_pattern(robot.name), on_stats)
        try:
            time.sleep(wait_s)
        finally:
            sub.undeclare()
            live_sub.undeclare()
    alive = []
    for key, present in tokens.items():
        parsed = _liveliness(key) if present else None
        if parsed is not None:
            _robot, service, segments, instance = parsed
            alive.append({"service": service, "segments": segments, "instance": instance})
    services = []
    for a in sorted(alive, key=lambda x: (x["service"], x["instance"])):
        st = stats.get(f"{a['service']}/{a['instance']}", {})
        services.append({**a, "status": st.get("status", "no stats yet"), "stats": st})
    by_segment: dict[str, list[str]] = {}
    for entry in services:
        segs = entry["stats"].get("segments")
        if segs is None:
            segs = keys.expand_segments(entry["segments"])
        for s in segs:
            by_segment.setdefault(str(s), []).append(entry["service"])
    return {"robot": robot.name, "services": services, "by_segment": by_segment, "stamp": time.time_ns()}


def _liveliness(key: str) -> tuple[str, str, str, str] | None:
    """``(robot, service, segments, instance)`` of a liveliness key, None for any other key."""
    try:
        return keys.parse_liveliness_key(key)
    except ValidationError:
        return None


def _rate(st: dict, table: str) -> str:
    """Average message rates since the instance started."""
    period = st.get("uptime_s") or 0
    counts = st.get(table, {})
    if not counts or not period:
        return "-"
    return " ".join(f"{k}:{v / period:.0f}/s" for k, v in sorted(counts.items()))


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
    """The report of :func:`collect_status` as the table ``clarke status`` prints."""
    lines = [f"robot {report['robot']}: {len(report['services'])} live service instance(s)"]
    if not report["services"]:
        lines.append("  none (no liveliness tokens answered)")
    for e in report["services"]:
        st = e["stats"]
        lat = st.get("latency_us", {})
        lat_s = " ".join(f"{k}:p50={v['p50']:.0f}us,p99={v['p99']:.0f}us" for k, v in sorted(lat.items())) or "-"
        rej = st.get("rejected") or {}
        lines.append(f"  {e['service']:<11} segments {e['segments']:<8} {e['instance']:<24} status {e['status']}")
        lines.append(f"      avg in {_rate(st, 'received')}  out {_rate(st, 'published')}  latency {lat_s}"
                     f"  rejected {rej or 0}")
        lines += _drive_lines(st.get("detail", {}).get("canopen"))
    if report["by_segment"]:
        lines.append("per segment: " + "; ".join(
            f"{s}: {', '.join(sorted(v))}" for s, v in sorted(report["by_segment"].items(), key=lambda x: int(x[0]))))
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
