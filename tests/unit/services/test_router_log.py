"""Zenoh's log lines that a router counts (services/router_log.py), as eclipse-zenoh 1.10.2 writes them."""

from services.router_log import LogState, classify

T = "2026-12-22T04:47:26.883081Z DEBUG acc-0 ThreadId(05) zenoh_transport::unicast::establishment::accept: "
TLS = "2026-12-22T04:47:26.917089Z  WARN acc-0 ThreadId(05) zenoh_link_tls::unicast: "
ACL = "2026-12-22T04:47:32.993998Z TRACE rx-0 ThreadId(08) zenoh::net::routing::interceptor::access_control: "
ZID = "d39b7b05d244ee78b72e3b929fa74df7"
SUBJECT = f"Interface(lo)+Username(viewer)+Transport(Tcp)+{ZID}"


def test_refused_links_by_reason_and_accepted_links():
    state = LogState()
    assert classify(T + "UsrPwd extension - Recv OpenSyn. Invalid password. at /x/usrpwd.rs:424.", state) == (
        "refused", "invalid_password")
    assert classify(T + "UsrPwd extension - Recv OpenSyn. Invalid user. at /x/usrpwd.rs:418.", state) == (
        "refused", "unknown_user")
    assert classify(T + "UsrPwd extension - Recv InitSyn. Expected extension. at /x", state) == (
        "refused", "no_credentials")
    assert classify(TLS + "invalid peer certificate: certificate does not allow extended key usage for client "
                          "authentication, allows server authentication. Hint: increase the system open file limit.",
                    state) == ("refused", "tls_wrong_key_usage")
    assert classify(TLS + "invalid peer certificate: UnknownIssuer. Hint: ...", state) == ("refused", "tls_unknown_ca")
    assert classify(TLS + "peer sent no certificates. Hint: ...", state) == ("refused", "tls_no_certificate")
    assert classify(T + "New transport link accepted from a to b: TransportLinkUnicast { ... }", state) == (
        "accepted", "")
    assert classify("\x1b[2m2026\x1b[0m ERROR zenoh::net::routing::hat::broker::pubsub: Unknown subscriber id=1",
                    state) is None


def test_denials_per_user_and_kind_but_not_the_evaluations_of_a_cache():
    """A decision line names the user (or only the session, once cached); the nine evaluations Zenoh
    makes (and logs) when it caches a key's permissions are no messages and count as nothing."""
    state = LogState()
    assert classify(ACL + "ACL (ingress): caching permissions for `clarke/r/stats/router/**` ...", state) == ("cache", "")
    for kind in ("Query", "Reply", "Put", "Delete", "Declare Liveliness Subscriber"):
        assert classify(ACL + f"{ZID} on {SUBJECT} is unauthorized to {kind} (ingress) on clarke/r/stats/router/**",
                        state) == ("cache", "")
    assert classify(ACL + f"{ZID} on {SUBJECT} is unauthorized to Put (ingress) on clarke/r/0/command", state) == (
        "denied", "viewer:put")
    assert classify(ACL + f"Using cached result: {ZID} is unauthorized to Put (ingress) on clarke/r/0/command",
                    state) == ("denied", "viewer:put")
    assert classify(ACL + f"{ZID} on {SUBJECT} is authorized to Declare/Undeclare Subscriber (ingress) on clarke/r/**",
                    state) == ("allowed", "")
    assert classify(ACL + f"Using cached result: ffff is unauthorized to Put (ingress) on k", state) == (
        "denied", "unknown:put")


MANAGER = "2026-12-22T06:37:33.901138Z TRACE net-0 ThreadId(03) zenoh_transport::unicast::manager: "


def test_a_link_closed_at_the_pending_limit_is_refused_and_the_managers_other_lines_are_dropped():
    state = LogState()
    assert classify(MANAGER + "Closing link for preventing potential DoS: tcp/127.0.0.1:7447 => tcp/127.0.0.1:5442",
                    state) == ("refused", "accept_pending_full")
    for other in ("Accepting link... tcp/127.0.0.1:7447 => tcp/127.0.0.1:54424", "Will use Universal transport!",
                  "TransportManagerUnicast::clear()"):
        assert classify(MANAGER + other, state) == ("dropped", "")
