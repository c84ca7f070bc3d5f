"""A TCP proxy that delays, jitters, holds and resets a link: fault injection without netem.

The kernels the tests run on have no ``sch_netem``, so a Zenoh router-to-router link cannot
be given latency or a partition at the IP layer. This proxy sits on the link instead: the
connecting router dials the proxy, the proxy dials the other router, and every byte goes
through unchanged (TLS included: nothing is parsed, the proxy only sees chunks of a stream).

What it models, per direction of each connection:

* **delay and jitter**: a chunk read at ``t_read`` is written to the other side at
  ``t_read + delay + u`` with ``u`` uniform in ``[-jitter, +jitter]`` (the sum clipped at 0),
  but never before the chunk read before it, so a stream never reorders (TCP would not
  either: a late segment holds back the ones behind it). End of stream (FIN) and a reset
  (RST) from one end travel the same queue, behind the data sent before them.
* **blackhole**: a partition on a TCP link. The bytes read are held, neither forwarded nor
  dropped, as a sender's kernel keeps unacknowledged segments and retransmits them; at the
  heal they go out in order, one ``delay`` after the heal. A connection opened during a
  partition is accepted locally (the listener is on this host) but dialled upstream only at
  the heal, like a SYN that gets through only then. Once ``max_queued_bytes`` are held in one
  direction the proxy stops reading that socket, so the sender's buffers fill and its writes
  block, as they would behind a real partition (and behind a long delay at high rate: the
  rate through one direction is at most ``max_queued_bytes / delay``).
* **reset**: every open connection is aborted with RST on both ends (``SO_LINGER`` 0), a
  link reset. New connections are accepted afterwards.

Not modelled: loss (TCP hides it as delay), bandwidth limits, and the delay of the TCP
handshake itself (the upstream is dialled at once; only bytes are delayed).

Control: newline-delimited JSON on a control port, one reply line per command (see
:func:`control`); commands may combine keys and are validated before any of them applies:
``{"delay_ms": 2, "jitter_ms": 1}``, ``{"blackhole": true}``, ``{"reset": true}``,
``{"stats": true}``. Every reply is ``{"ok": true, ...}`` with the settings and counters
after the command (:meth:`_Proxy.state`), or ``{"ok": false, "error": "..."}``. The control
port has no authentication; it must be on a loopback address or the listen host.

Process: ``python -m offline.delay_proxy --listen HOST:PORT --upstream HOST:PORT
[--control HOST:PORT] [--delay-ms D] [--jitter-ms J] [--seed N]`` prints one line
``delay proxy listening on HOST:PORT -> HOST:PORT ...`` (with the ports bound, so port 0
works) and runs until SIGTERM or SIGINT. In-process: :class:`DelayProxy` runs the same event
loop in a daemon thread. One asyncio loop serves every connection; a direction is a queue
and at most one timer, never a thread.

Measured (:func:`measure_overhead`, the proxy as its own process at delay 0; loopback, 2
vCPUs shared with other engineers' runs (load average 1-3), Linux 6.18, CPython 3.11; the
ranges are over 8 runs):

* 64-byte round trips (1000 after 20 warm-up): direct p50 18-32 us, through the proxy p50
  143-181 us, so the proxy adds about 125-160 us per round trip (two passes) at the median.
  p99: direct 34-130 us, through the proxy 240-320 us on a quiet host and 0.5-1.3 ms with
  the load at 2.5-3 (once 12 ms): the proxy is a Python process waiting for a CPU like any
  other, so its tail follows the host's load;
* release timing: the loop sleeps in whole milliseconds (epoll), so a chunk goes out up to
  ~1 ms after it is due, never before. At ``--delay-ms 20`` (200 round trips, 4 runs) min
  40.4 ms, p50 40.8-40.9 ms, p99 43-45 ms;
* CPU: 0.9-2.5 ms of the proxy's CPU per MB forwarded in bulk, one direction, at 240-900
  MB/s; fewer when it falls behind (its reads then return more bytes per call).
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import json
import math
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import deque

from common.errors import ValidationError

DEFAULT_MAX_QUEUED_BYTES = 4 * 1024 * 1024
UPSTREAM_CONNECT_TIMEOUT_S = 10.0

# Queue entries that end a direction: EOF is a FIN (half close); CLOSE and RST end the
# connection once they are due (the source went away cleanly or with an error).
_EOF = "eof"
_CLOSE = "close"
_RST = "rst"


def _fmt(address: tuple[str, int]) -> str:
    host, port = address[0], address[1]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _abort(transport: asyncio.Transport | None, rst: bool) -> None:
    """Close a transport at once; with ``rst`` the peer sees a reset instead of a FIN."""
    if transport is None or transport.is_closing():
        return
    if rst:
        sock = transport.get_extra_info("socket")
        if sock is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            except OSError:
                pass
    transport.abort()


class _Pipe:
    """One direction of one connection: chunks read from ``src`` waiting for release to ``dst``.

    ``queue`` holds ``(t_read, release, data)``; ``release`` is non-decreasing along it, so
    the head is always the next thing due and one timer (for the head) is enough.
    """

    def __init__(self, proxy: _Proxy, name: str):
        self.proxy = proxy
        self.name = name  # "up" (client -> upstream) or "down"
        self.src: _Side | None = None
        self.dst: _Side | None = None
        self.queue: deque = deque()
        self.queued_bytes = 0
        self.last_release = 0.0
        self.floor = 0.0  # nothing leaves before this (set at a heal: held bytes then cross the link)
        self.timer: asyncio.TimerHandle | None = None
        self.dst_paused = False  # the destination's write buffer is full
        self.src_paused = False  # we stopped reading the source (queue full)
        self.eof_sent = False

    def push(self, data) -> None:
        """Queue one chunk for release at its due time (never before the previous one)."""
        if self.dst.gone:
            return  # nowhere to deliver it any more
        proxy = self.proxy
        now = proxy.loop.time()
        lag = proxy.delay_s + proxy.rng.uniform(-proxy.jitter_s, proxy.jitter_s) if proxy.jitter_s else proxy.delay_s
        release = max(now + max(lag, 0.0), self.last_release)
        self.last_release = release
        self.queue.append((now, release, data))
        if isinstance(data, bytes):
            self.queued_bytes += len(data)
            if self.queued_bytes >= proxy.max_queued_bytes and not self.src_paused:
                self.src_paused = True
                self.src.transport.pause_reading()
        self.schedule()

    def schedule(self) -> None:
        """Arm the timer for the next release."""
        if self.timer is not None or not self.queue or self.proxy.blackhole or self.dst_paused:
            return
        self.timer = self.proxy.loop.call_at(max(self.queue[0][1], self.floor), self.flush)

    def cancel(self) -> None:
        """Drop the timer and everything queued."""
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None

    def drop(self) -> None:
        """The destination is gone: nothing queued can be delivered."""
        self.cancel()
        self.queue.clear()
        self.queued_bytes = 0

    def flush(self) -> None:
        """Write every chunk that is due, as one write; handle an EOF/RST behind them."""
        self.timer = None
        proxy = self.proxy
        if proxy.blackhole or self.dst_paused or self.dst is None or self.dst.transport is None:
            return
        now = proxy.loop.time()
        chunks, end = [], None
        while self.queue and max(self.queue[0][1], self.floor) <= now:
            t_read, _, data = self.queue.popleft()
            if not isinstance(data, bytes):
                end = data
                break
            chunks.append(data)
            proxy.max_queued_delay_s = max(proxy.max_queued_delay_s, now - t_read)
        if chunks:
            blob = b"".join(chunks) if len(chunks) > 1 else chunks[0]
            self.queued_bytes -= len(blob)
            proxy.forwarded[self.name] += len(blob)
            if not self.dst.transport.is_closing():
                self.dst.transport.write(blob)  # may call dst.pause_writing() at once
            if self.src_paused and self.queued_bytes < proxy.max_queued_bytes // 2:
                self.src_paused = False
                if self.src.transport is not None and not self.src.transport.is_closing():
                    self.src.transport.resume_reading()
        if end == _EOF:
            self.eof_sent = True
            if not self.dst.transport.is_closing() and self.dst.transport.can_write_eof():
                self.dst.transport.write_eof()
            self.dst.conn.maybe_finished()
        elif end in (_CLOSE, _RST):
            self.dst.conn.close(rst=end == _RST)
            return
        self.schedule()


class _Side(asyncio.Protocol):
    """One socket of a connection (the accepted client or the dialled upstream)."""

    def __init__(self, conn: _Conn, out: _Pipe, inp: _Pipe):
        self.conn, self.out, self.inp = conn, out, inp
        self.transport: asyncio.Transport | None = None
        self.gone = False  # its socket was lost before the connection closed
        out.src = self
        inp.dst = self

    def connection_made(self, transport) -> None:
        """asyncio: the socket is connected."""
        self.transport = transport
        self.conn.made(self)

    def data_received(self, data: bytes) -> None:
        """asyncio: bytes arrived; they go to the other side's queue."""
        self.out.push(data)

    def eof_received(self) -> bool:
        """asyncio: the peer closed its side; forwarded behind the data."""
        self.out.push(_EOF)
        return True  # keep the socket open: the other direction may still carry data

    def connection_lost(self, exc) -> None:
        """asyncio: the socket is gone."""
        self.conn.lost(self, exc)

    def pause_writing(self) -> None:
        """asyncio: this socket's send buffer is full: hold the releases to it."""
        self.inp.dst_paused = True
        self.inp.cancel()

    def resume_writing(self) -> None:
        """asyncio: the send buffer drains again: releases resume."""
        self.inp.dst_paused = False
        self.inp.schedule()


class _Conn:
    """One proxied connection: the client side, the upstream side and the two pipes between."""

    def __init__(self, proxy: _Proxy):
        self.proxy = proxy
        self.up = _Pipe(proxy, "up")
        self.down = _Pipe(proxy, "down")
        self.client = _Side(self, self.up, self.down)
        self.upstream = _Side(self, self.down, self.up)
        self.closed = False
        self.dialling: asyncio.Task | None = None

    def pipes(self):
        """Both directions of this connection."""
        return self.up, self.down

    def made(self, side: _Side) -> None:
        """One side connected: start forwarding once both are."""
        if side is self.client:
            # Hold the client's bytes in its socket until there is somewhere to send them.
            side.transport.pause_reading()
            self.proxy.conns.add(self)
            self.proxy.connections_total += 1
            self.dialling = self.proxy.loop.create_task(self._dial())

    async def _dial(self) -> None:
        proxy = self.proxy
        try:
            await proxy.link_open.wait()  # a partition: the upstream is unreachable until the heal
            await asyncio.wait_for(
                proxy.loop.create_connection(lambda: self.upstream, *proxy.upstream),
                UPSTREAM_CONNECT_TIMEOUT_S)
        except asyncio.CancelledError:
            raise
        except (OSError, TimeoutError):
            proxy.upstream_failures += 1
            self.close(rst=True)  # the client sees a reset, as after a refused connection
            return
        if self.closed:
            _abort(self.upstream.transport, rst=True)
            return
        if not self.up.src_paused and not self.client.transport.is_closing():
            self.client.transport.resume_reading()

    def lost(self, side: _Side, exc) -> None:
        """One side lost: close the other after what is queued."""
        if self.closed:
            return
        if side is self.client and self.upstream.transport is None:
            self.close(rst=exc is not None)
            return
        # Whatever was on its way to the lost side is undeliverable; what it sent before
        # going away still crosses the link, followed by its close.
        side.gone = True
        side.transport = None
        side.inp.drop()
        other = self.upstream if side is self.client else self.client
        if other.gone:
            self.close(rst=exc is not None)
            return
        side.out.push(_RST if exc is not None else _CLOSE)

    def maybe_finished(self) -> None:
        """Forget the connection once both sides are done."""
        if self.up.eof_sent and self.down.eof_sent:
            self.close(rst=False)

    def close(self, rst: bool) -> None:
        """Close both sides (with RST if asked)."""
        if self.closed:
            return
        self.closed = True
        self.proxy.conns.discard(self)
        if self.dialling is not None and not self.dialling.done():
            self.dialling.cancel()
        for pipe in self.pipes():
            pipe.drop()
        for side in (self.client, self.upstream):
            if side.transport is not None:
                if rst:
                    _abort(side.transport, rst=True)
                else:
                    side.transport.close()


class _Proxy:
    """The proxy's state on its event loop; everything here runs on that loop's thread."""

    COMMANDS = ("delay_ms", "jitter_ms", "blackhole", "reset", "stats")

    def __init__(self, listen: tuple[str, int], upstream: tuple[str, int],
                 control: tuple[str, int] | None = None, delay_ms: float = 0.0, jitter_ms: float = 0.0,
                 seed: int | None = None, max_queued_bytes: int = DEFAULT_MAX_QUEUED_BYTES):
        _check_ms("delay_ms", delay_ms)
        _check_ms("jitter_ms", jitter_ms)
        if control is not None and not (_is_loopback(control[0]) or control[0] == listen[0]):
            raise ValidationError(f"control must listen on a loopback address or the listen host "
                                  f"{listen[0]!r}, got {control[0]!r}")
        if int(max_queued_bytes) < 1:
            raise ValidationError(f"max_queued_bytes must be >= 1, got {max_queued_bytes}")
        self.listen_requested, self.upstream, self.control_requested = listen, upstream, control
        self.delay_s = delay_ms / 1e3
        self.jitter_s = jitter_ms / 1e3
        self.rng = random.Random(seed)
        self.max_queued_bytes = int(max_queued_bytes)
        self.blackhole = False
        self.conns: set[_Conn] = set()
        self.connections_total = 0
        self.upstream_failures = 0
        self.resets = 0
        self.forwarded = {"up": 0, "down": 0}
        self.max_queued_delay_s = 0.0
        self.listen_address: tuple[str, int] | None = None
        self.control_address: tuple[str, int] | None = None
        self._servers: list[asyncio.AbstractServer] = []
        self._control_writers: set[asyncio.StreamWriter] = set()
        self._control_tasks: set[asyncio.Task] = set()

    async def open(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.link_open = asyncio.Event()
        self.link_open.set()
        try:
            server = await self.loop.create_server(lambda: _Conn(self).client, *self.listen_requested)
            self._servers.append(server)
            self.listen_address = server.sockets[0].getsockname()[:2]
            if self.control_requested is not None:
                server = await asyncio.start_server(self._serve_control, *self.control_requested)
                self._servers.append(server)
                self.control_address = server.sockets[0].getsockname()[:2]
        except BaseException:
            await self.close()
            raise

    async def close(self) -> None:
        """Close both sides (with RST if asked)."""
        for server in self._servers:
            server.close()
        for conn in list(self.conns):
            for side in (conn.client, conn.upstream):
                _abort(side.transport, rst=False)  # no waiting for unsent bytes at shutdown
            conn.close(rst=False)
        for writer in list(self._control_writers):
            writer.transport.abort()
        for server in self._servers:
            await server.wait_closed()
        self._servers.clear()
        # Control handlers end by themselves once their sockets are aborted (cancelling them
        # trips asyncio's streams callback in 3.11); the dials still waiting for a heal are
        # cancelled. The loop is the proxy's own, so every other task on it is one of those.
        handlers = set(self._control_tasks)
        dials = [t for t in asyncio.all_tasks() if t is not asyncio.current_task() and t not in handlers]
        for task in dials:
            task.cancel()
        await asyncio.gather(*handlers, *dials, return_exceptions=True)

    def state(self) -> dict:
        """Settings and counters: every control reply.

        ``bytes_to_upstream`` / ``bytes_from_upstream`` count bytes handed to the other side
        (not the ones still held, which are ``queued_bytes``); ``max_queued_delay_ms`` is the
        longest any chunk stayed in the proxy since it started, partitions included.
        """
        return {
            "ok": True,
            "listen": _fmt(self.listen_address) if self.listen_address else None,
            "upstream": _fmt(self.upstream),
            "delay_ms": self.delay_s * 1e3,
            "jitter_ms": self.jitter_s * 1e3,
            "blackhole": self.blackhole,
            "connections_open": len(self.conns),
            "connections_total": self.connections_total,
            "upstream_failures": self.upstream_failures,
            "resets": self.resets,
            "bytes_to_upstream": self.forwarded["up"],
            "bytes_from_upstream": self.forwarded["down"],
            "queued_bytes": sum(p.queued_bytes for c in self.conns for p in c.pipes()),
            "max_queued_delay_ms": round(self.max_queued_delay_s * 1e3, 3),
        }

    def command(self, cmd: dict) -> dict:
        """Apply one control command (all keys validated first) and return :meth:`state`."""
        if not isinstance(cmd, dict):
            raise ValidationError(f"a command must be a JSON object, got {type(cmd).__name__}")
        unknown = sorted(set(cmd) - set(self.COMMANDS))
        if unknown:
            raise ValidationError(f"unknown command key(s) {unknown}; known: {list(self.COMMANDS)}")
        for key in ("delay_ms", "jitter_ms"):
            if key in cmd:
                _check_ms(key, cmd[key])
        for key in ("blackhole", "reset", "stats"):
            if key in cmd and not isinstance(cmd[key], bool):
                raise ValidationError(f"{key} must be true or false, got {cmd[key]!r}")
        if "delay_ms" in cmd:
            self.delay_s = cmd["delay_ms"] / 1e3
        if "jitter_ms" in cmd:
            self.jitter_s = cmd["jitter_ms"] / 1e3
        if "blackhole" in cmd:
            self._set_blackhole(cmd["blackhole"])
        if cmd.get("reset"):
            self.resets += 1
            for conn in list(self.conns):
                conn.close(rst=True)
        return self.state()

    def _set_blackhole(self, on: bool) -> None:
        if on == self.blackhole:
            return
        self.blackhole = on
        if on:
            self.link_open.clear()
            for conn in self.conns:
                for pipe in conn.pipes():
                    pipe.cancel()
        else:
            self.link_open.set()
            floor = self.loop.time() + self.delay_s
            for conn in self.conns:
                for pipe in conn.pipes():
                    if pipe.queue:
                        pipe.floor = floor
                    pipe.schedule()

    async def _serve_control(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._control_writers.add(writer)
        self._control_tasks.add(asyncio.current_task())
        try:
            while line := await reader.readline():
                try:
                    reply = self.command(json.loads(line))
                except (ValueError, ValidationError) as exc:  # JSONDecodeError is a ValueError
                    reply = {"ok": False, "error": str(exc)}
                writer.write(json.dumps(reply).encode() + b"\n")
                await writer.drain()
        except (OSError, asyncio.LimitOverrunError, ValueError):
            pass
        finally:
            self._control_writers.discard(writer)
            self._control_tasks.discard(asyncio.current_task())
            writer.close()


def _check_ms(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ValidationError(f"{name} must be a finite number >= 0, got {value!r}")


def control(host: str, port: int, timeout: float = 5.0, **cmd) -> dict:
    """Send one command to a proxy's control port and return its reply.

    ``control(h, p, delay_ms=20, jitter_ms=5)``, ``control(h, p, blackhole=True)``,
    ``control(h, p, reset=True)``, ``control(h, p, stats=True)``; every reply carries the
    settings and counters after the command. A rejected command raises ValidationError with
    the proxy's reason.
    """
    with socket.create_connection((host, port), timeout=timeout) as sock:
        sock.sendall(json.dumps(cmd).encode() + b"\n")
        line = sock.makefile("rb").readline()
    if not line:
        raise ConnectionError(f"delay proxy at {_fmt((host, port))} closed the control connection without a reply")
    reply = json.loads(line)
    if not reply.get("ok"):
        raise ValidationError(f"delay proxy rejected {cmd}: {reply.get('error')}")
    return reply


class DelayProxy:
    """The proxy in this process, its event loop in a daemon thread.

    ``DelayProxy(("127.0.0.1", 0), ("127.0.0.1", port)).start()`` binds at once (so a bad
    address raises from ``start``); ``listen_address`` then has the port bound. ``set``,
    ``reset`` and ``stats`` are the control commands, run on the loop and returning its
    state; ``control=`` additionally opens the control port for other processes.
    """

    def __init__(self, listen: tuple[str, int], upstream: tuple[str, int], control: tuple[str, int] | None = None,
                 delay_ms: float = 0.0, jitter_ms: float = 0.0, seed: int | None = None,
                 max_queued_bytes: int = DEFAULT_MAX_QUEUED_BYTES):
        self._core = _Proxy(tuple(listen), tuple(upstream), tuple(control) if control else None,
                            delay_ms, jitter_ms, seed, max_queued_bytes)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    @property
    def listen_address(self) -> tuple[str, int]:
        """The address the proxy accepts connections on (the port actually bound)."""
        return self._core.listen_address

    @property
    def control_address(self) -> tuple[str, int] | None:
        """The control port's address, or None."""
        return self._core.control_address

    def start(self) -> DelayProxy:
        """Bind and run the event loop in a daemon thread; a bind error raises here."""
        if self._thread is not None:
            raise RuntimeError("DelayProxy already started")
        ready = threading.Event()
        failure: list[BaseException] = []

        def run() -> None:
            loop = asyncio.new_event_loop()
            self._loop = loop
            try:
                try:
                    loop.run_until_complete(self._core.open())
                except BaseException as exc:
                    failure.append(exc)
                    return
                finally:
                    ready.set()
                loop.run_forever()
                loop.run_until_complete(self._core.close())
            finally:
                loop.close()

        self._thread = threading.Thread(target=run, name="delay-proxy", daemon=True)
        self._thread.start()
        ready.wait()
        if failure:
            self._thread.join()
            self._thread = None
            raise failure[0]
        return self

    def _call(self, cmd: dict) -> dict:
        async def run():
            return self._core.command(cmd)
        return asyncio.run_coroutine_threadsafe(run(), self._loop).result(timeout=10)

    def set(self, *, delay_ms: float | None = None, jitter_ms: float | None = None,
            blackhole: bool | None = None) -> dict:
        """Change delay, jitter or blackhole; the new state."""
        cmd = {k: v for k, v in (("delay_ms", delay_ms), ("jitter_ms", jitter_ms), ("blackhole", blackhole))
               if v is not None}
        return self._call(cmd)

    def reset(self) -> dict:
        """Abort every open connection with RST; the new state."""
        return self._call({"reset": True})

    def stats(self) -> dict:
        """Settings and counters now."""
        return self._call({"stats": True})

    def stop(self) -> None:
        """Close everything and end the loop thread."""
        if self._thread is None:
            return
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=10)
        self._thread = None

    def __enter__(self) -> DelayProxy:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc) -> None:
        self.stop()


# --- process -------------------------------------------------------------------------------

def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT with a port 0-65535, got {text!r}")
    return host, int(port)


def _milliseconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number of milliseconds >= 0, got {text!r}")
    return value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m offline.delay_proxy",
        description="TCP proxy adding delay/jitter, partitions (blackhole) and resets to a link.")
    parser.add_argument("--listen", required=True, type=_host_port, metavar="HOST:PORT",
                        help="address to accept connections on (port 0: any free port)")
    parser.add_argument("--upstream", required=True, type=_host_port, metavar="HOST:PORT",
                        help="address every accepted connection is forwarded to")
    parser.add_argument("--control", type=_host_port, metavar="HOST:PORT",
                        help="JSON-lines control port, on loopback or the --listen host")
    parser.add_argument("--delay-ms", type=_milliseconds, default=0.0, help="one-way delay per direction")
    parser.add_argument("--jitter-ms", type=_milliseconds, default=0.0, help="uniform jitter +/- around the delay")
    parser.add_argument("--seed", type=int, default=None, help="seed of the jitter samples")
    parser.add_argument("--max-queued-bytes", type=int, default=DEFAULT_MAX_QUEUED_BYTES,
                        help="bytes held per direction before the proxy stops reading it")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Command line: run the proxy until SIGTERM/SIGINT; exit 2 on bad arguments, 1 when the address is taken."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.upstream[1] == 0:
        parser.error(f"argument --upstream: port 0 cannot be dialled, got {_fmt(args.upstream)}")
    if args.control is not None and not (_is_loopback(args.control[0]) or args.control[0] == args.listen[0]):
        parser.error(f"argument --control: must be on a loopback address or the --listen host "
                     f"{args.listen[0]!r}, got {args.control[0]!r}")
    if args.max_queued_bytes < 1:
        parser.error(f"argument --max-queued-bytes: must be >= 1, got {args.max_queued_bytes}")
    return asyncio.run(_serve(args))


async def _serve(args: argparse.Namespace) -> int:
    core = _Proxy(args.listen, args.upstream, args.control, args.delay_ms, args.jitter_ms, args.seed,
                  args.max_queued_bytes)
    try:
        await core.open()
    except OSError as exc:
        print(f"delay proxy: cannot listen on {_fmt(args.listen)}"
              f"{f' / control {_fmt(args.control)}' if args.control else ''}: {exc}", file=sys.stderr)
        return 1
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    control_text = f" (control {_fmt(core.control_address)})" if core.control_address else ""
    print(f"delay proxy listening on {_fmt(core.listen_address)} -> {_fmt(core.upstream)}{control_text}",
          flush=True)
    await stop.wait()
    await core.close()
    return 0


# --- measurement of the figures in the module docstring ------------------------------------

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
    ``python -c "from offline.delay_proxy import measure_overhead as m; print(m())"``.
    """
    def start_proxy(upstream_port: int) -> tuple[subprocess.Popen, int]:
        """Start the proxy of the measurement in a process of its own."""
        proc = subprocess.Popen([sys.executable, "-m", "offline.delay_proxy", "--listen", "127.0.0.1:0",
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


if __name__ == "__main__":
    sys.exit(main())
