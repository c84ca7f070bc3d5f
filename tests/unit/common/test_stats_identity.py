"""Stats identity comes from the key (issue 26, finding 3): the one check every reader of stats uses.

The check itself (every way a payload can disagree with its key), the all-roles impersonation
matrix at the check level, the access control that makes the key trustworthy (no role may put
on another role's stats key, and whatever else it may put below ``stats/`` is no stats key),
and the two readers that apply it: ``clarke status``'s report and the viewer's feed.
"""

from __future__ import annotations

import msgpack
import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st

from common import keys
from common.config import Settings
from common.errors import SchemaError, ValidationError
from common.robot import paper_demo
from common.security import ROLES, acl
from common.stats_identity import WHATS, StatsIdentityError, decode_stats, stats_identity
from services.status import MAX_REJECTED_SOURCES, RejectedStats, build_report, format_status

ROBOT = paper_demo()
KEY = "clarke/demo/stats/bridge/h-7-abc"
GOOD = {"v": 1, "seq": 3, "stamp": 1, "service": "bridge", "instance": "h-7-abc", "segments": [0, 1, 2, 3],
        "status": "ok"}
SERVICES = sorted(name for name, role in ROLES.items() if role.service)

chunks = st.text(alphabet=st.characters(blacklist_characters="/*?$# ", blacklist_categories=("Cs",)),
                 min_size=1, max_size=20)


def _what(key, payload, **kw) -> str:
    with pytest.raises(StatsIdentityError) as info:
        stats_identity(key, payload, **kw)
    assert info.value.reason == "stats_identity" and info.value.what in WHATS
    assert "\n" not in str(info.value)
    return info.value.what


# ----------------------------------------------------------------- the check


def test_a_message_that_agrees_with_its_key_is_the_keys_sender():
    ident = stats_identity(KEY, GOOD, robot="demo", segments=[3, 2, 1, 0])
    assert ident == ("demo", "bridge", "h-7-abc") and ident.name == "bridge/h-7-abc"


@given(robot=chunks, service=chunks, instance=chunks)
def test_parse_stats_key_inverts_stats_key(robot, service, instance):
    assert keys.parse_stats_key(keys.stats_key(robot, service, instance)) == (robot, service, instance)


@pytest.mark.parametrize("field,value,what", [
    ("service", "controller", "service_mismatch"),
    ("service", "Bridge", "service_mismatch"),
    ("service", 5, "service_mismatch"),
    ("service", None, "service_mismatch"),
    ("instance", "h-7-abd", "instance_mismatch"),
    ("instance", "", "instance_mismatch"),
    ("instance", ["h-7-abc"], "instance_mismatch"),
    ("robot", "other", "robot_mismatch"),
    ("segments", [0, 1], "segments_mismatch"),
    ("segments", "0-3", "segments_mismatch"),
    ("segments", [0, -1], "segments_mismatch"),
    ("segments", [0, True], "segments_mismatch"),
    ("segments", [0.0, 1], "segments_mismatch"),
])
def test_a_payload_that_names_another_sender_than_its_key_is_rejected(field, value, what):
    assert _what(KEY, {**GOOD, field: value}, robot="demo", segments=[0, 1, 2, 3]) == what


def test_the_keys_robot_must_be_the_readers():
    assert _what("clarke/other/stats/bridge/h-7-abc", GOOD, robot="demo") == "robot_mismatch"
    assert stats_identity("clarke/other/stats/bridge/h-7-abc", GOOD).robot == "other"   # no robot given: any


def test_segments_are_checked_against_the_token_only_when_given():
    assert stats_identity(KEY, {**GOOD, "segments": [1]}).service == "bridge"
    assert _what(KEY, {**GOOD, "segments": [1]}, segments=[0, 1]) == "segments_mismatch"
    no_segments = {k: v for k, v in GOOD.items() if k != "segments"}
    assert stats_identity(KEY, no_segments, segments=[0]).instance == "h-7-abc"


@pytest.mark.parametrize("missing", ["service", "instance"])
def test_a_payload_that_does_not_say_who_sent_it_is_rejected(missing):
    assert _what(KEY, {k: v for k, v in GOOD.items() if k != missing}) == "missing_field"
    assert _what(KEY, {}) == "missing_field"


@pytest.mark.parametrize("payload", [None, 3, 1.5, "bridge", b"bridge", ["bridge", "h-7-abc"], True])
def test_a_payload_that_is_not_a_map_is_rejected(payload):
    assert _what(KEY, payload) == "not_a_map"


@pytest.mark.parametrize("key", [
    "clarke/demo/stats/bridge",                     # a chunk short
    "clarke/demo/stats/bridge/h-7-abc/x",           # below a stats key
    "clarke/demo/stats/external/bridge/state",      # what the encoder's */external/*/state put reaches
    "clarke/demo/stats/external/bridge/joints",     # what the external role's put reaches
    "clarke/demo/stats/measured",                   # what the bridge's */measured put reaches
    "clarke/demo/live/bridge/h-7-abc",
    "zenoh/demo/stats/bridge/h-7-abc",
    "clarke/demo/stats//h-7-abc",
    "clarke/demo/stats/bridge/h 7",
    "",
])
def test_a_key_that_is_not_exactly_a_stats_key_is_rejected(key):
    assert _what(key, {**GOOD, "service": "bridge"}) == "not_a_stats_key"
    with pytest.raises(ValidationError):
        keys.parse_stats_key(key)


def test_decode_stats_tells_undecodable_bytes_from_a_lying_payload():
    assert decode_stats(KEY, msgpack.packb(GOOD), "demo")[0].name == "bridge/h-7-abc"
    with pytest.raises(SchemaError) as info:
        decode_stats(KEY, b"\x93\x01\x02", "demo")
    assert info.value.reason == "stats" and not isinstance(info.value, StatsIdentityError)
    with pytest.raises(StatsIdentityError):
        decode_stats(KEY, msgpack.packb({**GOOD, "service": "controller"}), "demo")


@pytest.mark.parametrize("forger", sorted(ROLES))
def test_every_role_impersonating_every_other_service_is_rejected_at_the_check(forger):
    """The forger's own key (or any key of a stats name it holds), naming each other service and
    its instance: rejected, and counted once per message by its key's sender."""
    rejected = RejectedStats()
    key = keys.stats_key("demo", forger, f"{forger}-1")
    sent = 0
    for target in SERVICES:
        if target == forger:
            continue
        for payload in ({"service": target, "instance": f"{target}-real", "status": "ok"},
                        {"service": target, "instance": f"{forger}-1", "status": "ok"},
                        {"service": forger, "instance": f"{target}-real", "status": "ok"}):
            with pytest.raises(StatsIdentityError) as info:
                stats_identity(key, payload, robot="demo")
            rejected.count(key, info.value)
            sent += 1
    assert rejected.by_source == {f"{forger}/{forger}-1": sent}
    assert sum(rejected.by_reason.values()) == sent
    assert set(rejected.by_reason) == {"service_mismatch", "instance_mismatch"}


# ----------------------------------------------------------------- what the ACL lets each role put


def _put_exprs(table: dict, role: str) -> list[str]:
    """The key expressions the access control lets ``role`` put on."""
    rules = {r["id"]: r for r in table["rules"]}
    policy = next(p for p in table["policies"] if p["subjects"] == [role])
    return [e for rid in policy["rules"] for e in rules[rid]["key_exprs"]
            if "put" in rules[rid]["messages"] and "ingress" in rules[rid]["flows"] and rid != "egress-all"]


@pytest.mark.parametrize("role", sorted(ROLES))
def test_no_role_may_put_on_another_roles_stats_key(role):
    """The key is worth trusting: role R's put rules meet ``stats/<S>/<instance>`` only for S == R
    (and only when R runs as a service)."""
    table = acl("demo", [])
    exprs = [zenoh.KeyExpr(e) for e in _put_exprs(table, role)]
    for target in sorted(set(ROLES) | {"status", "health", "goto"}):
        stats = zenoh.KeyExpr(f"clarke/demo/stats/{target}/*")
        may = any(e.intersects(stats) for e in exprs)
        assert may == (target == role and ROLES[role].service), (role, target, [str(e) for e in exprs])


@pytest.mark.parametrize("role", sorted(ROLES))
def test_whatever_else_a_role_may_put_below_stats_is_no_stats_key(role):
    """The ``*`` of a put right such as ``*/external/*/state`` also matches the chunk ``stats``:
    every such key is rejected by the check, whatever its payload says."""
    for expr in _put_exprs(acl("demo", []), role):
        rel = expr.removeprefix("clarke/demo/")
        if rel.startswith("stats/"):
            continue   # its own stats key: tested above
        parts = rel.split("/")
        if parts[0] not in ("*", "**", "stats"):
            continue
        key = "/".join(["clarke", "demo", "stats"] + [("bridge" if p == "*" else p) for p in parts[1:]])
        assert zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(key)), (expr, key)
        assert _what(key, {"service": "bridge", "instance": "bridge"}) == "not_a_stats_key", key


# ----------------------------------------------------------------- the readers


TOKENS = {"clarke/demo/live/bridge/0-3/h-4-d": True, "clarke/demo/live/viewer/none/h-9-v": True}


def test_status_leaves_out_stats_whose_segments_are_not_the_tokens_and_counts_them():
    stats = {"bridge/h-4-d": {"service": "bridge", "instance": "h-4-d", "segments": [0], "status": "forged"},
             "viewer/h-9-v": {"service": "viewer", "instance": "h-9-v", "segments": [], "status": "ok"}}
    report = build_report(ROBOT, Settings(), TOKENS, stats)
    bridge = next(s for s in report["services"] if s["service"] == "bridge")
    assert bridge["status"] == "no stats yet" and bridge["stats"] == {}
    assert report["by_segment"] == {str(s): ["bridge"] for s in range(4)}
    assert report["rejected_stats"] == {"segments_mismatch": 1}
    assert report["rejected_stats_from"] == {"bridge/h-4-d": 1}


def test_status_names_the_rejected_stats_in_one_line_and_in_json():
    rejected = RejectedStats()
    for _ in range(3):
        rejected.count("clarke/demo/stats/viewer/h-9-v", StatsIdentityError("service_mismatch", "x"))
    rejected.count("clarke/demo/stats/external/bridge/state", StatsIdentityError("not_a_stats_key", "x"))
    rejected.count("clarke/demo/stats/viewer/h-9-v", SchemaError("stats", "x"))
    report = build_report(ROBOT, Settings(), TOKENS, {}, rejected)
    assert report["rejected_stats"] == {"not_a_stats_key": 1, "service_mismatch": 3, "undecodable": 1}
    assert report["rejected_stats_from"] == {"clarke/demo/stats/external/bridge/state": 1, "viewer/h-9-v": 4}
    lines = [line for line in format_status(report).splitlines() if "stats rejected" in line]
    assert lines == ["stats rejected (the sender is the key's, not the payload's): 5 messages (not_a_stats_key 1, "
                     "service_mismatch 3, undecodable 1) from clarke/demo/stats/external/bridge/state 1, viewer/h-9-v 4"]
    clean = build_report(ROBOT, Settings(), TOKENS, {})
    assert clean["rejected_stats"] == {} and "stats rejected" not in format_status(clean)


def test_the_senders_named_are_bounded():
    rejected = RejectedStats()
    for i in range(MAX_REJECTED_SOURCES + 10):
        rejected.count(f"clarke/demo/stats/viewer/v{i}", StatsIdentityError("service_mismatch", "x"))
    assert len(rejected.by_source) == MAX_REJECTED_SOURCES + 1 and rejected.by_source["other"] == 10
    assert sum(rejected.by_source.values()) == MAX_REJECTED_SOURCES + 10


class _StandInService:
    """What the viewer's feed needs of its Service: the counters and ``reject``."""

    def __init__(self):
        from services.stats import Stats
        self.stats = Stats()

    def reject(self, key, exc):
        self.stats.count("rejected", exc.reason)

    def log_exception_limited(self, what):
        raise AssertionError(what)


def test_the_viewer_feed_counts_a_lying_stats_message_and_shows_only_the_true_ones():
    pytest.importorskip("foxglove")
    from services.viewer import _Feed

    shown = []

    class View:
        def on_stats(self, stats):
            shown.append((stats["service"], stats["instance"], stats["status"]))

    svc = _StandInService()
    feed = _Feed(svc, ROBOT, View())
    feed.sample(KEY, msgpack.packb(GOOD))
    for forger in sorted(ROLES):
        feed.sample(keys.stats_key("demo", forger, "f-1"), msgpack.packb({**GOOD, "status": f"forged by {forger}"}))
    feed.sample("clarke/demo/stats/external/bridge/state", msgpack.packb({**GOOD, "status": "forged"}))
    feed.sample(KEY, b"\x93\x01")
    assert shown == [("bridge", "h-7-abc", "ok")]
    # every role's forgery (the bridge's own, on another instance's key: instance_mismatch), the key
    # below stats/, and the undecodable one
    assert svc.stats.rejected == {"stats_identity": len(ROLES) + 1, "stats": 1}
    assert svc.stats.received == {"stats": 1}
