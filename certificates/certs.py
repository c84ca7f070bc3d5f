"""TLS certificates and user/password files for Zenoh links, for tests and a first deployment.

Zenoh's TLS link (rustls) checks more than ``openssl req -x509`` gives by default: the peer's
certificate must name the address dialled (``tls/127.0.0.1:<port>`` needs ``IP:127.0.0.1`` in
the subject alternative names; the common name is not looked at for that), must carry the
extended key usage (EKU) of its side of the handshake, and must chain to the configured root.

Three kinds of certificate, one CA, told apart by that EKU (which rustls enforces on both sides,
measured with eclipse-zenoh 1.10.2) and by their common names, which the routers' access control
matches (docs/security.md):

- a router's **listen** certificate ``<router>.pem``: serverAuth only, CN ``<router>``, the
  router's names and addresses. It can only be presented by a listener: a client that presents
  it is refused in the handshake ("certificate does not allow extended key usage for client
  authentication"). A router that dials another knows it by this CN;
- a router's **link** certificate ``<router>.link.pem``: clientAuth only, CN
  ``<router>.router-link``, what a router presents when it dials another. The router it dials
  grants router-link rights only to this CN *and* the ``router`` user's password together;
- a **client** certificate ``clients/<name>.pem``: clientAuth only, CN ``<name>.client``, for a
  process that reaches a router over TLS from another host (a laptop's viewer). It proves only
  that the process may open a TLS link; its rights come from its user and password.

A host label has no dots, so no name a host or client is given can make one kind's CN equal
another's. Only router processes get router keys; no service gets one (``orchestration.deploy``).

The private keys are written unencrypted (Zenoh reads a plain PEM file) and only their owner
may read them; for the same reason ``read_credentials`` refuses a password file that others
can read, instead of sending a password that is no longer secret. Nothing is overwritten unless
asked: replacing a CA silently would lock out every host that still has the old one.

This is material for tests and for getting a first deployment running, not a PKI: no
revocation, no key rotation, the CA key lies next to the certificates it signed. Move
``ca.key`` off the machines once the host certificates are made.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import re
import secrets
import tempfile
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from common.errors import ClarkeError
from common.security import USER_NAME as _USER, read_credentials  # noqa: F401  (re-exported)

# One DNS label (RFC 1123): it is also the file name stem, so no dots, slashes or leading dash.
_LABEL = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?")
_KEY_MODE, _CERT_MODE, _DIR_MODE = 0o600, 0o644, 0o700
# Backdate the start a little: a host whose clock is a few minutes behind the one that made
# the certificate would otherwise reject it as "not yet valid".
_BACKDATE = datetime.timedelta(minutes=5)


def _is_dns_name(name: str) -> bool:
    return 0 < len(name) <= 253 and all(_LABEL.fullmatch(label) for label in name.split("."))


def _san_entry(name: str) -> x509.GeneralName:
    """An address becomes an IP entry (rustls matches an IP endpoint only against those), anything else DNS."""
    try:
        return x509.IPAddress(ipaddress.ip_address(name))
    except ValueError:
        pass
    if not _is_dns_name(name):
        raise ClarkeError(f"subject alternative name {name!r} is neither an IP address nor a DNS name")
    return x509.DNSName(name.lower())


def _make_dir(out: Path) -> None:
    if not out.exists():
        out.mkdir(parents=True, mode=_DIR_MODE)
        out.chmod(_DIR_MODE)  # mkdir's mode is filtered by the umask
    elif not out.is_dir():
        raise ClarkeError(f"{out} exists and is not a directory")


def _refuse_existing(paths: list[Path], overwrite: bool) -> None:
    """Checked for every file before the first is written, so a refusal leaves nothing half made."""
    if overwrite:
        return
    existing = [p for p in paths if p.exists() or p.is_symlink()]
    if existing:
        raise ClarkeError(f"{existing[0]} exists ({len(existing)} of the files to write do); "
                          "pass overwrite=True to replace them")


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write through a temporary file in the same directory: the file has its final mode before
    it holds a key (never briefly world-readable under a loose umask) and a reader never sees half."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _builder(subject: str, issuer: x509.Name, public_key, days: int, now: datetime.datetime) -> x509.CertificateBuilder:
    return (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
            .issuer_name(issuer)
            .public_key(public_key)
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - _BACKDATE)
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(public_key), critical=False))


def _sans(host: str, extra: list[str]) -> list[x509.GeneralName]:
    if isinstance(extra, str):  # a bare string would be split into one SAN per character
        raise ClarkeError(f"host {host}: the extra names must be a list, got the string {extra!r}")
    entries: list[x509.GeneralName] = []
    for name in [host, "localhost", "127.0.0.1", *extra]:
        entry = _san_entry(name)
        if entry not in entries:
            entries.append(entry)
    return entries


def _check_names(names, what: str) -> None:
    for name in names:
        if not isinstance(name, str) or not _LABEL.fullmatch(name):
            raise ClarkeError(f"{what} name {name!r} is not a valid DNS label (letters, digits, '-', "
                              "at most 63, not starting or ending with '-')")
        if name.lower() == "ca":
            raise ClarkeError(f"{what} name 'ca' would overwrite the CA's own files; choose another name")
    if len({n.lower() for n in names}) != len(names):
        raise ClarkeError(f"{what} names differ only in case: {sorted(names)}")


def _usage(server: bool) -> x509.ExtendedKeyUsage:
    """One side of the handshake only: serverAuth for a listener, clientAuth for a connector."""
    return x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH])


def make_certs(out: str | Path, hosts: dict[str, list[str]], days: int = 825,
               ca_name: str = "clarke-framework test CA", overwrite: bool = False,
               clients: list[str] | tuple[str, ...] = ()) -> dict[str, dict[str, Path]]:
    """Make a CA, each router's listen and link certificates and each client's certificate in ``out``.

    ``hosts`` maps each router's host name (one DNS label: the listen certificate's CN and a SAN,
    and the file name) to extra subject alternative names: addresses (IPv4 or IPv6) become IP
    entries, other names DNS entries. Every listen certificate also names ``localhost`` and
    ``127.0.0.1`` so the same file serves loopback tests. ``clients``: the names (DNS labels) of
    client certificates, for processes that reach a router over TLS from another host. The
    default 825 days is the longest validity some TLS clients accept for a leaf certificate.
    Keys are EC P-256. The kinds and their common names: the module docstring.

    Returns ``{"ca": {"cert", "key"}, "<router>": {"cert", "key", "link_cert", "link_key"}, ...,
    "clients/<name>": {"cert", "key"}, ...}`` (paths; a ``/`` is in no host name).

    Long because every check is done before anything is written (a refusal leaves no half-made
    folder), then each file is written in one place.
    """
    from common.security import client_common_name, link_common_name

    out = Path(out)
    if isinstance(clients, str):
        raise ClarkeError(f"clients must be a list of names, got the string {clients!r}")
    clients = list(clients)
    if days < 1:
        raise ClarkeError(f"days must be >= 1, got {days}")
    if not hosts and not clients:
        raise ClarkeError("hosts is empty: name at least one host to make a certificate for")
    _check_names(list(hosts), "host")
    _check_names(clients, "client")
    # Parse every SAN before writing anything.
    sans = {host: _sans(host, extra) for host, extra in hosts.items()}

    paths: dict[str, dict[str, Path]] = {"ca": {"cert": out / "ca.pem", "key": out / "ca.key"}}
    for host in hosts:
        paths[host] = {"cert": out / f"{host}.pem", "key": out / f"{host}.key",
                       "link_cert": out / f"{host}.link.pem", "link_key": out / f"{host}.link.key"}
    for name in clients:
        paths[f"clients/{name}"] = {"cert": out / "clients" / f"{name}.pem", "key": out / "clients" / f"{name}.key"}
    _refuse_existing([p for pair in paths.values() for p in pair.values()], overwrite)
    _make_dir(out)
    if clients:
        _make_dir(out / "clients")

    now = datetime.datetime.now(datetime.timezone.utc)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ca_name)])
    ca_cert = (_builder(ca_name, ca_subject, ca_key.public_key(), days, now)
               # path_length=0: this CA signs hosts only, never another CA.
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                            key_encipherment=False, data_encipherment=False,
                                            key_agreement=False, key_cert_sign=True, crl_sign=True,
                                            encipher_only=False, decipher_only=False), critical=True)
               .sign(ca_key, hashes.SHA256()))
    _write(paths["ca"]["key"], _key_pem(ca_key), _KEY_MODE)
    _write(paths["ca"]["cert"], _cert_pem(ca_cert), _CERT_MODE)
    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value

    def leaf(cn: str, server: bool, cert_path: Path, key_path: Path, names=None) -> None:
        """Sign and write one leaf certificate and its key."""
        key = ec.generate_private_key(ec.SECP256R1())
        builder = _builder(cn, ca_subject, key.public_key(), days, now)
        if names:
            builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
        cert = (builder.add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                # An ECDSA key only signs the handshake: digitalSignature, no keyEncipherment.
                .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                             key_encipherment=False, data_encipherment=False,
                                             key_agreement=False, key_cert_sign=False, crl_sign=False,
                                             encipher_only=False, decipher_only=False), critical=True)
                .add_extension(_usage(server), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski),
                               critical=False)
                .sign(ca_key, hashes.SHA256()))
        _write(key_path, _key_pem(key), _KEY_MODE)
        _write(cert_path, _cert_pem(cert), _CERT_MODE)

    for host in hosts:
        leaf(host, True, paths[host]["cert"], paths[host]["key"], sans[host])
        # A connector's certificate names itself only (RFC 5280 profiles want a SAN; nobody dials it).
        cn = link_common_name(host)
        leaf(cn, False, paths[host]["link_cert"], paths[host]["link_key"], [x509.DNSName(cn.lower())])
    for name in clients:
        cn = client_common_name(name)
        leaf(cn, False, paths[f"clients/{name}"]["cert"], paths[f"clients/{name}"]["key"], [x509.DNSName(cn.lower())])
    return paths


def _check_user(user) -> None:
    if not isinstance(user, str) or ":" in user or "\n" in user or "\r" in user:
        raise ClarkeError(f"user name {user!r} is refused: ':' and line breaks would break the "
                          "user:password line")
    if not _USER.fullmatch(user):
        raise ClarkeError(f"user name {user!r} is refused: use [a-z][a-z0-9-]* (a lowercase letter, "
                          "then lowercase letters, digits, '-')")


def make_credentials(out: str | Path, users: list[str], overwrite: bool = False) -> dict[str, Path]:
    """Make a random password per user: ``<out>/users/<user>.cred`` and the router's ``dictionary.txt``.

    Each ``.cred`` file holds the one ``user:password`` line that user's process reads with
    ``read_credentials``; ``dictionary.txt`` holds all of them and is what the router's
    ``transport/auth/usrpwd/dictionary_file`` points at. All are mode 0600.

    Returns ``{"<user>": cred path, ..., "dictionary.txt": dictionary path}`` (the dictionary's
    key contains a dot, which no user name can, so it never collides with a user).
    """
    if isinstance(users, str):
        raise ClarkeError(f"users must be a list of names, got the string {users!r}")
    if not users:
        raise ClarkeError("users is empty: name at least one user")
    for user in users:
        _check_user(user)
    if len(set(users)) != len(users):
        raise ClarkeError(f"user names repeat: {users}")
    folder = Path(out) / "users"
    paths: dict[str, Path] = {user: folder / f"{user}.cred" for user in users}
    paths["dictionary.txt"] = folder / "dictionary.txt"
    _refuse_existing(list(paths.values()), overwrite)
    _make_dir(Path(out))
    _make_dir(folder)

    # token_urlsafe uses [A-Za-z0-9_-] only: never a ':' or a line break inside the password.
    lines = {user: f"{user}:{secrets.token_urlsafe(24)}\n" for user in users}
    for user, line in lines.items():
        _write(paths[user], line.encode(), _KEY_MODE)
    _write(paths["dictionary.txt"], "".join(lines.values()).encode(), _KEY_MODE)
    return paths
