"""The fault-injection TCP proxy (testbed/delay_proxy.py), on 127.0.0.1 only.

Every test puts a threaded echo server behind a proxy on ephemeral loopback ports. Timing
bounds are loose on the late side (the proxy, the echo server and the client share one
interpreter here) and tight on the early side: a delayed byte must never arrive early.
"""

import random
import select
import signal
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from common.errors import ValidationError
from testbed.delay_proxy import DelayProxy, control

HOST = "127.0.0.1"
REPO = Path(__file__).resolve().parents[3]


class _EchoServer:
    """Echoes every connection on its own thread; counts the connections it accepted."""

    def __init__(self):
        self.sock = socket.create_server((HOST, 0))
        self.port = self.sock.getsockname()[1]
        self.accepted = 0
        self.conns = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.accepted += 1
            self.conns.append(conn)
            threading.Thread(target=self._echo, args=(conn,), daemon=True).start()

    @staticmethod
    def _echo(conn):
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            while data := conn.recv(65536):
                conn.sendall(data)
        except OSError:
            pass
        finally:
            conn.close()

    def close(self):
        self.sock.close()
        for conn in self.conns:
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


@pytest.fixture
def echo():
    server = _EchoServer()
    yield server
    server.close()


@pytest.fixture
def make_proxy(echo):
    proxies = []

    def make(**kw):
        kw.setdefault("upstream", (HOST, echo.port))
        proxy = DelayProxy((HOST, 0), **kw).start()
        proxies.append(proxy)
        return proxy

    yield make
    for proxy in proxies:
        proxy.stop()


def _connect(port: int, timeout: float = 5.0) -> socket.socket:
    sock = socket.create_connection((HOST, port), timeout=timeout)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def _recv_exactly(sock: socket.socket, n: int) -> bytes:
    parts, got = [], 0
    while got < n:
        part = sock.recv(min(n - got, 1 << 20))
        assert part, f"connection closed after {got} of {n} bytes"
        parts.append(part)
        got += len(part)
    return b"".join(parts)


def _round_trip_ms(sock: socket.socket, payload: bytes = b"p" * 64) -> float:
    t = time.perf_counter()
    sock.sendall(payload)
    assert _recv_exactly(sock, len(payload)) == payload
    return (time.perf_counter() - t) * 1e3


def _closed_by_peer(sock: socket.socket, timeout: float = 2.0) -> bool:
    """True once the peer has closed (FIN or RST) within ``timeout``."""
    sock.settimeout(timeout)
    try:
        return sock.recv(1) == b""
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


def _wait_for(predicate, timeout: float = 2.0):
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.005)
    return value


# --- delay, jitter, order --------------------------------------------------------------------

def test_delay_20ms_adds_two_delays_per_round_trip(make_proxy):
    """Each direction holds a chunk 20 ms: a round trip takes 40 ms, never less, a little more."""
    proxy = make_proxy(delay_ms=20)
    with _connect(proxy.listen_address[1]) as sock:
        _round_trip_ms(sock)
        trips = [_round_trip_ms(sock) for _ in range(10)]
    assert min(trips) >= 40.0
    assert statistics.median(trips) < 40.0 + 10.0, trips


def test_jitter_spreads_round_trips_within_its_bounds(make_proxy):
    """delay 20 +/- 10 ms per direction: round trips lie in [20, 60] ms (+ slack) and do spread."""
    proxy = make_proxy(delay_ms=20, jitter_ms=10, seed=3)
    with _connect(proxy.listen_address[1]) as sock:
        trips = [_round_trip_ms(sock) for _ in range(25)]
    assert min(trips) >= 20.0
    assert max(trips) < 60.0 + 15.0, trips
    assert max(trips) - min(trips) > 8.0, trips


def test_one_megabyte_with_jitter_arrives_complete_and_in_order(make_proxy):
    """Chunks 1 ms apart with jitter 0-10 ms would overtake each other; the stream must not."""
    proxy = make_proxy(delay_ms=5, jitter_ms=5, seed=1)
    payload = random.Random(7).randbytes(1 << 20)
    piece = 4096
    with _connect(proxy.listen_address[1]) as sock:
        def send():
            for i in range(0, len(payload), piece):
                sock.sendall(payload[i:i + piece])
                time.sleep(0.001)

        sender = threading.Thread(target=send)
        sender.start()
        got = _recv_exactly(sock, len(payload))
        sender.join()
    assert got == payload
    stats = proxy.stats()
    assert stats["bytes_to_upstream"] == stats["bytes_from_upstream"] == len(payload)
    # Order is kept by releasing a chunk no earlier than its predecessor, which was due at most
    # delay + jitter after its own read: so no chunk waits longer than that (+ loop slack).
    assert stats["max_queued_delay_ms"] < 10.0 + 25.0
    assert stats["max_queued_delay_ms"] > 5.0


def test_end_of_stream_follows_the_data(make_proxy):
    """A half close (FIN) crosses the proxy behind the bytes before it; the echo's FIN comes back."""
    proxy = make_proxy(delay_ms=10)
    with _connect(proxy.listen_address[1]) as sock:
        sock.sendall(b"last words")
        sock.shutdown(socket.SHUT_WR)
        received = b""
        while part := sock.recv(100):
            received += part
    assert received == b"last words"
    _wait_for(lambda: proxy.stats()["connections_open"] == 0)


def test_delay_changes_at_runtime(make_proxy):
    """set() applies to chunks read afterwards."""
    proxy = make_proxy()
    with _connect(proxy.listen_address[1]) as sock:
        assert _round_trip_ms(sock) < 20.0
        assert proxy.set(delay_ms=15)["delay_ms"] == 15.0
        assert _round_trip_ms(sock) >= 30.0
        proxy.set(delay_ms=0)
        assert _round_trip_ms(sock) < 20.0


# --- blackhole and reset ---------------------------------------------------------------------

def test_blackhole_holds_bytes_and_releases_them_in_order_at_the_heal(make_proxy, echo):
    """During the partition nothing arrives and nothing is lost; a new connection waits too."""
    proxy = make_proxy()
    first = _connect(proxy.listen_address[1])
    assert _round_trip_ms(first) < 50.0
    proxy.set(blackhole=True)
    for word in (b"one ", b"two ", b"three"):
        first.sendall(word)
        time.sleep(0.01)
    second = _connect(proxy.listen_address[1])  # accepted here, dialled upstream only at the heal
    second.sendall(b"late")
    first.settimeout(0.3)
    with pytest.raises(TimeoutError):
        first.recv(100)
    assert _wait_for(lambda: proxy.stats()["queued_bytes"] == len(b"one two three"))
    assert echo.accepted == 1
    assert proxy.stats()["blackhole"] is True

    proxy.set(blackhole=False)
    first.settimeout(5)
    assert _recv_exactly(first, 13) == b"one two three"
    assert _recv_exactly(second, 4) == b"late"
    assert echo.accepted == 2
    first.close()
    second.close()


def test_blackhole_stops_reading_once_its_queue_is_full(make_proxy):
    """Held bytes are bounded: past max_queued_bytes the sender's socket buffers fill instead."""
    cap = 64 * 1024
    proxy = make_proxy(max_queued_bytes=cap)
    payload = random.Random(2).randbytes(4 << 20)
    with _connect(proxy.listen_address[1], timeout=10) as sock:
        _round_trip_ms(sock)  # connected upstream (a connection opened in a partition is not read)
        proxy.set(blackhole=True)
        sender = threading.Thread(target=sock.sendall, args=(payload,))
        sender.start()
        time.sleep(0.3)
        held = proxy.stats()["queued_bytes"]
        assert cap <= held < cap + 512 * 1024  # one read past the cap at most
        assert sender.is_alive()  # blocked: the partition pushes back on the sender
        proxy.set(blackhole=False)
        assert _recv_exactly(sock, len(payload)) == payload
        sender.join()


def test_reset_closes_open_connections_and_new_ones_work(make_proxy):
    proxy = make_proxy(delay_ms=1)
    with _connect(proxy.listen_address[1]) as sock:
        _round_trip_ms(sock)
        state = proxy.reset()
        assert state["resets"] == 1
        assert state["connections_open"] == 0
        assert _closed_by_peer(sock)
    with _connect(proxy.listen_address[1]) as sock:
        assert _round_trip_ms(sock) < 50.0
    assert proxy.stats()["connections_total"] == 2


def test_a_client_reset_reaches_the_upstream_behind_its_bytes(make_proxy):
    """An abortive close (RST) travels the delayed queue too: the upstream reads the data, then the reset."""
    outcome = {}
    with socket.create_server((HOST, 0)) as upstream:
        def record():
            conn, _ = upstream.accept()
            data = b""
            with conn:
                try:
                    while part := conn.recv(4096):
                        data += part
                    outcome["end"] = "fin"
                except ConnectionResetError:
                    outcome["end"] = "rst"
            outcome["data"] = data

        reader = threading.Thread(target=record)
        reader.start()
        proxy = make_proxy(upstream=(HOST, upstream.getsockname()[1]), delay_ms=30)
        sock = _connect(proxy.listen_address[1])
        _wait_for(lambda: proxy.stats()["connections_open"] == 1)
        time.sleep(0.05)  # the upstream is dialled
        sock.sendall(b"before the crash")
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        sock.close()
        reader.join(timeout=5)
    assert outcome == {"end": "rst", "data": b"before the crash"}
    _wait_for(lambda: proxy.stats()["connections_open"] == 0)


def test_unreachable_upstream_resets_the_client(make_proxy):
    with socket.socket() as unused:
        unused.bind((HOST, 0))
        dead_port = unused.getsockname()[1]  # bound, not listening: connections are refused
        proxy = make_proxy(upstream=(HOST, dead_port))
        try:
            sock = _connect(proxy.listen_address[1])
        except ConnectionResetError:
            pass  # the reset came before connect() returned: on a loaded machine that happens (CI)
        else:
            with sock:
                assert _closed_by_peer(sock)
    assert proxy.stats()["upstream_failures"] == 1


# --- control port ----------------------------------------------------------------------------

def test_control_port_reports_counts_and_applies_settings(make_proxy):
    proxy = make_proxy(control=(HOST, 0))
    host, port = proxy.control_address
    with _connect(proxy.listen_address[1]) as sock:
        _round_trip_ms(sock, b"x" * 1000)
        stats = control(host, port, stats=True)
        assert stats["ok"] is True
        assert stats["connections_total"] == stats["connections_open"] == 1
        assert stats["bytes_to_upstream"] == stats["bytes_from_upstream"] == 1000
        assert stats["delay_ms"] == 0.0 and stats["blackhole"] is False
        reply = control(host, port, delay_ms=3, jitter_ms=1)
        assert (reply["delay_ms"], reply["jitter_ms"]) == (3.0, 1.0)
        assert _round_trip_ms(sock) >= 4.0  # two passes, each at least 3 - 1 ms
        assert control(host, port, blackhole=True)["blackhole"] is True
        assert control(host, port, blackhole=False)["blackhole"] is False
        assert control(host, port, reset=True)["resets"] == 1
        assert _closed_by_peer(sock)


@pytest.mark.parametrize("cmd, fragment", [
    ({"delay_ms": -1}, "delay_ms"),
    ({"jitter_ms": "2"}, "jitter_ms"),
    ({"delay_ms": 5, "blackhole": "yes"}, "blackhole"),
    ({"delay_ms": 5, "delay": 2}, "unknown"),
])
def test_control_rejects_bad_commands_without_applying_any_key(make_proxy, cmd, fragment):
    proxy = make_proxy(control=(HOST, 0), delay_ms=1)
    with pytest.raises(ValidationError, match=fragment):
        control(*proxy.control_address, **cmd)
    assert proxy.stats()["delay_ms"] == 1.0


def test_control_connection_survives_a_malformed_line(make_proxy):
    proxy = make_proxy(control=(HOST, 0))
    with socket.create_connection(proxy.control_address, timeout=5) as sock:
        lines = sock.makefile("rb")
        sock.sendall(b"not json\n")
        assert b'"ok": false' in lines.readline()
        sock.sendall(b'{"stats": true}\n')
        assert b'"ok": true' in lines.readline()


def test_in_process_errors_are_clear(echo):
    with pytest.raises(ValidationError, match="jitter_ms"):
        DelayProxy((HOST, 0), (HOST, echo.port), jitter_ms=float("nan"))
    with pytest.raises(ValidationError, match="control"):
        DelayProxy((HOST, 0), (HOST, echo.port), control=("192.0.2.1", 0))  # refused before binding
    with socket.create_server((HOST, 0)) as busy:
        with pytest.raises(OSError):
            DelayProxy((HOST, busy.getsockname()[1]), (HOST, echo.port)).start()


# --- as a process ----------------------------------------------------------------------------

def _run(*args: str, timeout: float = 10) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "testbed.delay_proxy", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("args, names", [
    (["--listen", "localhost", "--upstream", "127.0.0.1:9"], "--listen"),
    (["--listen", "127.0.0.1:0", "--upstream", "127.0.0.1:99999"], "--upstream"),
    (["--listen", "127.0.0.1:0", "--upstream", "127.0.0.1:0"], "--upstream"),
    (["--listen", "127.0.0.1:0"], "--upstream"),
    (["--listen", "127.0.0.1:0", "--upstream", "127.0.0.1:9", "--delay-ms", "-1"], "--delay-ms"),
    (["--listen", "127.0.0.1:0", "--upstream", "127.0.0.1:9", "--jitter-ms", "abc"], "--jitter-ms"),
    (["--listen", "127.0.0.1:0", "--upstream", "127.0.0.1:9", "--control", "127.0.0.1:x"], "--control"),
    (["--listen", "127.0.0.1:0", "--upstream", "127.0.0.1:9", "--control", "192.0.2.1:5"], "--control"),
])
def test_bad_arguments_exit_2_naming_the_argument(args, names):
    result = _run(*args)
    assert result.returncode == 2
    assert names in result.stderr, result.stderr
    assert result.stdout == ""


def test_address_in_use_exits_1_with_a_message():
    with socket.create_server((HOST, 0)) as busy:
        result = _run("--listen", f"{HOST}:{busy.getsockname()[1]}", "--upstream", f"{HOST}:9")
    assert result.returncode == 1
    assert "cannot listen on" in result.stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_process_serves_then_exits_cleanly_on_signal(echo, sig):
    proc = subprocess.Popen([sys.executable, "-m", "testbed.delay_proxy", "--listen", f"{HOST}:0",
                             "--upstream", f"{HOST}:{echo.port}", "--control", f"{HOST}:0", "--delay-ms", "2"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert select.select([proc.stdout], [], [], 10)[0], "no ready line"
        line = proc.stdout.readline()
        assert line.startswith("delay proxy listening on 127.0.0.1:"), line
        listen_port = int(line.split(" -> ")[0].rsplit(":", 1)[1])
        control_port = int(line.rsplit(":", 1)[1].rstrip(")\n"))
        assert f"-> 127.0.0.1:{echo.port}" in line
        with _connect(listen_port) as sock:
            assert _round_trip_ms(sock) >= 4.0
            assert control(HOST, control_port, stats=True)["connections_open"] == 1
            t = time.monotonic()
            proc.send_signal(sig)
            assert proc.wait(timeout=2) == 0
            assert time.monotonic() - t < 2.0
            assert _closed_by_peer(sock)
        assert proc.stderr.read() == ""
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()

