"""The Python client of a running clarke system: goals, waiting, state, subscriptions, status.

:func:`connect` opens a :class:`Robot`, one Zenoh session on the settings of the services
(:class:`common.config.Settings`: endpoint, mode, security profile and credentials), opened by
:func:`services.session.open_session` like every tool's: multicast scouting off, explicit
endpoints. Goals go to the planner's ``goto`` queryable, the same request ``clarke goto`` sends:
the planner admits or refuses them, the client never publishes a goal itself.
``clarke goto`` and ``clarke status`` are this class with command-line arguments.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping

from common import keys, schema
from common.config import Settings, load_service_config
from common.errors import ClarkeError, SchemaError, ValidationError
from common.robot import RobotConfig
from common.stats_identity import decode_stats
from services.goto import request_goals
from services.session import open_session
from services.status import collect_status

from .goals import check_segment, client_goals
from .state import MeasuredCache, Sample, SegmentState

log = logging.getLogger("clarke.client")

#: What :meth:`Robot.subscribe` can follow: the per-segment kinds and the services' stats.
SUBSCRIBE_KINDS = (*keys.KINDS, "stats")
#: The settle check: at most this far from the goal [m] (0.1 mm) ...
SETTLE_TOLERANCE_M = 1e-4
#: ... as the mean of this many measured messages stamped after the motion's end.
SETTLE_SAMPLES = 10
#: :meth:`Robot.wait_settled` waits this long beyond the motion's end by default [s].
SETTLE_MARGIN_S = 10.0


class GotoRefused(ClarkeError):
    """The planner refused a goal (or none answered); ``reply`` is its answer."""

    def __init__(self, reply: dict):
        super().__init__(f"goto refused: {reply.get('error', reply)}")
        self.reply = reply


class SettleTimeout(ClarkeError):
    """:meth:`Robot.wait_settled` ran out of time; the message names each segment not at its goal."""


class Subscription:
    """A callback on one kind of message (:meth:`Robot.subscribe`); ``close()`` ends it.

    ``received`` counts the messages handed to the callback, ``rejected`` those that failed
    validation (never handed on), ``errors`` the callback's exceptions (logged once, then counted).
    """

    def __init__(self, subscriber, owner: "Robot"):
        self._subscriber, self._owner = subscriber, owner
        self.received = self.rejected = self.errors = 0

    def close(self) -> None:
        """Stop the callback (idempotent)."""
        if self._subscriber is not None:
            sub, self._subscriber = self._subscriber, None
            self._owner._subscriptions.discard(self)
            sub.undeclare()


class Robot:
    """A running robot as seen from a script: one Zenoh session, opened on first use.

    Parameters
    ----------
    robot : RobotConfig
        The robot's design (segments, joints) and name in the keys.
    settings : Settings
        Endpoint, mode, security profile and credentials (as the services read them).
    role : str
        The security role this tool's session stands for in messages (``operator`` sends
        goals; under the security profile the credentials file decides the rights).
    watch : bool
        Follow every segment's ``measured`` from the start (needed by :meth:`state` and
        :meth:`wait_settled`; ``clarke goto`` and ``clarke status`` do without).

    Use :func:`connect` rather than this constructor; use it as a context manager, or call
    :meth:`close`.
    """

    def __init__(self, robot: RobotConfig, settings: Settings, role: str = "operator", watch: bool = True):
        self.robot, self.settings, self.role, self.watch = robot, settings, role, watch
        self._session = None
        self._measured_sub = None
        self._lock = threading.Lock()
        self._cache = MeasuredCache(robot)
        self._subscriptions: set[Subscription] = set()
        self._motion: tuple[dict[int, list[float]], int] | None = None   # goals [m], end stamp [ns]

    # -------------------------------------------------------------------------------- session
    @property
    def name(self) -> str:
        """The robot's name in the keys (``clarke/<name>/...``)."""
        return self.robot.name

    def open(self) -> "Robot":
        """Open the session now (a failure is a one-line ConfigError naming the endpoint); returns self."""
        self._open()
        return self

    def _open(self):
        with self._lock:
            if self._session is None:
                session = open_session(self.settings, self.role, self.robot.name)
                try:
                    if self.watch:
                        self._measured_sub = session.declare_subscriber(
                            keys.segment_pattern(self.robot.name, "measured"), self._on_measured)
                except BaseException:
                    session.close()
                    raise
                self._session = session
            return self._session

    def close(self) -> None:
        """Undeclare every subscription and close the session (idempotent)."""
        with self._lock:
            session, self._session = self._session, None
        if session is None:
            return
        for sub in list(self._subscriptions):
            sub.close()
        if self._measured_sub is not None:
            self._measured_sub.undeclare()
            self._measured_sub = None
        session.close()

    def __enter__(self) -> "Robot":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -------------------------------------------------------------------------------- goals
    def goto(self, clarke: Mapping | None = None, *, bend: Mapping | None = None, arc: Mapping | None = None,
             joints: Mapping | None = None, project: bool = False, timeout_s: float = 2.0, check: bool = True,
             say: Callable[[str], None] | None = None) -> dict:
        """Ask the planner for one synchronized motion of the given segments; returns its reply.

        Goals, each a mapping ``{segment: values}`` (several forms may be mixed, one goal per segment):

        - ``clarke``: ``(re, im)``, Clarke coordinates [m];
        - ``bend``: ``(phi, theta)``, arc parameters: bending angle and bending-plane angle [rad];
        - ``arc``: ``(kappa, theta)``, curvature [1/m] and bending-plane angle [rad];
        - ``joints``: the segment's n joint displacements [m], summing to zero (``project``:
          move to the nearest valid values instead of refusing, and tell ``say``).

        The reply is the planner's: ``ok``, ``start_stamp`` [ns], ``duration`` [s] (the longest
        segment's), ``own_duration`` per segment, and the ``goals`` sent in Clarke coordinates.
        ``timeout_s`` [s]: how long to wait for a planner. Raises ClarkeError for a bad argument
        (before anything is sent) and, with ``check``, :class:`GotoRefused` when the planner
        refuses or none answers. ``say``: where a line about projected or unreachable joint
        values goes (default the ``clarke.client`` logger, as a warning).
        """
        goals = client_goals(self.robot, clarke, bend, arc, joints, project=project,
                             say=say if say is not None else log.warning)
        return self.send_goals(goals, timeout_s=timeout_s, check=check)

    def send_goals(self, goals: Mapping[int, list[float]], timeout_s: float = 2.0, check: bool = True) -> dict:
        """Send goals already in Clarke coordinates [m] (segment -> ``[re, im]``) to the planner.

        What :meth:`goto` sends after converting its arguments, and what ``clarke goto`` sends
        after converting its flags. ``timeout_s`` [s], ``check``: as in :meth:`goto`.
        """
        if not isinstance(timeout_s, (int, float)) or isinstance(timeout_s, bool) or \
                not math.isfinite(timeout_s) or timeout_s <= 0:
            raise ClarkeError(f"timeout_s must be a finite number of seconds > 0, got {timeout_s!r}")
        reply = request_goals(self._open(), self.robot, self.settings, dict(goals), timeout_s)
        if reply.get("ok"):
            end_ns = int(reply.get("start_stamp", time.time_ns())) + int(float(reply.get("duration", 0.0)) * 1e9)
            self._motion = ({int(s): list(g) for s, g in goals.items()}, end_ns)
        elif check:
            raise GotoRefused(reply)
        return reply

    def wait_settled(self, timeout_s: float | None = None, tolerance_m: float = SETTLE_TOLERANCE_M,
                     samples: int = SETTLE_SAMPLES) -> dict[int, SegmentState]:
        """Return once the last :meth:`goto`'s motion is over and every moved segment is at its goal.

        At its goal: the mean Clarke position of the segment's last ``samples`` measured
        messages stamped after the motion's end is within ``tolerance_m`` [m] (default 0.1 mm)
        of the goal (the mean averages the sensor noise out). ``timeout_s`` [s]: default the
        motion's remaining time plus :data:`SETTLE_MARGIN_S`. Returns the latest state of the
        moved segments. Raises :class:`SettleTimeout` naming each segment not settled (how far
        from its goal, or that no measurement came), and ClarkeError before any :meth:`goto`.
        """
        if self._motion is None:
            raise ClarkeError("wait_settled: no motion to wait for: call goto() first")
        if not self.watch:
            raise ClarkeError("wait_settled needs the measured state: connect with watch=True")
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise ClarkeError(f"samples must be an integer >= 1, got {samples!r}")
        if isinstance(tolerance_m, bool) or not isinstance(tolerance_m, (int, float)) or \
                not math.isfinite(tolerance_m) or tolerance_m <= 0:
            raise ClarkeError(f"tolerance_m must be a finite number of metres > 0, got {tolerance_m!r}")
        goals, end_ns = self._motion
        if timeout_s is None:
            timeout_s = max(0.0, (end_ns - time.time_ns()) * 1e-9) + SETTLE_MARGIN_S
        elif isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) or \
                not math.isfinite(timeout_s) or timeout_s < 0:
            raise ClarkeError(f"timeout_s must be a finite number of seconds >= 0, got {timeout_s!r}")
        self._open()
        deadline = time.monotonic() + timeout_s
        while True:
            errors = self._settle_errors(goals, end_ns, samples)
            if all(e is not None and e <= tolerance_m for e in errors.values()):
                latest = self._cache.latest()
                return {s: latest[s] for s in goals}
            left = deadline - time.monotonic()
            if left <= 0:
                raise SettleTimeout(self._not_settled(errors, end_ns, timeout_s, tolerance_m, samples))
            self._cache.wait(min(left, 0.1))

    def _settle_errors(self, goals: dict[int, list[float]], end_ns: int, samples: int) -> dict[int, float | None]:
        """Per moved segment: distance [m] of its mean measured position from the goal, None without enough samples."""
        out: dict[int, float | None] = {}
        for s, goal in goals.items():
            rows = self._cache.positions_since(s, end_ns)
            if len(rows) < samples:
                out[s] = None
            else:
                mean = rows[-samples:].mean(axis=0)
                out[s] = math.hypot(mean[0] - goal[0], mean[1] - goal[1])
        return out

    def _not_settled(self, errors, end_ns: int, timeout_s: float, tolerance_m: float, samples: int) -> str:
        """The SettleTimeout message: every segment not settled and why."""
        latest = self._cache.latest()
        parts = []
        for s, e in sorted(errors.items()):
            if e is not None and e <= tolerance_m:
                continue
            if e is not None:
                parts.append(f"segment {s} is {e * 1e3:.3g} mm from its goal (mean of its last {samples} measured)")
            elif s not in latest:
                parts.append(f"segment {s} has no measured message (is the bridge or sim-plant running and "
                             f"connected to {list(self.settings.zenoh_connect)}?)")
            elif time.time_ns() < end_ns:
                parts.append(f"segment {s} is still moving (the motion ends in {(end_ns - time.time_ns()) * 1e-9:.3g} s)")
            else:
                parts.append(f"segment {s} has fewer than {samples} measured messages since the motion ended "
                             f"(latest {latest[s].age_s:.3g} s old)")
        return f"not settled within {timeout_s:.3g} s (tolerance {tolerance_m * 1e3:.3g} mm): " + "; ".join(parts)

    # -------------------------------------------------------------------------------- state
    def state(self, wait_s: float = 1.0) -> dict[int, SegmentState]:
        """The latest measured state of each segment (Clarke coordinates, joints, arc parameters, ages).

        Waits up to ``wait_s`` [s] for every segment of ``settings.segments`` to have a
        measurement (a session just opened has none yet); a segment still without one is left out.
        """
        if not self.watch:
            raise ClarkeError("state() needs the measured state: connect with watch=True")
        self._open()
        wanted = set(self.settings.segment_indices(len(self.robot.segments)))
        deadline = time.monotonic() + max(0.0, wait_s)
        while True:
            latest = self._cache.latest()
            left = deadline - time.monotonic()
            if wanted <= set(latest) or left <= 0:
                return {s: latest[s] for s in sorted(latest) if s in wanted}
            self._cache.wait(min(left, 0.1))

    def _on_measured(self, sample) -> None:
        """Zenoh's callback: keep a valid measured message of one of the robot's segments."""
        try:
            _robot, s, _kind = keys.parse_segment_key(str(sample.key_expr))
            if s < len(self.robot.segments):
                msg = schema.decode("measured", sample.payload.to_bytes(), joints=self.robot.segments[s].n)
                self._cache.add(s, msg)
        except (SchemaError, ValidationError):
            pass   # not ours to count: the services count what they reject

    # -------------------------------------------------------------------------------- subscriptions
    def subscribe(self, kind: str, callback: Callable[[Sample], None], segment: int | None = None) -> Subscription:
        """Call ``callback(sample)`` for every valid message of ``kind`` of one segment, or all (``segment`` None).

        ``kind``: ``measured``, ``desired``, ``command``, ``goal`` or ``stats`` (every service's
        stats; with ``segment``, only those of services that serve it). The callback runs on
        Zenoh's thread: keep it short. Messages that fail validation are counted, never handed on.
        """
        if kind not in SUBSCRIBE_KINDS:
            raise ClarkeError(f"kind must be one of {', '.join(SUBSCRIBE_KINDS)}, got {kind!r}")
        if not callable(callback):
            raise ClarkeError(f"callback must be callable, got {type(callback).__name__}")
        if segment is not None:
            segment = check_segment(self.robot, segment, f"subscribe({kind!r})")
        if kind == "stats":
            key = keys.stats_pattern(self.robot.name)
        elif segment is None:
            key = keys.segment_pattern(self.robot.name, kind)
        else:
            key = keys.segment_key(self.robot.name, segment, kind)
        handle = Subscription(None, self)
        session = self._open()
        handle._subscriber = session.declare_subscriber(key, lambda s: self._deliver(kind, segment, callback,
                                                                                     handle, s))
        self._subscriptions.add(handle)
        return handle

    def _deliver(self, kind: str, segment: int | None, callback, handle: Subscription, sample) -> None:
        """Decode one received sample and hand it to the callback (Zenoh's thread)."""
        key = str(sample.key_expr)
        try:
            if kind == "stats":
                ident, msg = decode_stats(key, sample.payload.to_bytes(), self.robot.name)
                if segment is not None and segment not in (msg.get("segments") or []):
                    return
                seg, source = None, ident.name
            else:
                _robot, seg, _kind = keys.parse_segment_key(key)
                if seg >= len(self.robot.segments):
                    raise ValidationError(f"segment {seg} is not one of the robot's")
                joints = self.robot.segments[seg].n if kind == "measured" else None
                msg, source = schema.decode(kind, sample.payload.to_bytes(), joints=joints), None
        except (SchemaError, ValidationError):
            handle.rejected += 1
            return
        handle.received += 1
        try:
            callback(Sample(kind, key, seg, source, msg, time.time_ns()))
        except Exception:
            handle.errors += 1
            if handle.errors == 1:
                log.exception("subscribe(%r): the callback raised (logged once; Subscription.errors counts)", kind)

    # -------------------------------------------------------------------------------- status
    def status(self, wait_s: float | None = None) -> dict:
        """What ``clarke status --json`` prints: the live services with their latest stats, per segment.

        ``wait_s`` [s]: how long to gather stats (default 1.5 stats periods). Keys: ``robot``,
        ``connect``, ``segments``, ``services`` (``service``, ``segments``, ``instance``,
        ``status``, ``stats``), ``by_segment``, ``rejected_stats``, ``rejected_stats_from``,
        ``stamp`` [ns]. Raises :class:`services.status.Unreachable` when no router or peer answers.
        """
        return collect_status(self.robot, self.settings, wait_s=wait_s, session=self._open())


def connect(robot: str | None = None, *, endpoint: str | list[str] | None = None, robot_file: str | None = None,
            credentials: str | None = None, security: str | None = None, segments: str | None = None,
            settings: Settings | Mapping | None = None, role: str = "operator", watch: bool = True) -> Robot:
    """Open a :class:`Robot` on a running system (a context manager; its session is open on return).

    Parameters
    ----------
    robot : str, optional
        The robot's name in the keys (``--robot``); default the robot file's (``demo``).
    endpoint : str or list of str, optional
        Zenoh endpoint(s) to connect to, e.g. ``"tcp/127.0.0.1:7447"`` (``zenoh_connect``;
        default ``CLARKE_ZENOH_CONNECT`` or ``tcp/127.0.0.1:7447``).
    robot_file : str, optional
        The robot file (TOML) with the design the goals are converted with; default the paper's robot.
    credentials : str, optional
        The ``user:password`` file (mode 0600) of the security profile; implies ``security="on"``.
    security : ``"off"`` or ``"on"``, optional
        The security profile (docs/security.md). TLS files and any other setting go in ``settings``.
    segments : str, optional
        The segments :meth:`Robot.state` and :meth:`Robot.status` report (``all``, ``2``, ``0-3``).
    settings : Settings or mapping, optional
        Every other setting by its name in :class:`common.config.Settings` (a mapping is one
        more layer over the environment's ``CLARKE_*`` and the robot file's, as ``--set``; a
        Settings is taken as it is, without the environment). The arguments above win.
    role, watch
        As in :class:`Robot`.

    Raises ClarkeError (ConfigError) naming the setting and its value, or the endpoint that
    does not open.
    """
    given = {"robot": robot, "zenoh_connect": [endpoint] if isinstance(endpoint, str) else endpoint,
             "robot_file": robot_file, "security_credentials_file": credentials, "segments": segments,
             "security": security if security is not None or credentials is None else "on"}
    given = {k: v for k, v in given.items() if v is not None}
    if isinstance(settings, Settings):
        cli, environ = {**dataclasses.asdict(settings), **given}, {}
    elif settings is None or isinstance(settings, Mapping):
        cli, environ = {**dict(settings or {}), **given}, None
    else:
        raise ClarkeError(f"settings must be a Settings or a mapping of setting names, got {type(settings).__name__}")
    loaded, design = load_service_config(cli, environ)
    return Robot(design, loaded, role=role, watch=watch).open()
