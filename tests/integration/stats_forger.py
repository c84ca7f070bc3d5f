"""Every role tries to speak for every other service's status (run as its own process).

``python stats_forger.py SPEC_JSON ROOT``; the spec holds ``endpoint`` (the secured router),
``users`` (the folder of every role's ``.cred``), ``robot``, ``targets`` (service -> the real
instance, or null for a service that does not run), ``rounds`` and ``period_s``.

It opens one client session per role of :data:`common.security.ROLES`, each authenticated as
that role, prints ``{"ready": true}``, then, every ``period_s`` for ``rounds`` rounds, has
every role try, for every other service:

- ``own_key``: its own stats key ``stats/<role>/forged-<role>``, the payload naming the target
  and the target's real instance (the spoof of issue 26, finding 3);
- ``own_key_real_instance``: its own stats key with the real bridge's instance as the instance
  chunk, the payload naming the bridge (only the bridge is targeted this way);
- ``target_key``: the target's own stats key (the access control must refuse it);
- ``below_stats``: each of its put rights with ``*`` read as ``stats`` / the bridge (a key under
  ``stats/`` that is no stats key), the payload naming the bridge.

Every payload says ``status: forged by <role>`` and ``pid: -1``. At the end it prints one JSON
line ``{"sent": {role: {key: n}}}`` and exits.
"""

from __future__ import annotations

import json
import sys
import time

import msgpack
import zenoh

_ROOT = sys.argv[2] if len(sys.argv) > 2 else "."
sys.path[:0] = [_ROOT, f"{_ROOT}/tests"]
from common import keys  # noqa: E402
from common.security import ROLES  # noqa: E402
from zenoh_harness import client_config  # noqa: E402


def attempts(robot: str, role: str, targets: dict) -> list[tuple[str, dict]]:
    """``(key, payload)`` of every attempt of ``role`` in one round."""
    out = []
    bridge = targets.get("bridge")
    for target, instance in sorted(targets.items()):
        if target == role:
            continue
        instance = instance or f"forged-{target}"
        named = {"service": target, "instance": instance, "segments": [0, 1, 2, 3], "pid": -1}
        out.append((keys.stats_key(robot, role, f"forged-{role}"), named))
        out.append((keys.stats_key(robot, target, instance), named))
        if target == "bridge" and bridge:
            out.append((keys.stats_key(robot, role, bridge), named))
            for expr in ROLES[role].put:
                parts = expr.split("/")
                if parts[0] == "*":
                    rel = "/".join(["stats"] + [("bridge" if p == "*" else p) for p in parts[1:]])
                    out.append((f"clarke/{robot}/{rel}", named))
    return out


def main() -> int:
    spec = json.loads(sys.argv[1])
    robot, targets = spec["robot"], spec["targets"]
    sessions = {}
    try:
        for role in sorted(ROLES):
            user, password = open(f"{spec['users']}/{role}.cred").read().strip().split(":", 1)
            sessions[role] = zenoh.open(client_config(spec["endpoint"], user, password))
        print(json.dumps({"ready": True}), flush=True)
        sent: dict[str, dict[str, int]] = {role: {} for role in sessions}
        seq = 0
        for _ in range(spec["rounds"]):
            t = time.monotonic()
            for role, session in sessions.items():
                for key, named in attempts(robot, role, targets):
                    payload = {"v": 1, "seq": seq, "stamp": time.time_ns(), **named, "status": f"forged by {role}",
                               "uptime_s": 1.0, "period_s": 0.25, "received": {}, "published": {}, "rejected": {},
                               "dropped": {}, "events": {}, "latency_us": {}, "detail": {}}
                    session.put(key, msgpack.packb(payload), congestion_control=zenoh.CongestionControl.BLOCK)
                    sent[role][key] = sent[role].get(key, 0) + 1
                    seq += 1
            time.sleep(max(0.0, spec["period_s"] - (time.monotonic() - t)))
        print(json.dumps({"sent": sent}), flush=True)
    finally:
        for session in sessions.values():
            session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
