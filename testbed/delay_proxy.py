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

Process: ``python -m testbed.delay_proxy --listen HOST:PORT --upstream HOST:PORT
[--control HOST:PORT] [--delay-ms D] [--jitter-ms J] [--seed N]`` prints one line
``delay proxy listening on HOST:PORT -> HOST:PORT ...`` (with the ports bound, so port 0
works) and runs until SIGTERM or SIGINT. In-process: :class:`DelayProxy` runs the same event
loop in a daemon thread. One asyncio loop serves every connection; a direction is a queue
and at most one timer, never a thread.

Measured (:func:`testbed.bench_proxy.measure_overhead`, the proxy as its own process at
delay 0; loopback, 2 vCPUs shared with other engineers' runs (load average 1-3), Linux 6.18,
CPython 3.11; the ranges are over 8 runs):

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

from __future__ import annotations
import argparse
import asyncio
import json
import math
import signal
import socket
import sys
import threading
from common.errors import ValidationError

from .proxy_engine import DEFAULT_MAX_QUEUED_BYTES, _fmt, _is_loopback, _Proxy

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
            """The loop thread: serve until stopped, then close everything."""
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
            """One control command, run on the proxy's loop."""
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
        prog="python -m testbed.delay_proxy",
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



if __name__ == "__main__":
    sys.exit(main())
