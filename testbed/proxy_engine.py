"""The delay proxy's engine: one asyncio event loop, each direction of a connection a
queue with at most one timer (:mod:`testbed.delay_proxy` is its interface and command line).
"""

from __future__ import annotations

from __future__ import annotations
import asyncio
import ipaddress
import json
import math
import random
import socket
import struct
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
        """Bind the listening (and control) sockets on the running loop; an OSError when taken."""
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
