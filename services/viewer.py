"""Viewer service: the live robot in Foxglove (``clarke run viewer``; docs/foxglove.md).

Subscribes to ``clarke/<robot>/**`` and serves the channels of
:class:`services.foxglove_view.RobotView` (3D scene, tip transforms, Clarke coordinates, joints,
tracking error, status) on a Foxglove WebSocket server at ``viewer_host``:``viewer_port``
(default 127.0.0.1:8765; open ``ws://127.0.0.1:8765`` in Foxglove). At most
``viewer_scene_rate_hz`` scenes per second are drawn; channels no client subscribes to cost
nothing beyond keeping the latest state.

Optional for the control loop: it only subscribes. Samples wait in a bounded ring buffer that a
drain on the main thread empties every 20 ms. When the viewer is slow, the ring drops the
oldest samples (the publishers never wait for it: Zenoh drops to a congested subscriber) and
the gaps are counted from the sequence numbers as ``dropped`` ``lost:<kind>``. Each sample is
validated as the services do; a malformed one is counted in ``rejected`` and skipped; a stats
message whose payload names another sender than its key is one of them (``stats_identity``,
:mod:`common.stats_identity`).

WebSocket clients are outside input too. foxglove-sdk logs each of their events through Python
logging (pyo3-log, the text already formatted); :class:`ClientEvents` counts them exactly in
``events`` (``client_connected``, ``client_disconnected``, ``client_vanished``: gone without a
close handshake, ``client_unknown_channel``: a frame on a channel the client never advertised,
``client_invalid_message``, ``client_receive_error``, ``client_send_error``) and hands the lines
on to the process's handler, whose rate limit (:mod:`services.log_limit`) bounds them.
"""

from __future__ import annotations

import logging
import re

import zenoh

from common import keys
from common.config import Settings
from common.errors import ClarkeError, SchemaError
from common.robot import RobotConfig
from .runtime import Service

DRAIN_PERIOD_S = 0.02
RING_SAMPLES = 8192
#: foxglove-sdk's lines about its WebSocket clients (foxglove 0.30: rust/foxglove/src/websocket/) and their events.
CLIENT_EVENTS = (("Registered client ", "client_connected"), ("Unregistered client ", "client_disconnected"),
                 ("Received message for unknown channel", "client_unknown_channel"),
                 ("Invalid message from ", "client_invalid_message"),
                 ("Error receiving from client ", "client_receive_error"),
                 ("Error sending message to client ", "client_send_error"))
_ADDRESS = re.compile(r"client (\S+?)(?::\s|$)")
MAX_FAILED_CLIENTS = 4096    # addresses remembered between a client's error and its unregistration


class ClientEvents(logging.Handler):
    """Counts foxglove-sdk's WebSocket client events in ``stats`` (module docstring), then passes the records on.

    Installed on the ``foxglove`` logger with propagation off (:meth:`install`), so that the
    SDK's INFO lines (a client registered, unregistered) reach it whatever the process's level;
    a record at or above the root logger's level goes on to the root's handlers (rate-limited
    there), others are only counted. A client is ``client_vanished`` when it is unregistered
    after an error on its connection (reset, no close handshake, broken pipe).
    """

    def __init__(self, stats):
        super().__init__()
        self.stats = stats
        self._failed: set[str] = set()   # addresses of registered clients whose connection failed

    def emit(self, record: logging.LogRecord) -> None:
        """Count the record's event, then hand it to the root's handlers if the process logs its level."""
        text = record.msg if isinstance(record.msg, str) else str(record.msg)
        event = next((name for prefix, name in CLIENT_EVENTS if text.startswith(prefix)), None)
        if event is None and record.levelno >= logging.WARNING:
            event = f"foxglove_{record.levelname.lower()}"
        if event is not None:
            self.stats.count("events", event)
            self._track(event, text)
        root = logging.getLogger()
        if record.levelno >= root.getEffectiveLevel():
            for handler in root.handlers:
                if record.levelno >= handler.level:
                    handler.handle(record)

    def _track(self, event: str, text: str) -> None:
        if event not in ("client_receive_error", "client_send_error", "client_disconnected"):
            return
        match = _ADDRESS.search(text)
        if match is None:
            return
        address = match.group(1)
        if event == "client_disconnected":
            if address in self._failed:
                self._failed.discard(address)
                self.stats.count("events", "client_vanished")
        elif len(self._failed) < MAX_FAILED_CLIENTS:
            self._failed.add(address)

    @classmethod
    def install(cls, stats) -> "ClientEvents":
        """On the ``foxglove`` logger, before the server starts (pyo3-log caches each logger's level)."""
        handler = cls(stats)
        logger = logging.getLogger("foxglove")
        logger.setLevel(min(logging.INFO, logging.getLogger().getEffectiveLevel()))
        logger.propagate = False
        logger.addHandler(handler)
        return handler

    def uninstall(self) -> None:
        """Undo :meth:`install`."""
        logger = logging.getLogger("foxglove")
        logger.removeHandler(self)
        logger.propagate = True
        logger.setLevel(logging.NOTSET)


def _start_server(robot: RobotConfig, settings: Settings, context):
    from .foxglove_view import foxglove
    try:
        return foxglove.start_server(name=f"clarke-framework {robot.name}", host=settings.viewer_host,
                                     port=settings.viewer_port, context=context)
    except Exception as exc:  # the port is taken, the address is not local, ...
        raise ClarkeError(f"viewer: cannot serve on {settings.viewer_host}:{settings.viewer_port}: {exc}") from None


class _Feed:
    """Decodes the samples of one drain and feeds the view; counts what it takes and drops."""

    def __init__(self, svc: Service, robot: RobotConfig, view):
        self.svc, self.robot, self.view = svc, robot, view
        from .foxglove_view import decode_sample   # the optional extra: imported with the view
        self.decode = decode_sample
        self.last_seq: dict[tuple[int, str], int] = {}

    def sample(self, key: str, payload: bytes) -> None:
        try:
            sample = self.decode(self.robot, key, payload)
        except SchemaError as exc:
            self.svc.reject(key, exc)
            return
        if sample is None:
            return
        if sample[0] == "stats":
            try:
                self.view.on_stats(sample[1])
            except Exception as exc:  # noqa: BLE001 -- a map with malformed fields is counted, never fatal
                self.svc.reject(key, SchemaError("stats", f"stats: {exc}"))
                return
            self.svc.stats.count("received", "stats")
            return
        _, segment, kind, msg = sample
        last = self.last_seq.get((segment, kind))
        if last is not None and msg["seq"] > last + 1:
            self.svc.stats.count("dropped", f"lost:{kind}", msg["seq"] - last - 1)
        self.last_seq[segment, kind] = msg["seq"]
        self.svc.stats.count("received", kind)
        try:
            self.view.on_segment(segment, kind, msg)
        except Exception:  # noqa: BLE001 -- a drawing error must not end the view
            self.svc.log_exception_limited(f"drawing {key}")


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the viewer until SIGINT/SIGTERM."""
    from .foxglove_view import RobotView, foxglove

    context = foxglove.Context()
    with Service("viewer", robot, settings, []) as svc:
        clients = ClientEvents.install(svc.stats)
        try:
            server = _start_server(robot, settings, context)
        except BaseException:
            clients.uninstall()
            raise
        url = f"ws://{settings.viewer_host}:{server.port}"
        try:
            view = RobotView(robot, context, scene_period_s=1.0 / settings.viewer_scene_rate_hz)
            feed = _Feed(svc, robot, view)
            sub = svc.subscribe_raw(keys.robot_pattern(robot.name), zenoh.handlers.RingChannel(RING_SAMPLES))
            svc.stats.detail.update(url=url)
            svc.declare_alive()
            svc.log.info("viewer: Foxglove WebSocket server on %s (open it in Foxglove: Open connection)", url)
            while not svc.stop.wait(DRAIN_PERIOD_S):
                while (sample := sub.try_recv()) is not None:
                    feed.sample(str(sample.key_expr), sample.payload.to_bytes())
                view.flush()
                svc.stats.detail.update(scenes=view.scenes)
        finally:
            server.stop()
            clients.uninstall()
    return 0
