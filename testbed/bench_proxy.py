"""The figures of :mod:`testbed.delay_proxy`'s docstring: what the proxy itself adds.

``python -c "from testbed.bench_proxy import measure_overhead; print(measure_overhead())"`` runs the
proxy as a process of its own at delay 0 and compares round trips through it with direct ones.
"""

from __future__ import annotations

from __future__ import annotations
import os
import socket
import subprocess
import sys
import threading
import time


def _cpu_s(pid: int) -> float:
    """User + system CPU time of a process [s] (Linux /proc)."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _serve_forever(handler) -> tuple[socket.socket, int]:
    server = socket.create_server(("127.0.0.1", 0))

    def accept_loop():
        """Accept control connections and answer their commands."""
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            threading.Thread(target=handler, args=(conn,), daemon=True).start()

    threading.Thread(target=accept_loop, daemon=True).start()
    return server, server.getsockname()[1]


def _echo(conn: socket.socket) -> None:
    with conn:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        while data := conn.recv(65536):
            conn.sendall(data)


def _sink(conn: socket.socket) -> None:
    with conn:
        while conn.recv(1 << 20):
            pass


def _round_trips(port: int, rounds: int, size: int = 64) -> list[float]:
    with socket.create_connection(("127.0.0.1", port)) as sock:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        payload, times = b"x" * size, []
        for _ in range(rounds + 20):
            t = time.perf_counter()
            sock.sendall(payload)
            got = 0
            while got < size:
                got += len(sock.recv(size - got))
            times.append(time.perf_counter() - t)
    return sorted(times[20:])  # the first round trips warm up both ends


def measure_overhead(rounds: int = 1000, megabytes: int = 200) -> dict:
    """The docstring's figures: round-trip latency direct vs through the proxy, CPU per MB.

    Runs the proxy as its own process at delay 0 (so it does not share this interpreter's
    GIL with the echo server and the client) in front of an echo server and a sink.
    ``python -c "from testbed.bench_proxy import measure_overhead as m; print(m())"``.
    """
    def start_proxy(upstream_port: int) -> tuple[subprocess.Popen, int]:
        """Start the proxy of the measurement in a process of its own."""
        proc = subprocess.Popen([sys.executable, "-m", "testbed.delay_proxy", "--listen", "127.0.0.1:0",
                                 "--upstream", f"127.0.0.1:{upstream_port}"],
                                stdout=subprocess.PIPE, text=True)
        return proc, int(proc.stdout.readline().split(" -> ")[0].rsplit(":", 1)[1])

    echo_server, echo_port = _serve_forever(_echo)
    sink_server, sink_port = _serve_forever(_sink)
    procs = []
    try:
        direct = _round_trips(echo_port, rounds)
        proc, port = start_proxy(echo_port)
        procs.append(proc)
        proxied = _round_trips(port, rounds)
        proc, port = start_proxy(sink_port)
        procs.append(proc)
        block = b"\0" * (1 << 20)
        with socket.create_connection(("127.0.0.1", port)) as sock:
            sock.sendall(block)  # warm up
            cpu0, t0 = _cpu_s(proc.pid), time.perf_counter()
            for _ in range(megabytes):
                sock.sendall(block)
            sock.shutdown(socket.SHUT_WR)
            sock.recv(1)  # the proxy closes after the sink's side has closed: all bytes forwarded
            cpu1, t1 = _cpu_s(proc.pid), time.perf_counter()
    finally:
        for proc in procs:
            proc.terminate()
            proc.wait()
        echo_server.close()
        sink_server.close()

    def pct(values, q):
        """A percentile of a list of seconds, in microseconds."""
        return round(values[min(len(values) - 1, int(q * len(values)))] * 1e6, 1)

    return {"direct_p50_us": pct(direct, 0.5), "direct_p99_us": pct(direct, 0.99),
            "proxy_p50_us": pct(proxied, 0.5), "proxy_p99_us": pct(proxied, 0.99),
            "cpu_ms_per_mb": round((cpu1 - cpu0) / megabytes * 1e3, 2),
            "bulk_mb_per_s": round(megabytes / (t1 - t0), 1)}
