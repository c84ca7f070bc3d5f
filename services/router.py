"""A Zenoh router for the other services to meet at (a Python session in router mode).

Listens on the configured endpoints (default ``tcp/127.0.0.1:7447``), multicast scouting off,
and links to the routers of ``zenoh_router_connect`` (other hosts). Under the security profile
it is the host's one entry point: it authenticates every client, checks every message against
the access control of :mod:`common.security`, and speaks mutual TLS to other routers. Its
stats count the links it refused and, when Zenoh logs them, the messages it denied
(:mod:`services.router_log`).
"""

from __future__ import annotations

import os
from dataclasses import replace

from common.config import DEFAULT_ROUTER_ENDPOINT, Settings
from common.robot import RobotConfig

from .router_log import ACL_TARGET, DEFAULT_FILTER, ZenohLogCounter
from .runtime import Service


def router_settings(settings: Settings) -> Settings:
    """Router mode; listen where the peers connect unless listen endpoints were set explicitly."""
    listen = settings.zenoh_listen
    if listen == Settings.zenoh_listen:  # the peers' ephemeral default: listen on the connect endpoints
        listen = settings.zenoh_connect or (DEFAULT_ROUTER_ENDPOINT,)
    return replace(settings, zenoh_mode="router", zenoh_listen=tuple(listen),
                   zenoh_connect=tuple(settings.zenoh_router_connect))


def denials_counted() -> bool:
    """Whether Zenoh logs the access control's decisions here (``RUST_LOG`` names its target at trace)."""
    return f"{ACL_TARGET}=trace" in os.environ.get("RUST_LOG", "")


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the router until stopped; its stats count refused links and (when Zenoh logs them) denials.

    ``detail["refused"]``: links refused, by reason (a wrong password, an unknown user, no
    credentials, a certificate refused in the TLS handshake and why); ``detail["accepted"]``:
    links accepted; ``detail["denied"]``: messages the access control dropped, per user and
    kind, counted only when ``RUST_LOG`` turns on Zenoh's trace of them (``detail["denials"]``
    says which; :mod:`services.router_log`). No line is logged per attempt.
    """
    import zenoh

    zenoh.init_log_from_env_or(DEFAULT_FILTER)   # RUST_LOG, if set, wins
    counter = ZenohLogCounter().start()
    try:
        with Service("router", robot, router_settings(settings), []) as svc:
            svc.declare_alive()
            svc.log.info("router listening on %s%s%s", ", ".join(svc.settings.zenoh_listen),
                         "; linking to " + ", ".join(svc.settings.zenoh_connect) if svc.settings.zenoh_connect else "",
                         "; security on (users, access control, mutual TLS)" if settings.security == "on" else "")
            counted = "counted" if denials_counted() else f"not counted (RUST_LOG={ACL_TARGET}=trace counts them)"
            while True:
                svc.stats.detail.update(counter.snapshot(), denials=counted)
                if svc.stop.wait(0.5):
                    break
    finally:
        counter.close()
    return 0
