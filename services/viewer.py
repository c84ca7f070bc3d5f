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
"""

from __future__ import annotations

import zenoh

from common import keys
from common.config import Settings
from common.errors import ClarkeError, SchemaError
from common.robot import RobotConfig
from .runtime import Service

DRAIN_PERIOD_S = 0.02
RING_SAMPLES = 8192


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
    server = _start_server(robot, settings, context)
    url = f"ws://{settings.viewer_host}:{server.port}"
    try:
        with Service("viewer", robot, settings, []) as svc:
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
    return 0
