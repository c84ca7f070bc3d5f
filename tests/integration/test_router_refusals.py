"""A router counts the links it refuses, by reason, and the messages it denies, per user, without a log line each.

A real ``clarke run router`` with security on (loopback TCP and a TLS listener). Clients try
known numbers of refused links: wrong passwords, an unknown user, no credentials, a router's
listen certificate (serverAuth only), no certificate, another CA's certificate. The router's
stats (``stats/router/**``, what ``clarke status --json`` shows) must count each reason exactly,
and its log must not grow by a line per attempt. With ``RUST_LOG`` turning on Zenoh's trace of
the access control, a viewer's denied puts are counted per user and kind, exactly.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import msgpack
import pytest
import zenoh

from certificates.certs import make_certs
from orchestration.deploy import prepare_security, security_env
from services.router_log import ACL_TARGET, DEFAULT_FILTER

from zenoh_harness import ROOT, client_config, free_port, opens, wait_for

pytestmark = pytest.mark.integration
ROBOT = "refusals"
TRIES = {"invalid_password": 7, "unknown_user": 3, "no_credentials": 2, "tls_wrong_key_usage": 2,
         "tls_no_certificate": 2, "tls_unknown_ca": 2}
LOG_BOUND_BYTES = 3000     # the router's whole log: its start-up lines, not one line per refused attempt


def _router(tmp_path, sec, rust_log=None):
    tcp, tls = f"tcp/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    env = dict(os.environ, CLARKE_ROBOT=ROBOT, CLARKE_STATS_PERIOD_S="0.25", CLARKE_ZENOH_LISTEN=f"{tcp},{tls}",
               CLARKE_ZENOH_CONNECT=tcp, CLARKE_ZENOH_ROUTER_CONNECT="", CLARKE_SECURITY_ROUTERS="robot,ops",
               **security_env(sec, "router", "robot"))
    env.pop("RUST_LOG", None)
    if rust_log:
        env["RUST_LOG"] = rust_log
    log = tmp_path / "router.log"
    proc = subprocess.Popen([sys.executable, "-m", "cli.main", "run", "router"], cwd=ROOT, env=env,
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)
    return proc, tcp, tls, log


def _stop(proc):
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _cred(sec, role):
    return tuple((sec / "users" / f"{role}.cred").read_text().strip().split(":", 1))


class RouterStats:
    """The newest stats of the router, as a viewer sees them."""

    def __init__(self, tcp, sec):
        self.session = zenoh.open(client_config(tcp, *_cred(sec, "viewer")))
        self.last: dict = {}
        self.sub = self.session.declare_subscriber(f"clarke/{ROBOT}/stats/router/**", self._on)

    def _on(self, sample):
        self.last = msgpack.unpackb(sample.payload.to_bytes(), raw=False)

    def detail(self) -> dict:
        return self.last.get("detail", {})

    def close(self):
        self.sub.undeclare()
        self.session.close()


def test_refused_links_are_counted_by_reason_without_a_line_each(tmp_path):
    """Each refused attempt is counted under its reason in the router's stats; the log stays small."""
    sec = prepare_security(tmp_path / "security")
    rogue = make_certs(tmp_path / "rogue", {"rogue": []}, ca_name="another CA", clients=["x"])["clients/x"]
    proc, tcp, tls, log = _router(tmp_path, sec)
    try:
        wait_for(lambda: opens(client_config(tcp, *_cred(sec, "viewer"))), 30, "the router")
        stats = RouterStats(tcp, sec)
        try:
            wait_for(lambda: "refused" in stats.detail(), 10, "the router's stats")
            before = stats.detail()
            user, password = _cred(sec, "viewer")
            ca = str(sec / "ca.pem")
            attempts = {
                "invalid_password": lambda: client_config(tcp, user, password + "x"),
                "unknown_user": lambda: client_config(tcp, "mallory", password),
                "no_credentials": lambda: client_config(tcp),
                "tls_wrong_key_usage": lambda: client_config(tls, user, password, ca=ca, cert=str(sec / "robot.pem"),
                                                             key=str(sec / "robot.key")),
                "tls_no_certificate": lambda: client_config(tls, user, password, ca=ca),
                "tls_unknown_ca": lambda: client_config(tls, user, password, ca=ca, cert=str(rogue["cert"]),
                                                        key=str(rogue["key"])),
            }
            for reason, n in TRIES.items():
                for _ in range(n):
                    assert not opens(attempts[reason]()), reason
            want = {r: before["refused"].get(r, 0) + n for r, n in TRIES.items()}
            wait_for(lambda: {r: stats.detail()["refused"].get(r, 0) for r in TRIES} == want, 10,
                     f"the refusals counted ({want})")
            time.sleep(0.6)   # and nothing else counted meanwhile
            got = stats.detail()
            print(f"\nrouter detail: refused {got['refused']}, accepted {got['accepted']}, denials: {got['denials']}")
            assert {r: got["refused"].get(r, 0) for r in TRIES} == want
            assert set(got["refused"]) <= set(TRIES), got["refused"]
            assert got["accepted"] >= before["accepted"] and got["denials"].startswith("not counted")
        finally:
            stats.close()
    finally:
        _stop(proc)
    text = log.read_text()
    print(f"router log: {len(text.encode())} bytes")
    assert len(text.encode()) < LOG_BOUND_BYTES, text[-2000:]
    assert "Invalid password" not in text and "peer certificate" not in text


def test_denied_messages_are_counted_per_user_and_kind_when_zenoh_logs_them(tmp_path):
    """With RUST_LOG tracing the access control, a viewer's 50 denied puts count as viewer/put 50, not logged."""
    sec = prepare_security(tmp_path / "security")
    proc, tcp, tls, log = _router(tmp_path, sec, rust_log=f"{DEFAULT_FILTER},{ACL_TARGET}=trace")
    try:
        wait_for(lambda: opens(client_config(tcp, *_cred(sec, "viewer"))), 30, "the router")
        stats = RouterStats(tcp, sec)
        try:
            wait_for(lambda: stats.detail().get("denials") == "counted", 10, "the router's stats")
            with zenoh.open(client_config(tcp, *_cred(sec, "viewer"))) as viewer:
                for i in range(50):
                    viewer.put(f"clarke/{ROBOT}/0/command", b"x")
                time.sleep(0.3)
            wait_for(lambda: stats.detail()["denied"].get("viewer", {}).get("put", 0) >= 50, 10, "50 denied puts")
            time.sleep(0.6)
            got = stats.detail()["denied"]
            print(f"\nrouter denied: {got}")
            assert got["viewer"]["put"] == 50
        finally:
            stats.close()
    finally:
        _stop(proc)
    text = log.read_text()
    assert "unauthorized" not in text and "is authorized" not in text
