"""TLS material and password files for Zenoh links (certificates/certs.py), checked by parsing and by a real TLS link."""

import datetime
import ipaddress
import json
import os
import socket
import stat
import threading
import time

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509 import verification
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from common.errors import ClarkeError
from certificates.certs import make_certs, make_credentials, read_credentials

# A refused zenoh.open took about 2 ms here (client mode, connect/timeout_ms 0: one attempt).
# The bound only catches a retry loop or a hang, not slowness.
REFUSED_OPEN_BOUND_S = 3.0


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    out = tmp_path_factory.mktemp("certs") / "tls"
    return out, make_certs(out, {"router": ["10.0.0.5", "fd00::5", "router.lab.example"]}, clients=["bridge"])


def _pairs(paths):
    """Every (certificate, key) pair of make_certs's answer: the CA, each router's two, each client's."""
    for entry in paths.values():
        yield entry["cert"], entry["key"]
        if "link_cert" in entry:
            yield entry["link_cert"], entry["link_key"]


def _cert(path):
    return x509.load_pem_x509_certificate(path.read_bytes())


def _mode(path):
    return stat.S_IMODE(path.stat().st_mode)


def test_files_paths_and_modes(certs):
    """The returned paths exist, keys are 0600, certificates 0644, new directories 0700."""
    out, paths = certs
    assert set(paths) == {"ca", "router", "clients/bridge"}
    assert paths["ca"] == {"cert": out / "ca.pem", "key": out / "ca.key"}
    assert paths["router"] == {"cert": out / "router.pem", "key": out / "router.key",
                               "link_cert": out / "router.link.pem", "link_key": out / "router.link.key"}
    assert paths["clients/bridge"] == {"cert": out / "clients" / "bridge.pem", "key": out / "clients" / "bridge.key"}
    for cert, key in _pairs(paths):
        assert _mode(key) == 0o600
        assert _mode(cert) == 0o644
    assert _mode(out) == 0o700 and _mode(out / "clients") == 0o700
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()) == sorted(
        str(p.relative_to(out)) for pair in _pairs(paths) for p in pair)


def test_keys_are_p256_and_match_their_certificates(certs):
    from cryptography.hazmat.primitives.serialization import load_pem_private_key
    _, paths = certs
    for cert, key_path in _pairs(paths):
        key = load_pem_private_key(key_path.read_bytes(), password=None)
        assert isinstance(key, ec.EllipticCurvePrivateKey) and key.curve.name == "secp256r1"
        assert key.public_key() == _cert(cert).public_key()


def test_ca_is_a_ca(certs):
    _, paths = certs
    ca = _cert(paths["ca"]["cert"])
    assert ca.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "clarke-framework test CA"
    assert ca.subject == ca.issuer
    bc = ca.extensions.get_extension_for_class(x509.BasicConstraints)
    assert bc.critical and bc.value.ca
    assert ca.extensions.get_extension_for_class(x509.KeyUsage).value.key_cert_sign


def test_host_certificates_chain_to_the_ca(certs):
    """Each host certificate is signed by the CA key (signature checked with the CA public key)."""
    _, paths = certs
    ca = _cert(paths["ca"]["cert"])
    for path in (paths["router"]["cert"], paths["router"]["link_cert"], paths["clients/bridge"]["cert"]):
        cert = _cert(path)
        assert cert.issuer == ca.subject
        cert.verify_directly_issued_by(ca)  # raises on a wrong signature or issuer
    other = make_certs(paths["ca"]["cert"].parent.parent / "other", {"x": []})
    with pytest.raises(Exception):
        _cert(other["x"]["cert"]).verify_directly_issued_by(ca)


def _cn(cert) -> str:
    return cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


def _eku(cert) -> set:
    return set(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)


def test_certificate_contents(certs):
    """A router's listen certificate: CN, SANs (given ones as IP or DNS, plus loopback), serverAuth only;
    its link certificate and a client's: their own CNs, clientAuth only; none is a CA."""
    _, paths = certs
    router = _cert(paths["router"]["cert"])
    assert _cn(router) == "router" and _eku(router) == {ExtendedKeyUsageOID.SERVER_AUTH}
    san = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert set(san.get_values_for_type(x509.DNSName)) == {"router", "localhost", "router.lab.example"}
    assert set(san.get_values_for_type(x509.IPAddress)) == {ipaddress.ip_address("127.0.0.1"),
                                                           ipaddress.ip_address("10.0.0.5"),
                                                           ipaddress.ip_address("fd00::5")}
    link, client = _cert(paths["router"]["link_cert"]), _cert(paths["clients/bridge"]["cert"])
    assert _cn(link) == "router.router-link" and _eku(link) == {ExtendedKeyUsageOID.CLIENT_AUTH}
    assert _cn(client) == "bridge.client" and _eku(client) == {ExtendedKeyUsageOID.CLIENT_AUTH}
    for cert in (router, link, client):
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        valid = cert.not_valid_after_utc - cert.not_valid_before_utc
        assert datetime.timedelta(days=825) <= valid <= datetime.timedelta(days=825, minutes=10)


def test_webpki_style_verification_each_kind_on_its_own_side_only(certs):
    """cryptography's verifier (webpki rules, like rustls): the listen certificate serves its names and
    cannot be presented by a client; the link and client certificates can, and cannot serve."""
    _, paths = certs
    store = verification.Store([_cert(paths["ca"]["cert"])])
    router = _cert(paths["router"]["cert"])
    builder = verification.PolicyBuilder().store(store)
    for name in (x509.IPAddress(ipaddress.ip_address("127.0.0.1")), x509.DNSName("localhost"),
                 x509.IPAddress(ipaddress.ip_address("fd00::5")), x509.DNSName("router.lab.example")):
        subject = (verification.IPAddress(name.value) if isinstance(name, x509.IPAddress)
                   else verification.DNSName(name.value))
        builder.build_server_verifier(subject).verify(router, [])
    with pytest.raises(verification.VerificationError):
        builder.build_server_verifier(verification.DNSName("bridge")).verify(router, [])
    with pytest.raises(verification.VerificationError):
        builder.build_client_verifier().verify(router, [])
    for path in (paths["router"]["link_cert"], paths["clients/bridge"]["cert"]):
        builder.build_client_verifier().verify(_cert(path), [])
        with pytest.raises(verification.VerificationError):
            builder.build_server_verifier(verification.DNSName("localhost")).verify(_cert(path), [])


def test_overwrite_is_refused_then_allowed(tmp_path):
    first = make_certs(tmp_path, {"a": []})
    before = first["ca"]["cert"].read_bytes()
    with pytest.raises(ClarkeError, match=r"exists.*overwrite=True") as info:
        make_certs(tmp_path, {"a": []})
    assert "\n" not in str(info.value)
    assert first["ca"]["cert"].read_bytes() == before
    again = make_certs(tmp_path, {"a": []}, overwrite=True)
    assert again["ca"]["cert"].read_bytes() != before
    assert _mode(again["a"]["key"]) == 0o600
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary files left


def test_refusal_writes_nothing(tmp_path):
    """A host whose files exist stops the whole call before the CA is written."""
    (tmp_path / "b.pem").write_text("keep")
    with pytest.raises(ClarkeError, match="b.pem"):
        make_certs(tmp_path, {"a": [], "b": []})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.pem"]


@pytest.mark.parametrize("host", ["", "a.b", "-a", "a-", "a_b", "a b", "../x", "x/y", "a" * 64, "ca", "é"])
def test_bad_host_name_is_refused(tmp_path, host):
    with pytest.raises(ClarkeError) as info:
        make_certs(tmp_path / "out", {host: []})
    assert repr(host) in str(info.value) or host == "ca"
    assert not (tmp_path / "out").exists()
    with pytest.raises(ClarkeError) as info:
        make_certs(tmp_path / "out", {"a": []}, clients=[host])
    assert repr(host) in str(info.value) or host == "ca"
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("extra", [["not a name"], ["a..b"], "10.0.0.1"])
def test_bad_extra_name_is_refused(tmp_path, extra):
    with pytest.raises(ClarkeError):
        make_certs(tmp_path / "out", {"a": extra})
    assert not (tmp_path / "out").exists()


def test_credentials_round_trip(tmp_path):
    paths = make_credentials(tmp_path, ["router", "bridge", "planner-2"])
    folder = tmp_path / "users"
    assert paths == {"router": folder / "router.cred", "bridge": folder / "bridge.cred",
                     "planner-2": folder / "planner-2.cred", "dictionary.txt": folder / "dictionary.txt"}
    lines = paths["dictionary.txt"].read_text().splitlines()
    assert _mode(folder) == 0o700
    passwords = set()
    for user in ("router", "bridge", "planner-2"):
        assert _mode(paths[user]) == 0o600
        got_user, password = read_credentials(paths[user])
        assert got_user == user and len(password) >= 32
        assert f"{user}:{password}" in lines
        passwords.add(password)
    assert len(passwords) == 3 and len(lines) == 3
    assert _mode(paths["dictionary.txt"]) == 0o600


def test_credentials_overwrite(tmp_path):
    first = make_credentials(tmp_path, ["a"])
    with pytest.raises(ClarkeError, match="overwrite=True"):
        make_credentials(tmp_path, ["a"])
    make_credentials(tmp_path, ["a"], overwrite=True)
    assert first["a"].read_text() != ""


@pytest.mark.parametrize("user", ["A", "1a", "a:b", "a\nb", "a b", "a_b", "", "a."])
def test_bad_user_name_is_refused(tmp_path, user):
    with pytest.raises(ClarkeError) as info:
        make_credentials(tmp_path, [user])
    assert repr(user) in str(info.value)
    assert not (tmp_path / "users").exists()


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o620, 0o660])
def test_read_credentials_refuses_loose_modes(tmp_path, mode):
    path = make_credentials(tmp_path, ["a"])["a"]
    path.chmod(mode)
    with pytest.raises(ClarkeError) as info:
        read_credentials(path)
    message = str(info.value)
    assert str(path) in message and f"chmod 600 {path}" in message and f"{mode:04o}" in message
    assert "\n" not in message


@pytest.mark.parametrize("content", [b"", b"\n", b"a", b"a:", b":pw", b"a:pw\nb:pw\n", b"a:pw\n\n", b"a:p:w",
                                     b"a:pw\r\n", b"A:pw", b"a: pw", b"a:\xff\xfe", b"a:" + b"x" * 5000])
def test_read_credentials_refuses_malformed_content(tmp_path, content):
    path = tmp_path / "x.cred"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, content)
    os.close(fd)
    with pytest.raises(ClarkeError, match="malformed") as info:
        read_credentials(path)
    assert str(path) in str(info.value)


def test_read_credentials_accepts_a_line_without_newline(tmp_path):
    path = tmp_path / "x.cred"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, b"bridge:s3cret")
    os.close(fd)
    assert read_credentials(path) == ("bridge", "s3cret")


def test_read_credentials_refuses_non_regular_and_missing(tmp_path):
    folder = tmp_path / "d"
    folder.mkdir(mode=0o700)
    with pytest.raises(ClarkeError, match="not a regular file") as info:
        read_credentials(folder)
    assert str(folder) in str(info.value)
    fifo = tmp_path / "f"
    os.mkfifo(fifo, 0o600)
    with pytest.raises(ClarkeError, match="not a regular file"):
        read_credentials(fifo)  # must not block waiting for a writer
    with pytest.raises(ClarkeError, match="missing.cred"):
        read_credentials(tmp_path / "missing.cred")


# ---- a real Zenoh TLS link on loopback -------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _config(settings: dict) -> zenoh.Config:
    conf = zenoh.Config()
    for key, value in {"scouting/multicast/enabled": False, **settings}.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def _router_config(paths, port: int) -> zenoh.Config:
    return _config({"mode": "router", "listen/endpoints": [f"tls/127.0.0.1:{port}"],
                    "transport/link/tls/listen_private_key": str(paths["router"]["key"]),
                    "transport/link/tls/listen_certificate": str(paths["router"]["cert"]),
                    "transport/link/tls/root_ca_certificate": str(paths["ca"]["cert"]),
                    "transport/link/tls/enable_mtls": True})


def _client_config(port: int, ca, cert=None, key=None) -> zenoh.Config:
    # timeout_ms 0 with exit_on_failure: one attempt, and zenoh.open raises if it fails.
    settings = {"mode": "client", "connect/endpoints": [f"tls/127.0.0.1:{port}"],
                "connect/timeout_ms": 0, "connect/exit_on_failure": True,
                "transport/link/tls/root_ca_certificate": str(ca)}
    if cert is not None:
        # Without enable_mtls on the client side it does not present its certificate at all.
        settings.update({"transport/link/tls/enable_mtls": True,
                         "transport/link/tls/connect_private_key": str(key),
                         "transport/link/tls/connect_certificate": str(cert)})
    return _config(settings)


def _refused(conf) -> float:
    started = time.monotonic()
    with pytest.raises(zenoh.ZError):
        with zenoh.open(conf):
            pass
    took = time.monotonic() - started
    assert took < REFUSED_OPEN_BOUND_S, f"refused zenoh.open took {took:.2f} s"
    return took


@pytest.mark.integration
def test_mutual_tls_link_through_a_zenoh_router(certs, tmp_path):
    """A client with a CA-signed certificate reaches a subscriber on the router; without one,
    or with one from another CA, it is refused."""
    _, paths = certs
    port = _free_port()
    got, arrived = [], threading.Event()

    def on_sample(sample):
        got.append((str(sample.key_expr), sample.payload.to_bytes()))
        arrived.set()

    with zenoh.open(_router_config(paths, port)) as router:
        sub = router.declare_subscriber("clarke/test/**", on_sample)
        try:
            with zenoh.open(_client_config(port, paths["ca"]["cert"], paths["clients/bridge"]["cert"],
                                           paths["clients/bridge"]["key"])) as client:
                deadline = time.monotonic() + 5
                while not arrived.is_set() and time.monotonic() < deadline:
                    client.put("clarke/test/tls", b"over mtls")  # until the subscription has propagated
                    arrived.wait(0.1)
            assert got and got[0] == ("clarke/test/tls", b"over mtls")

            _refused(_client_config(port, paths["ca"]["cert"]))
            foreign = make_certs(tmp_path / "foreign", {"intruder": []}, clients=["intruder"])
            _refused(_client_config(port, paths["ca"]["cert"], foreign["clients/intruder"]["cert"],
                                    foreign["clients/intruder"]["key"]))
            # a router's listen certificate (serverAuth only) is refused from a client
            _refused(_client_config(port, paths["ca"]["cert"], paths["router"]["cert"], paths["router"]["key"]))
            # and a client that does not trust the router's CA refuses the router
            _refused(_client_config(port, foreign["ca"]["cert"], paths["clients/bridge"]["cert"],
                                    paths["clients/bridge"]["key"]))
        finally:
            sub.undeclare()


@pytest.mark.integration
def test_generated_passwords_authenticate_over_tls(certs, tmp_path):
    """The router reads dictionary.txt as its usrpwd dictionary_file; a client with the password
    from its .cred file gets in, the same client with another user's password does not."""
    _, paths = certs
    creds = make_credentials(tmp_path, ["bridge", "planner"])
    port = _free_port()
    router = _router_config(paths, port)
    router.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(creds["dictionary.txt"])))

    def client(user, password):
        conf = _client_config(port, paths["ca"]["cert"], paths["clients/bridge"]["cert"],
                              paths["clients/bridge"]["key"])
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
        return conf

    user, password = read_credentials(creds["bridge"])
    _, other_password = read_credentials(creds["planner"])
    with zenoh.open(router):
        with zenoh.open(client(user, password)):
            pass
        _refused(client(user, other_password))
