"""The security profile from the command line: `clarke certs`, and services that refuse to start on bad secrets."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def clarke(*args, env=None, timeout=60):
    return subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, **(env or {})})


@pytest.fixture(scope="module")
def secrets(tmp_path_factory):
    out = tmp_path_factory.mktemp("certs") / "secrets"
    done = clarke("certs", "--out", str(out), "--host", "robot=10.1.2.3", "--host", "ops")
    assert done.returncode == 0, done.stderr
    return out, done.stdout


def test_certs_writes_a_ca_host_certificates_and_private_credentials(secrets):
    out, stdout = secrets
    assert "robot, ops" in stdout
    for name in ("ca.pem", "robot.pem", "ops.pem", "robot.link.pem", "ops.link.pem", "clients/view.pem"):
        assert (out / name).stat().st_size > 300
    for private in ["ca.key", "robot.key", "ops.key", "robot.link.key", "ops.link.key", "clients/view.key",
                    "users/dictionary.txt", "users/controller.cred"]:
        assert stat.S_IMODE((out / private).stat().st_mode) == 0o600, private
    again = clarke("certs", "--out", str(out))
    assert again.returncode == 2 and "overwrite" in again.stderr


def test_print_acl_is_the_generated_table(secrets):
    done = clarke("certs", "--print-acl", "demo", "--router", "robot")
    assert done.returncode == 0
    table = json.loads(done.stdout)
    assert table["default_permission"] == "deny" and {"id": "router-dialled", "cert_common_names": ["robot"]} in table["subjects"]
    assert {"id": "router-dialling", "cert_common_names": ["robot.router-link"], "usernames": ["router"]} in table["subjects"]


@pytest.mark.parametrize("case", ["loose_mode", "no_credentials", "wrong_role", "no_dictionary"])
def test_a_service_refuses_to_start_on_bad_secrets(secrets, tmp_path, case):
    """Exit 2 with one line naming the file or setting, before any connection is tried."""
    out, _ = secrets
    env = {"CLARKE_SECURITY": "on", "CLARKE_ZENOH_CONNECT": "tcp/127.0.0.1:9"}
    service, expect = "controller", ""
    if case == "loose_mode":
        loose = tmp_path / "controller.cred"
        loose.write_text((out / "users/controller.cred").read_text())
        os.chmod(loose, 0o640)
        env["CLARKE_SECURITY_CREDENTIALS_FILE"] = str(loose)
        expect = f"chmod 600 {loose}"
    elif case == "no_credentials":
        expect = "controller needs security_credentials_file"
    elif case == "wrong_role":
        env["CLARKE_SECURITY_CREDENTIALS_FILE"] = str(out / "users/bridge.cred")
        expect = "runs as role 'controller'"
    else:
        service, expect = "router", "the router needs security_dictionary_file"
    done = clarke("run", service, env=env)
    assert done.returncode == 2, (done.stdout, done.stderr)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and expect in lines[0], done.stderr


def test_demo_on_three_hosts_needs_root(tmp_path):
    """Without root, `clarke demo --hosts 3` fails at once with one line saying so."""
    if os.geteuid() != 0:
        done = clarke("demo", "--out", str(tmp_path), "--hosts", "3")
    else:   # as nobody (the checkout and its venv are readable by all)
        done = subprocess.run(["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", sys.executable, "-m",
                               "cli.main", "demo", "--out", str(tmp_path / "d"), "--hosts", "3"], cwd=ROOT,
                              capture_output=True, text=True, timeout=60,
                              env={**os.environ, "HOME": "/tmp", "MPLCONFIGDIR": "/tmp"})
    assert done.returncode == 2, (done.stdout, done.stderr)
    assert "needs root" in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
