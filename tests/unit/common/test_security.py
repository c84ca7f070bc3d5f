"""The security profile: the generated access control, and what each session is given (no network)."""

from __future__ import annotations

import os
from dataclasses import replace

import pytest

from common.config import Settings
from common.errors import ConfigError
from common.security import ROLES, acl, session_security
from certificates.certs import make_certs, make_credentials

ACL = acl("demo", ["robot", "ops"])


def allowed(user: str, message: str, key: str) -> bool:
    """Whether the generated ACL lets ``user`` send ``message`` on the concrete ``key`` (ingress)."""
    policies = [p for p in ACL["policies"] if user in p["subjects"]]
    rules = {r["id"]: r for r in ACL["rules"]}
    for policy in policies:
        for rule in (rules[i] for i in policy["rules"]):
            if "ingress" in rule["flows"] and message in rule["messages"] and any(
                    _matches(expr, key) for expr in rule["key_exprs"]):
                return True
    return False


def _matches(expr: str, key: str) -> bool:
    e, k = expr.split("/"), key.split("/")
    if "**" in e:
        i = e.index("**")
        return _matches("/".join(e[:i]), "/".join(k[:i])) and len(k) >= i
    return len(e) == len(k) and all(a == "*" or a == b for a, b in zip(e, k))


USERS = list(ROLES)


def who(message: str, key: str) -> set[str]:
    return {u for u in USERS if allowed(u, message, key)}


def test_access_is_denied_by_default_and_every_role_is_a_user():
    assert ACL["enabled"] is True and ACL["default_permission"] == "deny"
    assert {s["id"] for s in ACL["subjects"]} == set(ROLES) | {"router-dialled", "router-dialling"}


def test_a_router_certificate_alone_never_grants_router_rights():
    """Router links are trusted by the listen certificates' CNs (serverAuth only: no client can present
    one), or by a link certificate's CN together with the router's user; every other subject is a user."""
    subjects = {s["id"]: s for s in ACL["subjects"]}
    assert subjects["router-dialled"] == {"id": "router-dialled", "cert_common_names": ["robot", "ops"]}
    assert subjects["router-dialling"] == {"id": "router-dialling", "usernames": ["router"],
                                           "cert_common_names": ["robot.router-link", "ops.router-link"]}
    for sid, subject in subjects.items():
        if sid not in ("router-dialled", "router-dialling"):
            assert subject == {"id": sid, "usernames": [sid]}
    policy = next(p for p in ACL["policies"] if p["id"] == "routers")
    assert policy == {"id": "routers", "rules": ["routers"], "subjects": ["router-dialled", "router-dialling"]}


def test_only_the_role_that_owns_a_kind_may_put_it():
    assert who("put", "clarke/demo/2/command") == {"controller"}
    assert who("put", "clarke/demo/0/measured") == {"bridge", "sim-plant"}
    assert who("put", "clarke/demo/3/desired") == {"trajectory", "encoder"}
    assert who("put", "clarke/demo/1/goal") == {"planner", "encoder"}
    assert who("put", "clarke/demo/1/external/ext/joints") == {"external"}
    assert who("put", "clarke/other/2/command") == set()       # another robot's keys: nobody
    assert who("delete", "clarke/demo/2/command") == {"controller"}


def test_queryables_and_queries_belong_to_their_roles():
    assert who("declare_queryable", "clarke/demo/description") == {"bridge"}
    assert who("declare_queryable", "clarke/demo/actuator-sim/faults") == {"bridge", "actuator-sim"}
    assert who("declare_queryable", "clarke/demo/planner/goto") == {"planner"}
    assert who("query", "clarke/demo/planner/goto") == {"operator"}
    assert who("query", "clarke/demo/actuator-sim/faults") == {"operator"}
    assert who("reply", "clarke/demo/planner/goto") == {"planner"}


def test_a_viewer_may_only_subscribe_read_liveliness_and_announce_itself():
    """Read-only, except its own stats and token (``clarke run viewer`` is a service)."""
    granted = {(m, e) for p in ACL["policies"] if p["subjects"] == ["viewer"] for i in p["rules"]
               for r in ACL["rules"] if r["id"] == i and "ingress" in r["flows"] for m in r["messages"]
               for e in r["key_exprs"]}
    assert {m for m, _ in granted} == {"declare_subscriber", "declare_liveliness_subscriber", "liveliness_query",
                                       "put", "liveliness_token"}
    assert {e for m, e in granted if m == "put"} == {"clarke/demo/stats/viewer/**"}
    assert {e for m, e in granted if m == "liveliness_token"} == {"clarke/demo/live/viewer/**"}
    for key in ("clarke/demo/0/command", "clarke/demo/0/goal", "clarke/demo/stats/bridge/x"):
        assert not allowed("viewer", "put", key)
    assert not allowed("viewer", "liveliness_token", "clarke/demo/live/bridge/0-3/x")


def test_tokens_and_stats_only_under_the_roles_own_name():
    assert who("liveliness_token", "clarke/demo/live/bridge/0-3/h-1-abc") == {"bridge"}
    assert who("put", "clarke/demo/stats/controller/h-1-abc") == {"controller"}
    for role in ("operator", "external"):
        assert not allowed(role, "liveliness_token", f"clarke/demo/live/{role}/none/x")


def test_routers_trust_each_other_on_the_robots_keys_only():
    rule = next(r for r in ACL["rules"] if r["id"] == "routers")
    assert rule["key_exprs"] == ["clarke/demo/**"] and set(rule["flows"]) == {"ingress", "egress"}
    assert {s["id"] for s in acl("demo", [])["subjects"]} == set(ROLES)


@pytest.fixture(scope="module")
def material(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sec")
    make_certs(folder, {"robot": []}, clients=["view"])
    make_credentials(folder, list(ROLES))
    return folder


def on(material, **kw) -> Settings:
    return replace(Settings(security="on"), **kw)


def test_off_adds_nothing():
    assert session_security(Settings(), "controller", "demo") == {}


def test_a_service_becomes_a_client_that_listens_nowhere_with_its_own_user(material):
    out = session_security(on(material, security_credentials_file=str(material / "users/controller.cred")),
                           "controller", "demo")
    assert out["mode"] == "client" and out["listen/endpoints"] == []
    assert out["transport/auth/usrpwd/user"] == "controller" and out["transport/auth/usrpwd/password"]


def test_a_tool_may_use_any_users_credentials_a_viewer_service_only_its_own(material):
    """clarke health in the bridge's container runs as the viewer with the bridge's credentials."""
    bridge = on(material, security_credentials_file=str(material / "users/bridge.cred"))
    out = session_security(bridge, "viewer", "demo", as_service=False)
    assert out["transport/auth/usrpwd/user"] == "bridge"
    with pytest.raises(ConfigError, match="user 'bridge', but this process runs as role 'viewer'"):
        session_security(bridge, "viewer", "demo", as_service=True)


def test_refusals_name_the_problem(material, tmp_path):
    with pytest.raises(ConfigError, match="controller needs security_credentials_file"):
        session_security(on(material), "controller", "demo")
    with pytest.raises(ConfigError, match="user 'bridge', but this process runs as role 'controller'"):
        session_security(on(material, security_credentials_file=str(material / "users/bridge.cred")), "controller",
                         "demo")
    loose = tmp_path / "loose.cred"
    loose.write_text("controller:pw\n")
    os.chmod(loose, 0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        session_security(on(material, security_credentials_file=str(loose)), "controller", "demo")
    with pytest.raises(ConfigError, match="router needs security_dictionary_file"):
        session_security(on(material), "router", "demo")
    with pytest.raises(ConfigError, match="needs security_ca_file, security_cert_file, security_key_file"):
        session_security(on(material, security_credentials_file=str(material / "users/controller.cred"),
                            zenoh_connect=("tls/127.0.0.1:7448",)), "controller", "demo")


def test_a_router_gets_the_users_the_access_control_and_mutual_tls(material):
    s = on(material, security_dictionary_file=str(material / "users/dictionary.txt"),
           security_credentials_file=str(material / "users/router.cred"), security_routers=("robot",),
           zenoh_listen=("tls/127.0.0.1:7448",), security_ca_file=str(material / "ca.pem"),
           security_cert_file=str(material / "robot.pem"), security_key_file=str(material / "robot.key"))
    out = session_security(s, "router", "demo")
    assert out["access_control"]["default_permission"] == "deny"
    assert out["transport/auth/usrpwd/dictionary_file"].endswith("dictionary.txt")
    assert out["transport/link/tls/enable_mtls"] is True
    assert out["transport/link/tls/listen_certificate"].endswith("robot.pem")
    assert "transport/link/tls/connect_certificate" not in out    # it dials no router
    assert "mode" not in out


def test_a_router_dials_with_its_link_certificate_and_listens_with_its_listen_certificate(material):
    s = on(material, security_dictionary_file=str(material / "users/dictionary.txt"),
           security_credentials_file=str(material / "users/router.cred"), security_routers=("robot",),
           zenoh_listen=("tls/127.0.0.1:7449",), zenoh_router_connect=("tls/127.0.0.1:7448",),
           security_ca_file=str(material / "ca.pem"), security_cert_file=str(material / "robot.pem"),
           security_key_file=str(material / "robot.key"))
    with pytest.raises(ConfigError, match="needs security_link_cert_file, security_link_key_file"):
        session_security(s, "router", "demo")
    s = replace(s, security_link_cert_file=str(material / "robot.link.pem"),
                security_link_key_file=str(material / "robot.link.key"))
    out = session_security(s, "router", "demo")
    assert out["transport/link/tls/listen_certificate"].endswith("robot.pem")
    assert out["transport/link/tls/connect_certificate"].endswith("robot.link.pem")
    assert out["transport/link/tls/connect_private_key"].endswith("robot.link.key")
    dial_only = session_security(replace(s, zenoh_listen=("tcp/127.0.0.1:7447",), security_cert_file=None,
                                         security_key_file=None), "router", "demo")
    assert "transport/link/tls/listen_certificate" not in dial_only
    assert dial_only["transport/link/tls/connect_certificate"].endswith("robot.link.pem")


def test_a_client_over_tls_presents_its_client_certificate(material):
    s = on(material, security_credentials_file=str(material / "users/viewer.cred"), zenoh_connect=("tls/127.0.0.1:7448",),
           security_ca_file=str(material / "ca.pem"), security_cert_file=str(material / "clients/view.pem"),
           security_key_file=str(material / "clients/view.key"))
    out = session_security(s, "viewer", "demo")
    assert out["transport/link/tls/connect_certificate"].endswith("clients/view.pem")
    assert "transport/link/tls/listen_certificate" not in out


def test_the_docs_print_the_role_table():
    from pathlib import Path

    from common.security import roles_markdown

    doc = (Path(__file__).resolve().parents[3] / "docs" / "security.md").read_text()
    assert roles_markdown() in doc, "docs/security.md: paste common.security.roles_markdown() into the Roles section"
