"""`clarke bench`, `bench-net`, `bench-paths`: the speed of the math and the simulation, of the chain over Zenoh, of the deployment's paths."""

from __future__ import annotations

import json

from cli.console import out as _out
from cli.options import _deprecated_alias


def cmd_bench(args) -> int:
    """``clarke bench``: throughput of the math and speed of the simulation."""
    from benchmarks.bench import run_benchmarks

    run_benchmarks(quick=args.quick, progress=_out, pin_core=not args.no_pin)
    return 0


def cmd_bench_net(args) -> int:
    """``clarke bench-net``: latency per hop and segments sustained at 1 kHz."""
    from benchmarks.bench_net import run

    counts = tuple(int(x) for x in args.segment_counts.split(","))
    results = run(counts, seconds=args.seconds, progress=_out, realtime_priority=args.realtime_priority,
                  only=args.only, controllers=args.controllers)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


def cmd_bench_paths(args) -> int:
    """``clarke bench-paths``: latency per message over the deployment's paths."""
    from benchmarks.bench_paths import format_rows, run

    rows = run(count=args.count, rate_hz=args.rate, hosts=not args.no_hosts, progress=lambda r: _out(f"  {r}"))
    _out(format_rows(rows))
    return 0


def add_commands(sub) -> None:
    """bench, bench-net, bench-paths."""
    s = sub.add_parser("bench", help="print the speed of the math and of the simulation")
    s.add_argument("--quick", action="store_true", help="fewer repetitions")
    s.add_argument("--no-pin", action="store_true", help="do not pin to one CPU core")
    s.set_defaults(func=cmd_bench)

    s = sub.add_parser("bench-net", help="latency per hop and segments sustained at 1 kHz (real processes)")
    s.add_argument("--segment-counts", dest="segment_counts", default="1,2,4,8,12", metavar="N,N,...",
                   help="segment counts for the 1 kHz runs (default 1,2,4,8,12)")
    _deprecated_alias(s, "--segments", "segment_counts", "--segment-counts", metavar="N,N,...",
                      later="--segments will select segments, as in run and status")
    s.add_argument("--seconds", type=float, default=8.0, help="measurement time per run")
    s.add_argument("--json", default=None, help="also write the figures to this file")
    s.add_argument("--only", choices=("all", "bridge", "scaling", "1khz"), default="all",
                   help="bridge: only the bridge figures; scaling: only the segment and robot scaling at 100 Hz; "
                        "1khz: only the stand-in plant's chain at 1 kHz (--segment-counts)")
    s.add_argument("--controllers", type=int, default=1,
                   help="1 kHz rows: split the segments over this many controller instances (one per group)")
    s.add_argument("--realtime-priority", type=int, default=0,
                   help="run the control threads SCHED_FIFO at this priority (needs root)")
    s.set_defaults(func=cmd_bench_net)

    s = sub.add_parser("bench-paths", help="latency per message: peer-peer, via a router, secured, across 3 hosts")
    s.add_argument("--count", type=int, default=2000, help="messages per path (default 2000)")
    s.add_argument("--rate", type=float, default=200.0, help="messages per second (default 200)")
    s.add_argument("--no-hosts", action="store_true", help="loopback paths only (no root needed)")
    s.set_defaults(func=cmd_bench_paths)
