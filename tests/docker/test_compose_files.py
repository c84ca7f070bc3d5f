"""Which secret files each container of the secured compose system gets, from the resolved compose files.

``docker compose config`` resolves docker/compose.secure.yaml (one host, or the robot PC) and
the workstation's overlay (compose.secure-ops.yaml on top) as Compose itself would run them.
Every service then gets only its own role's credentials and no certificate or key; the router
alone gets the users' dictionary, the CA and its host's router certificates (listen and link
pairs); no container has the secrets folder bind-mounted. The running containers' /run/secrets
are checked in ``test_compose_secure.py``; this test needs only the Compose CLI, no engine.
Without Compose v2 it skips, unless ``CLARKE_REQUIRE_DOCKER=1``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from zenoh_harness import ROOT

pytestmark = pytest.mark.docker
SECRETS_DIR = Path("/nonexistent/clarke-secrets")   # resolved, never read


def _config(*files: str, **env) -> dict:
    if shutil.which("docker") is None or subprocess.run(["docker", "compose", "version"], capture_output=True,
                                                        timeout=30).returncode != 0:
        if os.environ.get("CLARKE_REQUIRE_DOCKER") == "1":
            pytest.fail("CLARKE_REQUIRE_DOCKER=1 but docker compose (v2) is not installed", pytrace=False)
        pytest.skip("docker compose (v2) is not installed")
    argv = ["docker", "compose", *[a for f in files for a in ("-f", str(ROOT / "docker" / f))], "config",
            "--format", "json"]
    done = subprocess.run(argv, env=dict(os.environ, CLARKE_SECRETS_DIR=str(SECRETS_DIR), **env),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _files(config: dict) -> dict[str, set[str]]:
    """Each service's secret files, relative to the secrets folder."""
    out = {}
    for name, service in config["services"].items():
        sources = [s["source"] if isinstance(s, dict) else s for s in service.get("secrets", [])]
        out[name] = {str(Path(config["secrets"][s]["file"]).relative_to(SECRETS_DIR)) for s in sources}
    return out


def _router(host: str) -> set[str]:
    return {"users/dictionary.txt", "users/router.cred", "ca.pem", f"{host}.pem", f"{host}.key", f"{host}.link.pem",
            f"{host}.link.key"}


@pytest.mark.parametrize("files, host, env", [
    (("compose.secure.yaml",), "robot", {}),
    (("compose.secure.yaml", "compose.secure-ops.yaml"), "ops", {"CLARKE_ZENOH_ROUTER_CONNECT": "tls/127.0.0.1:7448"}),
])
def test_services_get_their_own_credentials_only_and_no_router_key(files, host, env):
    """The router gets its host's router certificates and keys; every other service its .cred file and nothing else."""
    config = _config(*files, **env)
    files_of = _files(config)
    assert files_of.pop("router") == _router(host)
    assert files_of, "no services besides the router"
    for service, got in files_of.items():
        assert got == {f"users/{service}.cred"}, service
        assert not any(f.endswith((".key", ".pem")) for f in got), service
    for name, service in config["services"].items():
        for volume in service.get("volumes", []):
            source = volume.get("source", "") if isinstance(volume, dict) else str(volume)
            assert str(SECRETS_DIR) not in source, (name, volume)
        mounted = {f"/run/secrets/{s['source'] if isinstance(s, dict) else s}" for s in service.get("secrets", [])}
        for var, value in (service.get("environment") or {}).items():
            if var.startswith("CLARKE_SECURITY_") and var.endswith("_FILE"):
                assert value in mounted, (name, var, value)
