"""The secured compose system (docker/compose.secure.yaml) in real containers, checked from the host.

The test makes a CA, host certificates and every role's credentials in a temporary folder,
hands the files the containers read to their user (uid 10001) as docker/compose.secure.yaml
says, and brings the system up on a free loopback port. From the host it then acts as a Zenoh
client of the router: as the ``operator`` (user and password of its .cred file) it sends a
goto and watches the segments reach their goals; without credentials or with a wrong password
it is refused; as the ``viewer`` its goto is dropped by the router (no reply). The
two-machine recipe (compose.secure-ops.yaml on top) runs too, both "machines" on loopback with
their routers linked over TLS with mutual authentication.

Needs a Docker engine with Compose v2 and the image (``.ci/docker/build.sh`` builds
``clarke-framework:ci``). Without them the tests skip, unless ``CLARKE_REQUIRE_DOCKER=1``
(CI), which turns the skip into a failure.
"""

from __future__ import annotations

import os
import subprocess
import threading
import time
from pathlib import Path

import msgpack
import pytest
import zenoh

from common import keys
from common.security import ROLES
from certificates.certs import make_certs, make_credentials
from docker_harness import IMAGE, at_goals, clarke_goals, docker_unavailable
from zenoh_harness import ROOT, Bus, client_config, free_port, opens, wait_for

pytestmark = pytest.mark.docker
GOALS = {0: (0.7, -1.0), 1: (1.0, 1.5), 2: (0.5, 2.5), 3: (0.9, 0.2)}   # bend phi, plane theta [rad]
SERVICES = ("router", "recorder", "bridge", "controller", "trajectory", "planner")
CONTAINER_UID = 10001                                                 # USER clarke of docker/Dockerfile
# What the containers read (compose secrets): handed to CONTAINER_UID, mode 0600 kept.
PRIVATE = [f"users/{s}.cred" for s in SERVICES] + ["users/dictionary.txt", "robot.key", "ops.key", "robot.link.key",
                                                    "ops.link.key"]
# What each container must find in /run/secrets, and nothing else.
SECRETS = {s: {f"{s}_cred"} for s in SERVICES}
SECRETS["router"] = {"router_cred", "dictionary", "ca", "host_cert", "host_key", "link_cert", "link_key"}


def _chown(folder: Path, names: list[str], uid: int, gid: int) -> None:
    """chown as root, or (a user of the Docker engine) by a throwaway root container of the image."""
    if os.geteuid() == 0:
        for name in names:
            os.chown(folder / name, uid, gid)
        return
    subprocess.run(["docker", "run", "--rm", "--network", "none", "--user", "0", "-v", f"{folder}:/s",
                    "--entrypoint", "chown", IMAGE, f"{uid}:{gid}", *[f"/s/{n}" for n in names]],
                   check=True, capture_output=True, timeout=60)


def _client(port: int, user: str | None = None, password: str | None = None) -> zenoh.Config:
    return client_config(f"tcp/127.0.0.1:{port}", user, password)


class ClientBus(Bus):
    """The harness's Bus, but a client session of the given config (an authenticated user)."""

    def __init__(self, conf: zenoh.Config):  # noqa: D107 - Bus.__init__ would open a plain peer
        self.session = zenoh.open(conf)
        self.messages, self.lock, self.subs, self.pubs = {}, threading.Lock(), [], {}


class Compose:
    def __init__(self, port: int, secrets: Path, files=("compose.secure.yaml",), project="clarkesec", **env):
        self.env = dict(os.environ, CLARKE_IMAGE=IMAGE, CLARKE_ZENOH_PORT=str(port), CLARKE_STATS_PERIOD_S="0.5",
                        CLARKE_SECRETS_DIR=str(secrets), **env)
        self.base = ["docker", "compose", *[a for f in files for a in ("-f", str(ROOT / "docker" / f))],
                     "-p", f"{project}{port}"]

    def __call__(self, *args, timeout=180, check=True):
        proc = subprocess.run(self.base + list(args), env=self.env, capture_output=True, text=True, timeout=timeout)
        if check and proc.returncode != 0:
            raise AssertionError(f"docker compose {' '.join(args)} failed:\n{proc.stdout}\n{proc.stderr}")
        return proc


def _credentials(folder: Path, role: str) -> tuple[str, str]:
    user, _, password = (folder / "users" / f"{role}.cred").read_text().strip().partition(":")
    return user, password


def _require_docker() -> None:
    problem = docker_unavailable()
    if problem:
        if os.environ.get("CLARKE_REQUIRE_DOCKER") == "1":
            pytest.fail(f"CLARKE_REQUIRE_DOCKER=1 but {problem}", pytrace=False)
        pytest.skip(problem)


def _make_secrets(folder: Path) -> Path:
    """What `clarke certs --out folder` writes (certificates naming 127.0.0.1), chowned as compose.secure.yaml says."""
    make_certs(folder, {"robot": [], "ops": []}, overwrite=True, clients=["view"])
    make_credentials(folder, list(ROLES), overwrite=True)
    _chown(folder, PRIVATE, CONTAINER_UID, CONTAINER_UID)
    return folder


def _save_logs(compose: Compose, name: str) -> None:
    out = ROOT / "out" / "docker"
    out.mkdir(parents=True, exist_ok=True)
    (out / name).write_text(compose("logs", "--no-color", check=False).stdout)


def _healthy(compose: Compose, n: int):
    ids = compose("ps", "-q").stdout.split()
    states = [subprocess.run(["docker", "inspect", "--format", "{{.State.Health.Status}}", i],
                             capture_output=True, text=True).stdout.strip() for i in ids]
    return states if len(states) == n and all(s == "healthy" for s in states) else None


def _operator_bus(port: int, secrets: Path) -> ClientBus:
    operator = _client(port, *_credentials(secrets, "operator"))
    bus = wait_for(lambda: _opened(operator), 60, "the operator's session with the router", interval=0.5)
    bus.subscribe("clarke/demo/**")
    return bus


def _first_frame(bus: ClientBus) -> None:
    wait_for(lambda: (s := bus.stats("demo", "bridge")) and s["detail"].get("frames_sent", 0) > 0 and s,
             120, "the bridge's first command frame")


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    _require_docker()
    secrets = _make_secrets(tmp_path_factory.mktemp("secrets"))
    port = free_port()
    compose = Compose(port, secrets)
    bus = None
    try:
        t_up = time.monotonic()
        compose("up", "-d")
        bus = _operator_bus(port, secrets)
        _first_frame(bus)
        bus.time_to_first_frame_s = time.monotonic() - t_up
        yield compose, bus, port, secrets
    finally:
        _save_logs(compose, "compose-secure.log")
        if bus is not None:
            bus.close()
        compose("down", "-v", "--timeout", "5", check=False)
        _chown(secrets, PRIVATE, os.getuid(), os.getgid())   # so that the temporary folder can be removed


def _opened(conf: zenoh.Config) -> ClientBus | None:
    try:
        return ClientBus(conf)
    except zenoh.ZError:
        return None


def _goto_replies(session: zenoh.Session, goals, timeout: float = 3.0) -> list[dict]:
    request = msgpack.packb({"v": 1, "goals": clarke_goals(goals)})
    return [msgpack.unpackb(r.ok.payload.to_bytes()) for r in
            session.get(keys.planner_request_key("demo"), payload=request, timeout=timeout) if r.ok is not None]


def test_two_machines_robot_pc_and_workstation_routers_linked_over_mutual_tls(tmp_path):
    """The two-machine recipe of compose.secure-ops.yaml on loopback: the robot PC project (router with a TLS
    listener, bridge, controller) and the workstation project (router linking to it, recorder, trajectory,
    planner) on separate ports; the operator at the workstation's router moves the robot's four segments.

    First in the file: it runs and is torn down before the module's one-host system comes up.
    """
    _require_docker()
    secrets = _make_secrets(tmp_path / "secrets")
    link = f"tls/127.0.0.1:{free_port()}"
    robot = Compose(free_port(), secrets, project="clarkesecrobot", CLARKE_LINK_LISTEN=link)
    ops = Compose(free_port(), secrets, files=("compose.secure.yaml", "compose.secure-ops.yaml"),
                  project="clarkesecops", CLARKE_ZENOH_ROUTER_CONNECT=link)
    bus = None
    try:
        t_up = time.monotonic()
        robot("up", "-d", "router", "bridge", "controller")
        ops("up", "-d", "router", "recorder", "trajectory", "planner")
        bus = _operator_bus(int(ops.env["CLARKE_ZENOH_PORT"]), secrets)
        _first_frame(bus)             # the robot PC's bridge, seen through the workstation's router
        print(f"two projects up -> first command frame at the workstation: {time.monotonic() - t_up:.1f} s")
        reply = wait_for(lambda: (r := _goto_replies(bus.session, GOALS)) and r[0], 30, "the planner's reply",
                         interval=0.2)
        assert reply["ok"], reply
        wait_for(lambda: at_goals(bus, GOALS), reply["duration"] + 15, "all segments at their goals", interval=0.1)
        print(f"two projects up -> all four segments at their goals: {time.monotonic() - t_up:.1f} s")
        assert wait_for(lambda: _healthy(robot, 3) and _healthy(ops, 4), 90, "healthy containers", interval=2)
        print(f"two projects up -> all 7 containers healthy: {time.monotonic() - t_up:.1f} s")
    finally:
        if bus is not None:
            bus.close()
        for compose, name in ((ops, "compose-secure-ops.log"), (robot, "compose-secure-robot.log")):
            _save_logs(compose, name)
            compose("down", "-v", "--timeout", "5", check=False)
        _chown(secrets, PRIVATE, os.getuid(), os.getgid())


def test_the_operators_goto_moves_all_four_segments_to_their_goals(system):
    """As the operator (its own user and password), a goto is answered; all four segments reach the goals."""
    _, bus, _, _ = system
    print(f"compose up -> first command frame: {bus.time_to_first_frame_s:.1f} s")
    t0 = time.monotonic()
    reply = wait_for(lambda: (r := _goto_replies(bus.session, GOALS)) and r[0], 30, "the planner's reply", interval=0.2)
    assert reply["ok"], reply
    wait_for(lambda: at_goals(bus, GOALS), reply["duration"] + 15, "all segments at their goals", interval=0.1)
    print(f"goto -> all four segments at their goals: {time.monotonic() - t0:.1f} s (motion {reply['duration']:.1f} s)")


def test_a_client_without_credentials_or_with_a_wrong_password_is_refused(system):
    """The router lets no one in without a user and password of its dictionary."""
    _, _, port, secrets = system
    user, password = _credentials(secrets, "operator")
    assert opens(_client(port, user, password)), "the operator itself must get in"
    assert not opens(_client(port)), "a client without credentials got in"
    assert not opens(_client(port, user, password + "x")), "a wrong password got in"
    assert not opens(_client(port, "mallory", password)), "an unknown user got in"


def test_the_viewers_goto_gets_no_reply(system):
    """The viewer may read but not ask: the router drops its goto query, which the operator's gets answered."""
    _, bus, port, secrets = system
    with zenoh.open(_client(port, *_credentials(secrets, "viewer"))) as viewer:
        assert _goto_replies(viewer, GOALS, timeout=2.0) == []
    assert _goto_replies(bus.session, GOALS), "the operator's goto, sent right after, was answered"


def test_each_container_holds_only_its_own_secrets_readable_by_its_user_alone(system):
    """/run/secrets holds the service's own credentials only (the router also the dictionary, its host certificate
    and key), bind-mounted with the host file's owner and mode: 0600 and uid 10001 as chowned on the host."""
    compose, _, _, _ = system
    seen = {}
    for service in SERVICES:
        out = compose("exec", "-T", service, "sh", "-c", 'cd /run/secrets && stat -c "%n %a %u:%g" *').stdout
        seen[service] = {name: (mode, owner) for name, mode, owner in (line.split() for line in out.splitlines())}
        print(f"{service}: {out.strip()}".replace("\n", "; "))
    for service, files in seen.items():
        assert set(files) == SECRETS[service], service
        for name, (mode, owner) in files.items():
            if name in ("ca", "host_cert", "link_cert"):      # certificates: public, mode 0644 of make_certs
                assert mode == "644", (service, name, mode)
            else:
                assert (mode, owner) == ("600", f"{CONTAINER_UID}:{CONTAINER_UID}"), (service, name, mode, owner)


def test_containers_report_healthy_through_their_liveliness(system):
    """Docker's health check (clarke health with the service's own credentials) turns every container healthy."""
    compose, _, _, _ = system
    t0 = time.monotonic()
    assert wait_for(lambda: _healthy(compose, len(SERVICES)), 90, "healthy containers", interval=2)
    print(f"all {len(SERVICES)} containers healthy {time.monotonic() - t0:.1f} s into this test")
