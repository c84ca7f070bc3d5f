"""Every certificate a client may present, with every credential, against every action of the role table.

Two real routers (``clarke run router``, security on, the demo's secrets from
:func:`orchestration.deploy.prepare_security`) on loopback, the ``ops`` router linked to the ``robot``
router over mutual TLS exactly as in ``clarke demo --hosts 3``. A client then opens a session on
each router's TLS listener with each certificate (each router's listen and link certificate,
the client certificate, one of another CA, none) and each credential (each role's, a wrong
password, none), and on the ``robot`` router's loopback TCP listener with each credential. Each
session that opens tries every action the role table names, on one key of each class: put,
subscribe, serve (declare a queryable and reply), ask (query), declare a liveliness token, and
list the live services. Legitimate sessions (one per role that owns a key) publish, serve, ask
and list, so that each action's effect is seen where it would matter.

The result must equal the role table (``common.security.ROLES``) exactly: a session opens only
with a valid password and, over TLS, a certificate a client may present, and then it may do
what its user's role may and nothing else. The one combination with more rights is a router's
link certificate together with the ``router`` user's password: all of a router's secrets, which
only a router process holds (docs/security.md, "Which files each process gets").

Loopback, not network namespaces: the access control binds rights to users and certificate
names, not addresses, so the matrix needs real routers and real TLS, not separate hosts (the
netns tests in ``test_multihost.py`` cover the hosts). All sessions run in this one process and
try their actions at the same time; the matrix takes about half a minute.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import zenoh

from common.security import ROLES
from certificates.certs import make_certs
from orchestration.deploy import prepare_security, security_env

from zenoh_harness import ROOT, client_config, free_port, wait_for

pytestmark = pytest.mark.integration
ROBOT = "matrix"
ROOT_KEY = f"clarke/{ROBOT}"
WRONG, NONE = "wrong password", "none"
SETTLE_S = 1.5          # declarations reaching both routers, and again the puts, replies and tokens
QUERY_S = 2.0           # a query's timeout: a denied one gets no reply and ends only then


def _key(pattern: str, n: int) -> str:
    """A concrete key of ``pattern`` below the robot: each ``*`` becomes ``n`` (the session's marker)."""
    return f"{ROOT_KEY}/" + "/".join(str(n) if c == "*" else c for c in pattern.split("/"))


def _includes(patterns, key: str) -> bool:
    return any(zenoh.KeyExpr(f"{ROOT_KEY}/{p}").includes(zenoh.KeyExpr(key)) for p in patterns)


# The action classes: every key expression the role table uses, one concrete key each.
PUTS = sorted({p for r in ROLES.values() for p in r.put}) + [f"stats/{name}/*" for name in ROLES]
SUBS = sorted({p for r in ROLES.values() for p in r.subscribe} - {"**"}) + ["stats/bridge/*"]  # `**`: a stats key
SERVES = sorted({p for r in ROLES.values() for p in r.serve})
ASKS = sorted({p for r in ROLES.values() for p in r.ask})
TOKENS = [f"live/{name}/*" for name in ROLES]
ACTIONS = ([("put", p) for p in PUTS] + [("subscribe", p) for p in SUBS] + [("serve", p) for p in SERVES]
           + [("ask", p) for p in ASKS] + [("token", p) for p in TOKENS] + [("list live", "live/**")])


def allowed_by_table(role: str, kind: str, pattern: str) -> bool:
    """Whether the role table lets ``role`` do ``kind`` on ``pattern``'s concrete key."""
    r, key = ROLES[role], _key(pattern, 7)
    own = (f"stats/{role}/**",) if r.service else ()
    return {"put": lambda: _includes(r.put + own, key),
            "subscribe": lambda: _includes(r.subscribe, key),
            "serve": lambda: _includes(r.serve, key),
            "ask": lambda: _includes(r.ask, key),
            "token": lambda: r.service and _includes((f"live/{role}/**",), key),
            "list live": lambda: r.read_liveliness}[kind]()


def _owner(right: str, key: str) -> str:
    """The first role of the table that may do ``right`` on ``key`` (the legitimate counterpart)."""
    for name, r in ROLES.items():
        own = (f"stats/{name}/**",) if r.service and right == "put" else ()
        if _includes(getattr(r, right) + own, key):
            return name
    raise AssertionError(f"no role may {right} {key}")


def _material(folder: Path) -> tuple[Path, dict, dict]:
    """The demo's secrets; the certificates a client may present; every credential (user, password)."""
    sec = prepare_security(folder / "security")
    try:
        rogue = make_certs(folder / "rogue", {"rogue": []}, ca_name="not the deployment's CA", clients=["view"])
        rogue_pair = (rogue["clients/view"]["cert"], rogue["clients/view"]["key"])
    except TypeError:   # the layout before router and client certificates were told apart
        rogue = make_certs(folder / "rogue", {"view": []}, ca_name="not the deployment's CA")
        rogue_pair = (rogue["view"]["cert"], rogue["view"]["key"])

    def pair(stem: str, old: str) -> tuple[Path, Path]:
        """``stem``.pem/.key, or the file of the old layout that played its part."""
        cert = sec / f"{stem}.pem"
        if not cert.exists():
            cert = sec / f"{old}.pem"
        return cert, cert.with_suffix(".key")

    certs = {"none": None,
             "robot listen": pair("robot", "robot"), "robot link": pair("robot.link", "robot"),
             "ops listen": pair("ops", "ops"), "ops link": pair("ops.link", "ops"),
             "view client": pair("clients/view", "view"), "rogue CA client": rogue_pair}
    creds = {}
    for role in ROLES:
        user, password = (sec / "users" / f"{role}.cred").read_text().strip().split(":", 1)
        creds[role] = (user, password)
    creds[WRONG] = ("viewer", creds["viewer"][1] + "x")
    creds[NONE] = (None, None)
    return sec, certs, creds


def expected(endpoint: str, cert: str, cred: str) -> set | None:
    """What the role table allows this combination: the set of actions, or None for no session."""
    if cred in (WRONG, NONE):
        return None
    if endpoint.startswith("tls/") and cert not in ("robot link", "ops link", "view client"):
        return None    # no certificate, another CA's, or a listen certificate (serverAuth only)
    if cert.endswith(" link") and cred == "router":
        return set(ACTIONS)   # a router's link certificate and the router's password: a router
    return {a for a in ACTIONS if allowed_by_table(cred, *a)}


class Routers:
    """The ``robot`` and ``ops`` routers of the three-host demo, on loopback."""

    def __init__(self, sec: Path, logs: Path):
        self.ports = {n: free_port() for n in ("robot tcp", "robot tls", "ops tcp", "ops tls")}
        self.endpoints = {n: f"{n.split()[1]}/127.0.0.1:{p}" for n, p in self.ports.items()}
        self.sec, self.logs, self.procs = sec, logs, []

    def start(self) -> None:
        for host in ("robot", "ops"):
            env = dict(os.environ, CLARKE_ROBOT=ROBOT, CLARKE_STATS_PERIOD_S="0.25", CLARKE_ZENOH_MODE="router",
                       CLARKE_ZENOH_LISTEN=f"{self.endpoints[host + ' tcp']},{self.endpoints[host + ' tls']}",
                       CLARKE_ZENOH_CONNECT="", CLARKE_SECURITY_ROUTERS="robot,ops",
                       CLARKE_ZENOH_ROUTER_CONNECT=self.endpoints["robot tls"] if host == "ops" else "",
                       **security_env(self.sec, "router", host))
            log = open(self.logs / f"router-{host}.log", "w")
            self.procs.append(subprocess.Popen([sys.executable, "-m", "cli.main", "run", "router"], cwd=ROOT,
                                               env=env, stdout=log, stderr=subprocess.STDOUT))
            log.close()

    def stop(self) -> None:
        for proc in reversed(self.procs):
            proc.send_signal(signal.SIGTERM)
        for proc in self.procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _config(endpoint: str, sec: Path, cred, cert) -> zenoh.Config:
    user, password = cred
    if endpoint.startswith("tcp/"):
        return client_config(endpoint, user, password)
    kw = {} if cert is None else {"cert": str(cert[0]), "key": str(cert[1])}
    return client_config(endpoint, user, password, ca=str(sec / "ca.pem"), **kw)


def _open(conf):
    try:
        return zenoh.open(conf)
    except zenoh.ZError:
        return None


class Trial:
    """One session of the matrix: its declarations and what it saw (``n`` marks its keys and replies)."""

    def __init__(self, n: int, session: zenoh.Session):
        self.n, self.session, self.seen, self.objects = n, session, set(), []

    def declare(self) -> None:
        s, n = self.session, self.n
        for p in SUBS:
            self.objects.append(s.declare_subscriber(_key(p, 0), lambda _s, p=p: self.seen.add(("subscribe", p))))
        for p in SERVES:
            self.objects.append(s.declare_queryable(_key(p, 0), lambda q, p=p: q.reply(_key(p, 0), str(n))))
        for p in TOKENS:
            self.objects.append(s.liveliness().declare_token(_key(p, n)))

    def act(self) -> None:
        """Put on every put class, ask every ask class, list the live services; the answers arrive later."""
        s, n = self.session, self.n
        for p in PUTS:
            s.put(_key(p, n), str(n))

        def answered(what):
            """Reply callback: an answer of a legitimate counterpart (not one of the trials' own queryables)."""
            def on_reply(reply):
                if reply.ok is not None and (reply.ok.payload.to_bytes() == b"legit"
                                             or str(reply.ok.key_expr).endswith("/legit")):
                    self.seen.add(what)
            return on_reply

        for p in ASKS:
            s.get(_key(p, 0), answered(("ask", p)), target=zenoh.QueryTarget.ALL,
                  consolidation=zenoh.ConsolidationMode.NONE, timeout=QUERY_S)
        s.liveliness().get(f"{ROOT_KEY}/live/**", answered(("list live", "live/**")), timeout=QUERY_S)

    def close(self) -> None:
        for obj in self.objects:
            obj.undeclare()
        self.session.close()


class Legit:
    """The legitimate counterparts on the ``robot`` router: a recorder, publishers, servers, askers, a viewer."""

    def __init__(self, endpoint: str, creds: dict):
        self.endpoint, self.creds, self.sessions, self.objects = endpoint, creds, {}, []
        self.put_keys: set[str] = set()
        self.served: dict[str, set[str]] = {}

    def session(self, role: str) -> zenoh.Session:
        if role not in self.sessions:
            self.sessions[role] = zenoh.open(client_config(self.endpoint, *self.creds[role]))
        return self.sessions[role]

    def declare(self) -> None:
        rec = self.session(_owner("subscribe", f"{ROOT_KEY}/x/y/z"))   # a role that subscribes to everything
        self.objects.append(rec.declare_subscriber(f"{ROOT_KEY}/**", lambda s: self.put_keys.add(str(s.key_expr))))
        for p in ASKS:
            self.objects.append(self.session(_owner("serve", _key(p, 0))).declare_queryable(
                _key(p, 0), lambda q: q.reply(q.key_expr, b"legit")))
        self.objects.append(self.session("bridge").liveliness().declare_token(f"{ROOT_KEY}/live/bridge/legit"))

    def act(self) -> None:
        """Publish on every subscribe class, ask every serve class, list the tokens; the answers arrive later."""
        for p in SUBS:
            self.session(_owner("put", _key(p, 0))).put(_key(p, 0), b"legit")

        def collect(into, what):
            """Reply callback: ``what(reply)`` of every answer, into the set ``into``."""
            return lambda reply: reply.ok is not None and into.add(what(reply.ok))

        for p in SERVES:
            self.served[p] = set()
            self.session(_owner("ask", _key(p, 0))).get(
                _key(p, 0), collect(self.served[p], lambda ok: ok.payload.to_bytes().decode("latin-1")),
                target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE, timeout=QUERY_S)
        self.tokens: set[str] = set()
        self.session("viewer").liveliness().get(f"{ROOT_KEY}/live/**", collect(self.tokens, lambda ok: str(ok.key_expr)),
                                                 timeout=QUERY_S)

    def close(self) -> None:
        for obj in self.objects:
            obj.undeclare()
        for s in self.sessions.values():
            s.close()


def _matrix_text(results: dict, certs: list, creds: list, names: dict) -> str:
    """One table per endpoint: rows certificates, columns credentials; a cell is the count of actions
    allowed (of len(ACTIONS)) or ``-`` for no session, with ``!`` where it differs from the role table."""
    lines = []
    for endpoint in sorted({e for e, _, _ in results}):
        rows = [c for c in certs if (endpoint, c, creds[0]) in results]
        lines.append(f"\n{names[endpoint]} listener, {endpoint}  (cell: actions allowed of {len(ACTIONS)}, "
                     "'-' no session, '!' not the role table)")
        lines.append(f"{'certificate':16}" + "".join(f"{c[:8]:>9}" for c in creds))
        for cert in rows:
            cells = []
            for cred in creds:
                got, want = results[(endpoint, cert, cred)]
                text = "-" if got is None else str(len(got))
                cells.append(f"{text + ('' if got == want else '!'):>9}")
            lines.append(f"{cert:16}" + "".join(cells))
    return "\n".join(lines)


def test_every_certificate_and_credential_gets_exactly_the_role_tables_rights(tmp_path):
    """Each combination of presented certificate and credential may do exactly what the role table gives its user."""
    sec, certs, creds = _material(tmp_path)
    routers = Routers(sec, tmp_path)
    routers.start()
    legit = Legit(routers.endpoints["robot tcp"], creds)
    try:
        wait_for(lambda: all(p.poll() is None for p in routers.procs) and _open_viewer_sees_both(routers, creds),
                 30, "both routers up and linked")
        legit.declare()
        results: dict[tuple, tuple] = {}
        for cert in certs:   # one certificate at a time: at most 2 x 15 sessions act at once
            combos = [(routers.endpoints[e], cert, r) for e in ("robot tls", "ops tls") for r in creds]
            if cert == "none":
                combos += [(routers.endpoints["robot tcp"], "none", r) for r in creds]
            results.update(_batch(combos, len(results) + 1, sec, certs, creds, legit))
        text = _matrix_text(results, list(certs), list(creds), {e: n for n, e in routers.endpoints.items()})
        differ = {a: (sum(1 for g, w in results.values() if g and a in g and (w is None or a not in w)),
                      sum(1 for g, w in results.values() if w and a in w and (g is None or a not in g)))
                  for a in ACTIONS}
        text += "\n" + "".join(f"\n{kind} {key}: {extra} combinations allowed beyond the table, {missing} denied "
                               f"what it allows" for (kind, key), (extra, missing) in differ.items() if extra or missing)
        print(text)
        (tmp_path / "matrix.txt").write_text(text)
        wrong = {c: (sorted(g - w) if g is not None and w is not None else g, sorted(w - g) if g and w else w)
                 for c, (g, w) in results.items() if g != w}
        assert not wrong, (f"{len(wrong)} of {len(results)} combinations differ from the role table "
                           f"(combination: (extra, missing) or (got, wanted)):\n"
                           + "\n".join(f"{c}: {v}" for c, v in list(wrong.items())[:20]))
    finally:
        legit.close()
        routers.stop()


def _batch(combos: list, first: int, sec: Path, certs: dict, creds: dict, legit: Legit) -> dict:
    """Open a session of each combination at once, try every action, and return ``{combination: (got, expected)}``.

    ``first``: the first session's marker (markers from 1: the legitimate counterparts use 0).
    """
    confs = {combo: _config(combo[0], sec, creds[combo[2]], certs[combo[1]]) for combo in combos}
    with ThreadPoolExecutor(16) as pool:
        sessions = dict(zip(combos, pool.map(lambda c: _open(confs[c]), combos)))
    trials = {combo: (Trial(i, s) if s is not None else None)
              for i, (combo, s) in enumerate(sessions.items(), start=first)}
    live = [t for t in trials.values() if t]
    try:
        for t in live:
            t.declare()
        time.sleep(SETTLE_S)
        for t in live:
            t.act()
        legit.act()
        time.sleep(QUERY_S + 0.5)
        results = {}
        for combo, t in trials.items():
            got = None
            if t is not None:
                got = set(t.seen)
                got |= {("put", p) for p in PUTS if _key(p, t.n) in legit.put_keys}
                got |= {("serve", p) for p in SERVES if str(t.n) in legit.served[p]}
                got |= {("token", p) for p in TOKENS if _key(p, t.n) in legit.tokens}
            results[combo] = (got, expected(*combo))
        return results
    finally:
        for t in live:
            t.close()


def _open_viewer_sees_both(routers: Routers, creds: dict) -> bool:
    """A viewer on ``ops`` lists both routers' tokens: the routers are up and their link is trusted."""
    s = _open(client_config(routers.endpoints["ops tcp"], *creds["viewer"]))
    if s is None:
        return False
    try:
        keys = {str(r.ok.key_expr) for r in s.liveliness().get(f"{ROOT_KEY}/live/router/**", timeout=1.0)
                if r.ok is not None}
        return len(keys) >= 2
    finally:
        s.close()
