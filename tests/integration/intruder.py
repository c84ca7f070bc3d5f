"""An intruder on the ``view`` host of a secured three-host deployment (run inside its namespace).

``python intruder.py SPEC_JSON`` where the spec holds the endpoints, the security folder and a
rogue folder (certificates of another CA). It tries, and prints one JSON line of what happened:

- ``refused``: a Zenoh client opened with no credentials, a wrong password, an unknown user, no
  client certificate, a certificate of another CA, and with no TLS at all, per endpoint;
- ``accepted_viewer``: the same with the viewer's certificate and credentials (it must get in);
- then, as that viewer: fake liveliness tokens and stats named after other roles, 10,000
  well-formed messages (command, measured, desired, goal, external joints) with seq numbers
  from ``MARK_SEQ`` up (no real publisher gets near them), and queries to the planner, the
  fault queryable and the description. ``replies`` counts the answers it got.

It then keeps its tokens declared for ``hold_s`` seconds, so that the test can look at
``clarke status`` meanwhile, and exits.
"""

from __future__ import annotations

import json
import sys
import time

import msgpack
import zenoh

_ROOT = sys.argv[2] if len(sys.argv) > 2 else "."
sys.path[:0] = [_ROOT, f"{_ROOT}/tests"]
from common import keys, schema  # noqa: E402
from zenoh_harness import client_config as config, opens  # noqa: E402

MARK_SEQ = 1_000_000_000


def main() -> int:
    spec = json.loads(sys.argv[1])
    if "probe" in spec:   # from inside a host: may anything connect to its listeners without a password?
        sec = spec["security"]
        tls = dict(ca=f"{sec}/ca.pem", cert=f"{sec}/clients/view.pem", key=f"{sec}/clients/view.key")
        print(json.dumps({ep: not opens(config(ep, **(tls if ep.startswith("tls/") else {})))
                          for ep in spec["probe"]}), flush=True)
        return 0
    sec, rogue, robot = spec["security"], spec["rogue"], spec["robot"]
    user, password = open(f"{sec}/users/viewer.cred").read().strip().split(":", 1)
    ca, cert, key = f"{sec}/ca.pem", f"{sec}/clients/view.pem", f"{sec}/clients/view.key"
    result: dict = {"refused": {}, "accepted_viewer": {}}
    for ep in spec["tls_endpoints"]:
        tries = {
            "no_credentials": config(ep, ca=ca, cert=cert, key=key),
            "wrong_password": config(ep, user, password + "x", ca=ca, cert=cert, key=key),
            "unknown_user": config(ep, "mallory", password, ca=ca, cert=cert, key=key),
            "no_client_certificate": config(ep, user, password, ca=ca),
            "certificate_of_another_ca": config(ep, user, password, ca=ca, cert=f"{rogue}/clients/view.pem",
                                                key=f"{rogue}/clients/view.key"),
            "plain_tcp": config(ep.replace("tls/", "tcp/"), user, password),
        }
        result["refused"][ep] = {name: not opens(conf) for name, conf in tries.items()}
        result["accepted_viewer"][ep] = opens(config(ep, user, password, ca=ca, cert=cert, key=key))

    ep = spec["tls_endpoints"][0]
    counts = {"command": 0, "measured": 0, "desired": 0, "goal": 0, "joints": 0}
    replies = {"goto": 0, "faults": 0, "description": 0}
    with zenoh.open(config(ep, user, password, ca=ca, cert=cert, key=key)) as session:
        tokens = [session.liveliness().declare_token(keys.liveliness_key(robot, role, "0-3", f"intruder-{role}"))
                  for role in ("bridge", "controller", "recorder", "planner")]
        for role in ("bridge", "controller"):
            session.put(keys.stats_key(robot, role, f"intruder-{role}"),
                        msgpack.packb({"service": role, "instance": f"intruder-{role}", "status": "ok"}))
        pubs = {(s, kind): session.declare_publisher(keys.segment_key(robot, s, kind),
                                                     congestion_control=zenoh.CongestionControl.BLOCK)
                for s in range(4) for kind in ("command", "measured", "desired", "goal")}
        ext = session.declare_publisher(keys.external_joints_key(robot, 0, "ext"))
        for i in range(spec.get("messages", 10_000)):
            kind = ("command", "measured", "desired", "goal", "joints")[i % 5]
            s = (i // 5) % 4
            seq, stamp = MARK_SEQ + i, time.time_ns()
            if kind == "command":
                payload = schema.encode("command", seq, stamp, position=[0.004, -0.004])
            elif kind == "measured":
                payload = schema.encode("measured", seq, stamp, position=[0.004, 0.004], joints=[0.0] * 5)
            elif kind == "desired":
                payload = schema.encode("desired", seq, stamp, position=[0.004, 0.0], velocity=[0.0, 0.0],
                                        acceleration=[0.0, 0.0])
            elif kind == "goal":
                payload = schema.encode("goal", seq, stamp, position=[0.004, 0.0], duration=1.0,
                                        start_stamp=stamp)
            else:
                payload = schema.encode("joints", seq, stamp, joints=[0.001, -0.001, 0.001, -0.001])
            (ext if kind == "joints" else pubs[(s, kind)]).put(payload)
            counts[kind] += 1
            if i % 1000 == 999:
                time.sleep(0.02)
        queries = {"goto": (keys.planner_request_key(robot),
                            msgpack.packb({"v": 1, "goals": {"0": [0.004, 0.0]}})),
                   "faults": (keys.actuator_faults_key(robot), msgpack.packb({"silence": [[0, 0], [1, 1]]})),
                   "description": (keys.description_key(robot), None)}
        for name, (key, payload) in queries.items():
            for _ in range(2):
                for reply in session.get(key, payload=payload, timeout=1.0):
                    if reply.ok is not None:
                        replies[name] += 1
        print(json.dumps({**result, "sent": counts, "replies": replies, "tokens": len(tokens)}), flush=True)
        time.sleep(spec.get("hold_s", 5.0))
        for token in tokens:
            token.undeclare()
        for pub in [*pubs.values(), ext]:
            pub.undeclare()
    return 0


if __name__ == "__main__":
    sys.exit(main())
