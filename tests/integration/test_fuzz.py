"""Fuzz every subscribed key and queryable of every service: real processes, 1e5 generated payloads.

Six services run at once on a six-segment robot, each on its own segment so that the test is
the only publisher on every key they read (controller 0, bridge 1 with its simulated bus,
trajectory 2, planner 3, encoder 4, sim-plant 5). The test then publishes 100,000 payloads
from :mod:`fuzz_payloads` (about 1% on wildcard and odd keys) with blocking congestion control,
and sends malformed and valid queries to the planner, the fault queryable and the description.

Every payload on a key takes that key's next seq (:class:`fuzz_payloads.Fuzzer`), as a
publisher's every message does, and nothing is lost on the way (blocking congestion control on
loopback). Payloads that a receiver could decode with another seq than their stream's (a
mutated ``seq`` field) are not sent: they would move the receiver's sequence state, and what
is tested is the counting, not a guess at a forged seq.

Checked: no service crashes or logs a traceback; every payload that reached a subscriber is
counted exactly once in its stats (accepted, rejected by reason, or dropped by reason); per
input, sent = received + rejected + superseded + queue_full + lost with lost = 0 (issue 26:
before, 2,676 and more were counted both as rejected or superseded and as ``lost``); the
bridge, which gets only payloads it must reject, puts no command frame on the bus.
"""

from __future__ import annotations

import random
import time

import msgpack
import pytest
import zenoh

from common import keys, schema

from fuzz_payloads import Fuzzer, acceptable, random_value
from zenoh_harness import wait_for

pytestmark = pytest.mark.integration
PAYLOADS = 100_000
SEGMENT = {"controller": 0, "bridge": 1, "trajectory": 2, "planner": 3, "encoder": 4, "sim-plant": 5}
ODD_KEYS = ["clarke/demo/**", "clarke/demo/*/measured", "clarke/demo/*/command", "clarke/demo/²/measured",
            "clarke/demo/01/measured", "clarke/demo/1/**", "clarke/demo/4/external/*/joints"]


def robot_file(tmp_path):
    text = '[robot]\nname = "demo"\n' + "".join('[[segments]]\nn = 5\nlength_m = 0.07\ndistance_m = 0.01\n'
                                                for _ in range(6))
    path = tmp_path / "six.toml"
    path.write_text(text)
    return path


def inputs() -> dict[str, list[tuple[str, str, int]]]:
    """Per service: (kind, exact key, joints) of every input."""
    k = lambda s, kind: keys.segment_key("demo", s, kind)  # noqa: E731
    return {
        "controller": [("desired", k(0, "desired"), 5), ("measured", k(0, "measured"), 5)],
        "bridge": [("command", k(1, "command"), 5)],
        "trajectory": [("goal", k(2, "goal"), 5), ("measured", k(2, "measured"), 5)],
        "planner": [],   # it subscribes to nothing: it asks the trajectory service (fuzzed as queries)
        "encoder": [("joints", keys.external_joints_key("demo", 4, "ext"), 4), ("measured", k(4, "measured"), 5)],
        "sim-plant": [("command", k(5, "command"), 5)],
    }


def accounted(stats: dict) -> int:
    """Samples a service's subscribers got, by its own counts (sequence-gap inferences excluded)."""
    return (sum(stats["received"].values())
            + sum(v for r, v in stats["rejected"].items() if r not in ("fault_request", "request"))
            + sum(v for r, v in stats["dropped"].items() if not r.startswith("lost:")))


def inputs_seen(stats: dict) -> dict[str, int]:
    """Per input kind of a service: every sample sent to it, by its own counts (lost included)."""
    return {kind: sum(outcomes.values()) for kind, outcomes in stats.get("inputs", {}).items()}


def decodes_with_another_seq(kind: str, payload: bytes, joints: int | None, seq: int) -> bool:
    """Whether a receiver could read ``payload`` as a ``kind`` whose seq is not ``seq``."""
    try:
        return schema.decode(kind, payload, joints=joints)["seq"] != seq
    except Exception:
        return False


def test_1e5_fuzzed_payloads_crash_nothing_are_all_counted_and_never_reach_the_bus(net, bus, tmp_path):
    """100,000 hostile payloads on every input key, plus fuzzed queries: 0 crashes, 100% counted, 0 command frames."""
    robot = robot_file(tmp_path)
    log = tmp_path / "bus.candump"
    procs = {}
    for service, s in SEGMENT.items():
        extra = {"bus_log": str(log)} if service == "bridge" else {}
        procs[service] = net.start(service, robot_file=str(robot), segments=str(s), encoder_n="4", **extra)
    bus.subscribe("clarke/demo/stats/**")
    wait_for(lambda: all(bus.stats("demo", s) and bus.stats("demo", s)["status"] != "starting" for s in SEGMENT),
             30, "every service's stats")
    time.sleep(0.5)
    base = {s: accounted(bus.stats("demo", s)) for s in SEGMENT}
    base_in = {s: inputs_seen(bus.stats("demo", s)) for s in SEGMENT}
    ins = inputs()
    targets = [(svc, kind, key, joints) for svc, lst in ins.items() for kind, key, joints in lst]
    pubs = {}

    def publisher(key):
        if key not in pubs:
            pubs[key] = bus.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        return pubs[key]

    fuzz = Fuzzer(seed=9)
    rng = random.Random(9)
    expected = dict.fromkeys(SEGMENT, 0)
    expected_in = {svc: dict.fromkeys([kind for kind, _, _ in lst], 0) for svc, lst in ins.items()}
    sent = skipped_valid_commands = withheld_seq = 0
    t0 = time.monotonic()
    while sent < PAYLOADS:
        if rng.random() < 0.01:
            key = rng.choice(ODD_KEYS)
            payload = fuzz.next(rng.choice(["measured", "command", "desired"]), 5, stream=key)
            kind = None
        else:
            svc, kind, key, joints = rng.choice(targets)
            payload = fuzz.next(kind, joints, stream=key)
            if svc == "bridge" and acceptable("command", payload, None):
                skipped_valid_commands += 1
                fuzz.take_back()
                continue
            if decodes_with_another_seq(kind, payload, joints, fuzz.seq):
                withheld_seq += 1
                fuzz.take_back()
                continue
        if kind is None and acceptable("command", payload, None) and zenoh.KeyExpr(key).intersects(
                zenoh.KeyExpr(ins["bridge"][0][1])):
            fuzz.take_back()
            continue  # wildcards reach the bridge too: it must get nothing it could accept
        publisher(key).put(payload)
        sent += 1
        for svc, lst in ins.items():
            for k_kind, k, _ in lst:
                hit = zenoh.KeyExpr(key).intersects(zenoh.KeyExpr(k))
                expected[svc] += hit
                expected_in[svc][k_kind] += hit
        if sent % 1000 == 0:
            time.sleep(0.01)  # let the services' queues drain now and then (drops are counted anyway)
    put_s = time.monotonic() - t0

    queries = {"goto": 0, "faults": 0, "description": 0, "state": 0}
    replies = dict.fromkeys(queries, 0)
    for i in range(2400):
        which = ("goto", "faults", "description", "state")[i % 4] if i < 2200 else "description"
        key = {"goto": keys.planner_request_key("demo"), "faults": keys.actuator_faults_key("demo"),
               "description": keys.description_key("demo"), "state": keys.trajectory_state_key("demo")}[which]
        r = rng.random()
        if r < 0.3:
            payload = rng.randbytes(rng.randint(0, 40))
        elif r < 0.7:
            payload = msgpack.packb(random_value(rng))
        elif which == "goto":
            payload = msgpack.packb({"v": 1, "goals": {rng.choice(["3", "0", "x", "99"]): [random_value(rng), 0.0]}})
        else:
            payload = msgpack.packb({rng.choice(["drop_prob", "delay_s", "silence", "corrupt_prob", "bogus"]):
                                     random_value(rng)})
        queries[which] += 1
        for reply in bus.session.get(key, payload=payload, timeout=2.0):
            if reply.ok is not None:
                replies[which] += 1
    assert replies == queries, f"queries without an answer: asked {queries}, answered {replies}"

    def settled():
        now = {s: accounted(bus.stats("demo", s)) - base[s] for s in SEGMENT}
        return now if now == expected else None
    try:
        wait_for(settled, 30, "every payload counted")
    except AssertionError:
        got = {s: accounted(bus.stats("demo", s)) - base[s] for s in SEGMENT}
        raise AssertionError(f"counted {got}, delivered {expected}") from None
    stats = {s: bus.stats("demo", s) for s in SEGMENT}
    lost = {s: {r: v for r, v in stats[s]["dropped"].items() if r.startswith("lost:") and v} for s in SEGMENT}
    print(f"lost:* counted (each one counted twice: nothing was lost on the way): {lost}")
    # Exactly once per input: sent = received + rejected + superseded + queue_full + lost, lost = 0.
    identity = {s: {k: n - base_in[s].get(k, 0) for k, n in inputs_seen(stats[s]).items()} for s in SEGMENT}
    assert lost == dict.fromkeys(SEGMENT, {}), f"samples counted as lost although they arrived: {lost}"
    assert identity == {s: {k: n for k, n in v.items() if n} for s, v in expected_in.items()}, \
        f"per input: counted {identity}, sent {expected_in}"
    planner, bridge = stats["planner"], stats["bridge"]
    assert planner["rejected"].get("request", 0) + planner["events"].get("requests_planned", 0) == queries["goto"]
    assert stats["trajectory"]["events"].get("state_query", 0) >= queries["state"]   # the planner asks too
    assert bridge["rejected"].get("fault_request", 0) + bridge["events"].get("fault_request", 0) == queries["faults"]
    for service, proc in procs.items():
        assert proc.poll() is None, f"{service} exited with {proc.returncode}"
        assert "Traceback" not in net.log(proc), f"{service} logged a traceback:\n{net.log(proc)[-3000:]}"
        assert stats[service]["rejected"].get("internal", 0) == 0, service
    assert bridge["received"].get("command", 0) == 0
    net.stop_all()
    frames = [line for line in log.read_text().splitlines() if "#" in line]
    command_frames = [line for line in frames if line.split()[2].split("#")[0] in ("110", "111")]
    assert frames and command_frames == [], command_frames[:5]
    print(f"fuzz: {sent} payloads in {put_s:.1f} s ({sent / put_s:.0f}/s), {skipped_valid_commands} valid commands "
          f"withheld from the bridge, {withheld_seq} readable with a mutated seq withheld, queries {queries}; counted per service {expected}")
    for service in SEGMENT:
        st = stats[service]
        print(f"  {service}: received {st['received']} dropped {st['dropped']} rejected {st['rejected']}")
