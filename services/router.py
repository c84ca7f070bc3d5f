"""A Zenoh router for the other services to meet at (a Python session in router mode).

Listens on the configured endpoints (default ``tcp/127.0.0.1:7447``), multicast scouting off,
and links to the routers of ``zenoh_router_connect`` (other hosts). Under the security profile
it is the host's one entry point: it authenticates every client, checks every message against
the access control of :mod:`common.security`, and speaks mutual TLS to other routers.
"""

from __future__ import annotations

from dataclasses import replace

from common.config import DEFAULT_ROUTER_ENDPOINT, Settings
from common.robot import RobotConfig

from .runtime import Service


def router_settings(settings: Settings) -> Settings:
    """Router mode; listen where the peers connect unless listen endpoints were set explicitly."""
    listen = settings.zenoh_listen
    if listen == Settings.zenoh_listen:  # the peers' ephemeral default: listen on the connect endpoints
        listen = settings.zenoh_connect or (DEFAULT_ROUTER_ENDPOINT,)
    return replace(settings, zenoh_mode="router", zenoh_listen=tuple(listen),
                   zenoh_connect=tuple(settings.zenoh_router_connect))


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the router until stopped."""
    with Service("router", robot, router_settings(settings), []) as svc:
        svc.declare_alive()
        svc.log.info("router listening on %s%s%s", ", ".join(svc.settings.zenoh_listen),
                     "; linking to " + ", ".join(svc.settings.zenoh_connect) if svc.settings.zenoh_connect else "",
                     "; security on (users, access control, mutual TLS)" if settings.security == "on" else "")
        while not svc.stop.wait(0.5):
            pass
    return 0
