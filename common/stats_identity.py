"""Who sent a stats message: the key says, the payload must agree (issue 26, finding 3).

A stats message travels on ``clarke/<robot>/stats/<service>/<instance>``. Under the security
profile the router lets a user put there only when ``<service>`` is its own role
(``stats/<role>/**``, :mod:`common.security`), so the key is the one part of the message the
ACL vouches for; the payload's ``service`` and ``instance`` fields are whatever the sender
wrote. The rule, applied by every reader of stats (``clarke status``, the demo's report,
the Foxglove viewer's ``/status``, ``clarke export``):

- identity comes from the key, never from a payload field;
- a message whose payload names another robot, service or instance than its key, or serves
  other segments than the liveliness token of that instance says, or says nothing of who
  sent it, is rejected and counted by :attr:`StatsIdentityError.what`.

This is one pure function, :func:`stats_identity` (plus :func:`decode_stats` for the raw
bytes), so every reader applies the same check.

What the key cannot tell apart: two sessions of one role. Every ``viewer`` session (a
``clarke status`` as much as ``clarke run viewer``) may put on any ``stats/viewer/<instance>``,
so one viewer can still speak for another viewer instance; it can never speak for another role.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import msgpack

from .errors import SchemaError, ValidationError
from .keys import parse_stats_key

#: The :attr:`StatsIdentityError.what` values: the reasons a reader counts rejected stats by.
WHATS = ("not_a_stats_key", "not_a_map", "missing_field", "robot_mismatch", "service_mismatch",
         "instance_mismatch", "segments_mismatch")


class StatsIdentityError(SchemaError):
    """A stats message that does not prove who sent it.

    ``reason`` is ``stats_identity`` (a service's rejection counter); ``what`` (one of
    :data:`WHATS`) says which part disagreed, for readers that count finer.
    """

    def __init__(self, what: str, detail: str):
        super().__init__("stats_identity", detail)
        self.what = what


class StatsIdentity(NamedTuple):
    """The sender of a stats message, as its key names it."""

    robot: str
    service: str
    instance: str

    @property
    def name(self) -> str:
        """``<service>/<instance>``: how the readers index the instances."""
        return f"{self.service}/{self.instance}"


def _segments_list(value) -> list[int] | None:
    """``value`` as a list of segment indices, None when it is not one."""
    if not isinstance(value, (list, tuple)):
        return None
    if any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in value):
        return None
    return list(value)


def stats_identity(key: str, payload: Any, robot: str | None = None,
                   segments: list[int] | None = None) -> StatsIdentity:
    """The sender of the stats message ``payload`` (decoded msgpack) received on ``key``.

    Parameters
    ----------
    key : str
        The key the message arrived on, ``clarke/<robot>/stats/<service>/<instance>``.
    payload : Any
        The decoded message: a map with at least ``service`` and ``instance`` (strings equal to
        the key's chunks); ``robot`` and ``segments``, when present, must agree too.
    robot : str, optional
        The robot the reader follows: the key's ``<robot>`` must be it.
    segments : list of int, optional
        The segments the liveliness token of this instance names: the payload's ``segments``
        must be the same set.

    Returns
    -------
    StatsIdentity
        ``(robot, service, instance)`` taken from the key.

    Raises
    ------
    StatsIdentityError
        One line naming the key and what disagreed (:attr:`StatsIdentityError.what`).
    """
    try:
        key_robot, service, instance = parse_stats_key(key)
    except ValidationError as exc:
        raise StatsIdentityError("not_a_stats_key", str(exc)) from None
    if robot is not None and key_robot != robot:
        raise StatsIdentityError("robot_mismatch", f"{key}: key of robot {key_robot!r}, not of {robot!r}")
    if not isinstance(payload, dict):
        raise StatsIdentityError("not_a_map", f"{key}: a stats message must be a map, got {type(payload).__name__}")
    for name in ("service", "instance"):
        if name not in payload:
            raise StatsIdentityError("missing_field", f"{key}: the stats message has no {name!r} field")
    for name, expected in (("robot", key_robot), ("service", service), ("instance", instance)):
        if name in payload and payload[name] != expected:
            raise StatsIdentityError(f"{name}_mismatch", f"{key}: payload {name} {payload[name]!r} is not the "
                                                         f"key's {expected!r}")
    if "segments" in payload:
        listed = _segments_list(payload["segments"])
        if listed is None:
            raise StatsIdentityError("segments_mismatch", f"{key}: payload segments {payload['segments']!r} is not "
                                                          f"a list of segment indices")
        if segments is not None and set(listed) != set(segments):
            raise StatsIdentityError("segments_mismatch", f"{key}: payload segments {listed} are not the "
                                                          f"liveliness token's {sorted(set(segments))}")
    return StatsIdentity(key_robot, service, instance)


def decode_stats(key: str, data: bytes, robot: str | None = None) -> tuple[StatsIdentity, dict]:
    """Decode the msgpack bytes of a stats message and check its identity (:func:`stats_identity`).

    Raises
    ------
    SchemaError
        ``reason`` ``stats``: not msgpack; :class:`StatsIdentityError`: see :func:`stats_identity`.
    """
    try:
        payload = msgpack.unpackb(data, raw=False)
    except Exception as exc:  # noqa: BLE001 -- any undecodable payload
        raise SchemaError("stats", f"{key}: stats: {exc}") from None
    return stats_identity(key, payload, robot), payload
