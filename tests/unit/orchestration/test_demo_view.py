"""orchestration.demo_view: the viewer's port, the refused combinations, the printed connect commands and the wait for a client (issue 27.1)."""

from __future__ import annotations

import shlex
import socket
from pathlib import Path

import pytest

from cli.main import main
from common.errors import ConfigError
from orchestration import demo_view
from orchestration.deploy import HostsPlacement, Placement


@pytest.fixture
def taken():
    """A loopback port something listens on."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_preferred_port_when_free_else_any_free_port_with_a_note(taken):
    free = _free_port()
    assert demo_view.viewer_port("127.0.0.1", None, free) == (free, None)
    assert demo_view.viewer_port("127.0.0.1", None, taken) == (0, f"port {taken} is in use")


def test_a_requested_port_is_used_as_given_and_refused_at_once_when_taken(taken):
    free = _free_port()
    assert demo_view.viewer_port("127.0.0.1", free, 8765) == (free, None)
    assert demo_view.viewer_port("127.0.0.1", 0, 8765) == (0, None)
    with pytest.raises(ConfigError, match=rf"--viewer-port {taken}: 127.0.0.1:{taken} is in use"):
        demo_view.viewer_port("127.0.0.1", taken, 8765)


@pytest.mark.parametrize("argv, message", [
    (["--viewer", "--hosts", "3"], "--viewer needs --hosts 1"),
    (["--viewer-wait", "5"], "--viewer-port and --viewer-wait need --viewer"),
    (["--viewer-port", "9000"], "--viewer-port and --viewer-wait need --viewer"),
    (["--viewer", "--viewer-port", "70000"], "--viewer-port must be a TCP port in [0, 65535], got 70000"),
    (["--viewer", "--viewer-wait", "-1"], "--viewer-wait"),
])
def test_clarke_demo_refuses_a_viewer_option_it_cannot_honour_in_one_line(argv, message, tmp_path, capsys):
    """Checked before any process, namespace or file: exit 2, one line on stderr naming the option, nothing written."""
    out = tmp_path / "out"
    assert main(["demo", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()


def test_the_connect_commands_name_the_demos_router_and_the_robot_file(tmp_path, monkeypatch):
    monkeypatch.chdir(Path(demo_view.__file__).resolve().parents[1])
    monkeypatch.delenv("CLARKE_SECURITY", raising=False)
    lines = demo_view.connect_lines(Placement("tcp/127.0.0.1:40123"), None)
    assert lines == ["CLARKE_ZENOH_CONNECT=tcp/127.0.0.1:40123 bin/clarke status",
                     "CLARKE_ZENOH_CONNECT=tcp/127.0.0.1:40123 bin/clarke run viewer"]
    robot = tmp_path / "my robot.toml"
    words = shlex.split(demo_view.connect_lines(Placement("tcp/127.0.0.1:40123"), str(robot))[0])
    assert words == ["CLARKE_ZENOH_CONNECT=tcp/127.0.0.1:40123", f"CLARKE_ROBOT_FILE={robot}", "bin/clarke", "status"]


def test_under_security_the_commands_carry_the_viewer_roles_credentials_only(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)      # outside the checkout: bin/clarke by its full path
    words = shlex.split(demo_view.connect_lines(Placement("tcp/127.0.0.1:40123", tmp_path / "sec"), None)[0])
    assert words[:3] == ["CLARKE_ZENOH_CONNECT=tcp/127.0.0.1:40123", "CLARKE_SECURITY=on",
                         f"CLARKE_SECURITY_CREDENTIALS_FILE={tmp_path / 'sec' / 'users' / 'viewer.cred'}"]
    assert words[3:] == [str(Path(demo_view.__file__).resolve().parents[1] / "bin" / "clarke"), "status"]
    assert not any("KEY" in w or "CERT" in w for w in words)


def test_on_three_hosts_the_commands_enter_the_view_host_and_pass_the_settings_through_env(monkeypatch):
    class Net:   # the two methods of testbed.hosts.Hosts the placement uses
        def address(self, host):
            return {"robot": "10.213.7.2", "ops": "10.213.7.3", "view": "10.213.7.4"}[host]

        def cmd(self, host, argv):
            return ["ip", "netns", "exec", f"clk1-{host}", *argv]

    monkeypatch.setattr(demo_view, "clarke_command", lambda: "clarke")
    words = shlex.split(demo_view.connect_lines(HostsPlacement(Net()), None)[1])
    assert words == ["ip", "netns", "exec", "clk1-view", "env", "CLARKE_ZENOH_CONNECT=tcp/10.213.7.3:7448",
                     "CLARKE_ZENOH_MODE=client", "clarke", "run", "viewer"]


class _Watch(demo_view.ViewerWatch):
    def __init__(self, looks):
        self.looks = iter(looks)

    def stats(self):
        return next(self.looks)


def test_the_wait_for_a_client_reads_the_viewers_client_count(monkeypatch):
    monkeypatch.setattr(demo_view, "POLL_S", 0.0)
    checks = []
    watch = _Watch([{}, {"events": {}}, {"events": {"client_connected": 1}}])
    assert watch.wait_client(5.0, lambda: checks.append(1)) is not None and len(checks) == 3
    assert _Watch([{"events": {}}] * 1000).wait_client(0.05, lambda: None) is None


def test_the_url_of_a_viewer_on_any_free_port_is_the_one_its_stats_publish(monkeypatch):
    monkeypatch.setattr(demo_view, "POLL_S", 0.0)
    assert _Watch([]).url("127.0.0.1", 8765, 1.0, lambda: None) == "ws://127.0.0.1:8765"
    watch = _Watch([{}, {"detail": {"url": "ws://127.0.0.1:41234"}}])
    assert watch.url("127.0.0.1", 0, 5.0, lambda: None) == "ws://127.0.0.1:41234"
