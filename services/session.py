"""Opening a service's Zenoh session: the config from the settings, one-line errors, instance ids.

:func:`zenoh_config` turns :class:`common.config.Settings` (and the security profile of a
role) into a ``zenoh.Config``; :func:`open_session` opens it and turns Zenoh's failures into a
one-line :class:`common.errors.ConfigError` (:mod:`services.session_errors`). An instance id
(:func:`instance_id`) is ``<hostname>-<pid>-<first 8 hex digits of the session id>``: unique
even for containers that share a host name and PID 1, and findable by its prefix
(:func:`instance_prefix`, used by ``clarke status`` health checks).
"""

from __future__ import annotations

import json
import os
import socket

import zenoh

from common.config import Settings
from common.errors import ConfigError


def zenoh_config(settings: Settings, role: str = "viewer", robot: str = "*", as_service: bool = False) -> zenoh.Config:
    """A Zenoh config from the settings: optional JSON5 file, then mode and endpoints, multicast off.

    With ``security = "on"`` the profile of :func:`common.security.session_security` for
    ``role`` goes on top (client mode, credentials, TLS; a router's users and access control
    for ``robot``). ``as_service``: the session of a service of that role (its credentials must
    be the role's own), not of a tool such as ``clarke status`` that may use any user's.
    """
    from common.security import session_security

    if settings.zenoh_config:
        try:
            conf = zenoh.Config.from_file(settings.zenoh_config)
        except Exception as exc:  # zenoh raises ZError with the parser's message
            raise ConfigError(f"cannot load Zenoh config {settings.zenoh_config}: {exc}") from None
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", f'"{settings.zenoh_mode}"')
    conf.insert_json5("connect/endpoints", _json_list(settings.zenoh_connect))
    # A client listens on nothing: everything it exchanges passes its router.
    conf.insert_json5("listen/endpoints", _json_list(() if settings.zenoh_mode == "client" else settings.zenoh_listen))
    conf.insert_json5("scouting/multicast/enabled", "true" if settings.zenoh_multicast_scouting else "false")
    extra = session_security(settings, role, robot, as_service=as_service)
    if extra:
        # A client waits this long for its router at start-up, then fails (a refused password
        # too); once connected it reconnects by itself.
        extra.setdefault("connect/timeout_ms", {"router": -1, "peer": -1, "client": 5000})
    for path, value in extra.items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def _json_list(items) -> str:
    return "[" + ",".join(f'"{x}"' for x in items) + "]"


def instance_prefix(pid: int | None = None) -> str:
    """``<hostname>-<pid>-``: the start of the instance ids of a process's services."""
    host = "".join(c if c.isalnum() or c in "-_." else "_" for c in socket.gethostname())
    return f"{host}-{os.getpid() if pid is None else pid}-"


def open_session(settings: Settings, role: str = "viewer", robot: str = "*", as_service: bool = False) -> zenoh.Session:
    """Open the session of ``settings`` (as ``role`` under the security profile); a failure is a one-line ConfigError.

    The error names the endpoint, the setting and the holder of a busy port.
    """
    from .session_errors import describe_open_error, without_locations

    zenoh.init_log_from_env_or("error")
    try:
        conf = zenoh_config(settings, role, robot, as_service=as_service)
    except ConfigError as exc:
        raise ConfigError(without_locations(str(exc))) from None
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise ConfigError(describe_open_error(settings, str(exc))) from None


def instance_id(session: zenoh.Session, pid: int | None = None) -> str:
    """``<hostname>-<pid>-<session>``: the instance id of a service on ``session``."""
    return instance_prefix(pid) + str(session.zid())[:8]
