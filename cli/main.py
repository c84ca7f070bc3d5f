"""Entry point of the ``clarke`` command: ``clarke <subcommand> --help`` tells more.

Subcommands import their modules lazily, so ``clarke --help`` is fast and ``clarke bench``
can pin numpy's thread pools before numpy loads.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys

from cli.options import _deprecated_alias, _plain_help, _subparsers, _unrecognized, check_options
from common.errors import ClarkeError


def _out(line: str) -> None:
    print(line, flush=True)


def _native_stdout_to_stderr() -> None:
    """Keep stdout for the command's output: what native code writes to file descriptor 1 goes to stderr.

    Zenoh's Rust logger writes to fd 1 (``zenoh.init_log_from_env_or``: its error lines always,
    every line under ``RUST_LOG=debug``). Those lines would land inside the JSON of ``clarke goto``
    or ``clarke status --json``. Python's ``sys.stdout`` moves to a duplicate of the original
    stdout, with the same encoding and buffering, and fd 1 then points where stderr does (child
    processes that inherit it write there too). With stdout or stderr closed nothing changes.
    """
    old = sys.stdout
    try:
        old.flush()
        keep = os.dup(1)
    except (OSError, ValueError, AttributeError):   # no stdout to keep
        return
    try:
        os.dup2(2, 1)
    except OSError:                                   # no stderr to point it at
        os.close(keep)
        return
    sys.stdout = open(keep, "w", encoding=old.encoding, errors=old.errors, closefd=True)
    sys.stdout.reconfigure(line_buffering=old.line_buffering, write_through=old.write_through)


def cmd_simulate(args) -> int:
    """``clarke simulate``: the paper's demonstration offline, recordings, figures and summary."""
    from orchestration.simulate import run_simulation

    summary = run_simulation(args.out, seed=args.seed, segment_count=args.segment_count, mode=args.mode,
                             robot_file=args.robot_file, settle_s=args.settle, progress=_out)
    o = summary["overall"]
    if not o["all_within_limits"]:
        _out("FAILED: a segment exceeded v_max or a_max (see summary.json)")
        return 1
    return 0


def cmd_demo(args) -> int:
    """``clarke demo``: the paper's motion on the networked system (1 or 3 hosts, security off or on)."""
    from orchestration.demo import run_demo

    summary = run_demo(args.out, seed=args.seed, robot_file=args.robot_file, settle_s=args.settle,
                       can_interface=args.can_interface, can_channel=args.can_channel, progress=_out,
                       hosts=args.hosts, security=args.security, bus_protocol=args.bus_protocol,
                       viewer=args.viewer, viewer_port=args.viewer_port, viewer_wait_s=args.viewer_wait)
    if not summary["overall"]["all_within_limits"]:
        _out("FAILED: a segment exceeded v_max or a_max (see summary.json)")
        return 1
    return 0


def cmd_plot(args) -> int:
    """``clarke plot``: the figures and summary of a recording."""
    from pathlib import Path

    from recordings import figures
    from recordings.recording import read_recording
    from recordings.summary import format_table, summarize

    closed = read_recording(args.recording)
    open_loop = read_recording(args.open_loop) if args.open_loop else None
    for path, rec in ((args.recording, closed), (args.open_loop, open_loop)):
        if rec is not None and rec.truncated:
            _out(f"recording {path} is truncated: recovered {rec.recovered} messages ({rec.problem}); "
                 "drawing what it holds")
    out = Path(args.out)
    paths = figures.draw_all(closed, out, open_loop=open_loop)
    summary = summarize(closed, open_loop)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if closed.rejected:
        _out(f"skipped malformed messages: {closed.rejected}")
    _out(format_table(summary))
    _out("wrote " + ", ".join(str(p) for p in paths + [out / "summary.json"]))
    return 0


def cmd_recover(args) -> int:
    """``clarke recover``: rewrite a recording cut short as a complete MCAP file."""
    from recordings.recording import recover_recording

    r = recover_recording(args.recording, args.out)
    state = "was complete" if r.complete else f"is truncated: {r.problem}; {r.intact_bytes} of {r.size} bytes intact"
    _out(f"recording {args.recording} {state}")
    _out(f"recovered {r.messages} messages on {r.channels} channels and {r.metadata} metadata records; "
         f"wrote {args.out} (complete, indexed)")
    return 0


def cmd_export(args) -> int:
    """``clarke export``: a recording in Foxglove's schemas (3D scene, tip frames, plots, status)."""
    from recordings.foxglove_export import export_foxglove

    summary = export_foxglove(args.recording, args.foxglove, scene_period_s=args.scene_period)
    _out(summary.line())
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


def cmd_bench(args) -> int:
    """``clarke bench``: throughput of the math and speed of the simulation."""
    from benchmarks.bench import run_benchmarks

    run_benchmarks(quick=args.quick, progress=_out, pin_core=not args.no_pin)
    return 0


SERVICES = ("router", "planner", "trajectory", "controller", "encoder", "sim-plant", "recorder", "bridge",
            "actuator-sim", "drive-sim", "viewer")
_SERVICE_MODULES = {"bridge": "orchestration.embedded", "actuator-sim": "simulators.actuator_service",
                    "drive-sim": "simulators.drive_sim_service", "sim-plant": "simulators.sim_plant"}


def _add_settings_flags(p: argparse.ArgumentParser) -> None:
    """Flags of common.config.Settings (command line > environment > file > defaults)."""
    g = p.add_argument_group("settings (also CLARKE_<NAME> environment variables and robot-file tables)")
    g.add_argument("--robot-file", dest="robot_file", help="robot file (TOML); default the paper's demo robot")
    g.add_argument("--robot", help="robot name used in the keys (default: the robot file's)")
    g.add_argument("--segments", help="segments to serve: all, 2, 0-3, 0,2-3 (default all)")
    g.add_argument("--zenoh-mode", dest="zenoh_mode", choices=("peer", "client", "router"))
    g.add_argument("--connect", dest="zenoh_connect", action="append",
                   help="Zenoh endpoint to connect to (repeatable; default tcp/127.0.0.1:7447)")
    g.add_argument("--listen", dest="zenoh_listen", action="append", help="Zenoh endpoint to listen on (repeatable)")
    g.add_argument("--zenoh-config", dest="zenoh_config", help="Zenoh JSON5 config file, applied first")
    g.add_argument("--router-connect", dest="zenoh_router_connect", action="append",
                   help="router: another router's endpoint to link to (repeatable)")
    g.add_argument("--security", choices=("off", "on"), help="security profile (docs/security.md; default off)")
    g.add_argument("--bus-protocol", dest="bus_protocol", choices=("clarke", "canopen"),
                   help="bridge: the project's frames (docs/can-protocol.md) or CANopen CiA 402 drives "
                        "(docs/canopen.md); default clarke")
    g.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="any other setting, e.g. --set measured_timeout_s=0.2 (repeatable)")


def _settings_cli(args) -> dict:
    cli = {k: getattr(args, k, None) for k in ("robot_file", "robot", "segments", "zenoh_mode", "zenoh_connect",
                                               "zenoh_listen", "zenoh_config", "zenoh_router_connect", "security",
                                               "bus_protocol")}
    for k in ("zenoh_connect", "zenoh_listen", "zenoh_router_connect"):
        if cli[k]:
            cli[k] = ",".join(cli[k])
    for item in getattr(args, "overrides", []):
        name, sep, value = item.partition("=")
        if not sep:
            raise ClarkeError(f"--set expects NAME=VALUE, got {item!r}")
        cli[name.strip()] = value
    return cli


def _check_writable(path: str, label: str) -> None:
    """Raise ConfigError unless the file ``path`` can be written; makes its folder if missing.

    The folder stays (the service writes there next); a file the check made is removed again.
    """
    from pathlib import Path

    from common.errors import ConfigError

    target = Path(path).expanduser()
    if target.is_dir():
        raise ConfigError(f"{label}: {path!r} is a folder, not a file")
    existing = next(p for p in target.absolute().parents if p.exists())
    if not existing.is_dir():
        raise ConfigError(f"{label}: cannot write {path!r}: {str(existing)!r} is a file, not a folder")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        existed = target.exists()
        with open(target, "ab"):
            pass
        if not existed:
            target.unlink()
    except OSError as exc:
        raise ConfigError(f"{label}: cannot write {path!r}: {exc.strerror or exc}") from None


def cmd_run(args) -> int:
    """``clarke run <service>``: one networked service until SIGINT/SIGTERM, after checking its settings."""
    import importlib

    from common.config import load_service_config, setting_origin

    cli = _settings_cli(args)
    settings, robot = load_service_config(cli)
    if args.service == "drive-sim" or (args.service == "bridge" and settings.bus_protocol == "canopen"):
        from common.drives import check_drives_fit
        check_drives_fit(robot)
    elif args.service in ("bridge", "actuator-sim"):
        from robot_bridge.clarke_can.frames import check_robot_fits_protocol
        check_robot_fits_protocol(robot)
    outputs = {"bridge": ("bus_log",), "recorder": ("recorder_path",)}.get(args.service, ())
    for name in outputs:
        if getattr(settings, name):
            _check_writable(getattr(settings, name), setting_origin(name, cli))
    logging.getLogger().setLevel(settings.log_level.upper())
    from services import log_limit
    log_limit.set_interval(settings.log_interval_s)
    module = importlib.import_module(_SERVICE_MODULES.get(args.service, "services." + args.service.replace("-", "_")))
    return module.main(robot, settings)


def cmd_status(args) -> int:
    """``clarke status``: the live services per segment with their stats."""
    from common.config import load_service_config
    from services.status import collect_status, format_status

    settings, robot = load_service_config(_settings_cli(args))
    report = collect_status(robot, settings, wait_s=args.wait)
    if args.json:
        _out(json.dumps(report, indent=2))
    else:
        _out(format_status(report))
    return 0


def cmd_health(args) -> int:
    """``clarke health``: exit 0 while the service's liveliness token is alive."""
    from common.config import load_service_config
    from services.status import healthy

    settings, robot = load_service_config(_settings_cli(args))
    service = args.service or _service_of(args.pid)
    if service is None:
        raise ClarkeError(f"process {args.pid} is not `clarke run <service>`: give --service")
    ok = healthy(robot, settings, service, pid=args.pid, wait_s=args.wait)
    _out(f"{service} (pid {args.pid}): {'alive' if ok else 'NOT alive'}")
    return 0 if ok else 1


def _service_of(pid: int) -> str | None:
    """The service that ``clarke run <service>`` runs in process ``pid`` (Linux /proc)."""
    try:
        argv = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
    except OSError:
        return None
    words = [a.decode(errors="replace") for a in argv]
    for i, word in enumerate(words[:-1]):
        if word == "run" and words[i + 1] in SERVICES:
            return words[i + 1]
    return None


def cmd_dbc(args) -> int:
    """``clarke dbc``: the CAN database of a robot file's frames."""
    from common.robot import load_robot
    from robot_bridge.clarke_can.frames import check_robot_fits_protocol
    from robot_bridge.tools.dbc import dbc_for_robot

    robot = load_robot(args.robot_file)
    check_robot_fits_protocol(robot)
    text = dbc_for_robot(robot, fd=args.fd, robot_id=args.robot_id)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
        _out(f"wrote {args.out}: {len(robot.segments)} segments, "
             f"{sum(s.n for s in robot.segments)} joint nodes{', CAN FD' if args.fd else ''}")
    else:
        sys.stdout.write(text)
    return 0


def cmd_goto(args) -> int:
    """``clarke goto``: ask the planner for a synchronized motion to the given goals."""
    from common.config import load_service_config
    from services.goto import goto

    settings, robot = load_service_config(_settings_cli(args))
    reply = goto(robot, settings, args.clarke or [], args.arc or [], args.bend or [], args.joints or [],
                 timeout_s=args.timeout, project=args.project, say=lambda line: print(line, file=sys.stderr))
    _out(json.dumps(reply, indent=2))
    return 0 if reply.get("ok") else 1


def cmd_reset_faults(args) -> int:
    """``clarke reset-faults``: clear the CANopen drives' faults (fault-reset edge) and enable them again."""
    from common.config import load_service_config
    from services.goto import reset_faults

    settings, robot = load_service_config(_settings_cli(args))
    reply = reset_faults(robot, settings, timeout_s=args.timeout)
    _out(json.dumps(reply, indent=2))
    return 0 if reply.get("ok") else 1


def cmd_bench_paths(args) -> int:
    """``clarke bench-paths``: latency per message over the deployment's paths."""
    from benchmarks.bench_paths import format_rows, run

    rows = run(count=args.count, rate_hz=args.rate, hosts=not args.no_hosts, progress=lambda r: _out(f"  {r}"))
    _out(format_rows(rows))
    return 0


def cmd_busload(args) -> int:
    """``clarke busload``: worst-case CAN bus load (docs/can-protocol.md; --canopen: docs/canopen.md)."""
    from robot_bridge.tools import busload

    argv = ["--canopen"] if args.canopen else []
    if args.drives is not None:
        argv += ["--drives", str(args.drives)]
    for rate in args.rate_hz or ():
        argv += ["--rate-hz", repr(rate)]
    if args.canopen:
        argv += ["--bitrate", repr(args.bitrate), "--heartbeat-period-s", repr(args.heartbeat_period_s)]
    return busload.main(argv)


def cmd_certs(args) -> int:
    """``clarke certs``: a CA, host certificates and per-role credentials (or print the access control)."""
    from common.security import ROLES, acl

    if args.print_acl:
        _out(json.dumps(acl(args.print_acl, args.router or ["robot", "ops"]), indent=2))
        return 0
    from certificates.certs import make_certs, make_credentials

    hosts: dict[str, list[str]] = {}
    for spec in args.host or ["robot", "ops"]:
        name, _, names = spec.partition("=")
        hosts[name.strip()] = [n.strip() for n in names.split(",") if n.strip()]
    clients = [c.strip() for c in (args.client if args.client is not None else ["view"])]
    make_certs(args.out, hosts, days=args.days, overwrite=args.overwrite, clients=clients)
    users = make_credentials(args.out, list(ROLES), overwrite=args.overwrite)
    _out(f"wrote to {args.out}: CA (ca.pem, ca.key: keep ca.key off the robots), router certificates "
         f"<router>.pem and <router>.link.pem for {', '.join(hosts)} (router processes only), client certificates "
         f"clients/<name>.pem for {', '.join(clients) or 'none'}, credentials users/<role>.cred for "
         f"{', '.join(ROLES)}, and the routers' users/dictionary.txt ({len(users) - 1} users)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``clarke`` argument parser: one subcommand per ``cmd_*`` function."""
    p = argparse.ArgumentParser(prog="clarke", description="The clarke command: continuum-robot control in Clarke "
                                                           "coordinates. clarke <subcommand> --help tells more.")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True, metavar="<subcommand>")
    _add_offline_commands(sub)
    _add_service_commands(sub)
    _add_tool_commands(sub)
    _plain_help(p)
    return p


def _add_offline_commands(sub) -> None:
    """Subcommands that run offline or start their own processes: simulate, demo, plot, recover, benches."""
    s = sub.add_parser("simulate", help="the paper's demonstration (the robot file's segments), offline, with figures")
    s.add_argument("--out", required=True, help="output folder (created)")
    s.add_argument("--seed", type=int, default=0, help="seed of the planner and the sensor noise (default 0)")
    s.add_argument("--segment-count", dest="segment_count", type=int, default=None, metavar="N",
                   help="simulate N segments: the robot file's first N, the last one repeated beyond them "
                        "(default: the robot file's segments)")
    _deprecated_alias(s, "--segments", "segment_count", "--segment-count", metavar="N", type=int,
                      later="--segments will select segments, as in run and status")
    s.add_argument("--mode", choices=("paper", "exact"), default=None,
                   help="trajectory duration: paper eqs. (19)-(21) or exact joint extent (default: robot file)")
    s.add_argument("--robot-file", dest="robot_file", default=None, metavar="FILE",
                   help="robot file (TOML); default the paper's demo robot")
    _deprecated_alias(s, "--robot", "robot_file", "--robot-file", metavar="FILE",
                      later="--robot will name the robot, as in run, status and goto")
    s.add_argument("--settle", type=float, default=2.0, help="seconds simulated after the motion ends")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("demo", help="the paper's motion on the networked system: every service its own process")
    s.add_argument("--out", required=True, help="output folder (created)")
    s.add_argument("--seed", type=int, default=0, help="seed of the sampled start, goals and noise (default 0)")
    s.add_argument("--robot-file", dest="robot_file", default=None, metavar="FILE",
                   help="robot file (TOML); default the paper's demo robot")
    _deprecated_alias(s, "--robot", "robot_file", "--robot-file", metavar="FILE",
                      later="--robot will name the robot, as in run, status and goto")
    s.add_argument("--settle", type=float, default=2.0, help="seconds recorded after the motion ends")
    s.add_argument("--can-interface", choices=("virtual", "socketcan"), default="virtual",
                   help="virtual: simulated bus inside the bridge; socketcan: actuator-sim process on --can-channel")
    s.add_argument("--can-channel", default="vcan0")
    s.add_argument("--bus-protocol", dest="bus_protocol", choices=("clarke", "canopen"), default=None,
                   help="clarke: the project's frames; canopen: CiA 402 drives (simulated; docs/canopen.md); "
                        "default CLARKE_BUS_PROTOCOL, else the robot file's [services] bus_protocol, else clarke")
    s.add_argument("--hosts", type=int, choices=(1, 3), default=1,
                   help="1: every process on loopback; 3: robot, ops and view hosts as network namespaces (root)")
    s.add_argument("--security", choices=("off", "on"), default="off",
                   help="on: users, access control and mutual TLS between routers (docs/security.md)")
    s.add_argument("--viewer", action="store_true",
                   help="also run the Foxglove viewer on this run and print its URL before the motion (docs/foxglove.md)")
    s.add_argument("--viewer-port", dest="viewer_port", type=int, default=None, metavar="PORT",
                   help="the viewer's WebSocket port (default: 8765, or any free port if that is taken; 0: any)")
    s.add_argument("--viewer-wait", dest="viewer_wait", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a Foxglove client before the motion (default 0: no wait)")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("plot", help="draw the figures and summary of a recording")
    s.add_argument("recording", help="closed-loop MCAP recording")
    s.add_argument("--out", required=True, help="output folder (created)")
    s.add_argument("--open-loop", default=None, help="open-loop recording of the same motion, for Fig. 9")
    s.set_defaults(func=cmd_plot)

    s = sub.add_parser("recover", help="rewrite a truncated recording (recorder killed) as a complete MCAP file")
    s.add_argument("recording", help="MCAP recording, complete or cut short")
    s.add_argument("--out", required=True, help="MCAP file to write (complete, with summary and indexes)")
    s.set_defaults(func=cmd_recover)

    s = sub.add_parser("export", help="convert a recording (simulate or demo) into Foxglove schemas, to open in Foxglove")
    s.add_argument("recording", help="MCAP recording of clarke simulate, clarke demo or clarke run recorder")
    s.add_argument("--foxglove", required=True, metavar="OUT", help="MCAP file to write, in Foxglove schemas")
    s.add_argument("--scene-period", type=float, default=None, metavar="S",
                   help="least time between two 3D scenes [s] (default: the robot's sample time)")
    s.set_defaults(func=cmd_export)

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


def _add_service_commands(sub) -> None:
    """Subcommands on a running system: run a service, status, health, goto."""
    s = sub.add_parser("run", help="run one networked service until SIGINT/SIGTERM")
    s.add_argument("service", choices=SERVICES)
    _add_settings_flags(s)
    s.set_defaults(func=cmd_run)

    s = sub.add_parser("status", help="list the live services per segment with their stats")
    s.add_argument("--wait", type=float, default=None, help="seconds to collect stats (default 1.5 stats periods)")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    _add_settings_flags(s)
    s.set_defaults(func=cmd_status)

    s = sub.add_parser("health", help="exit 0 if a service's liveliness token is alive (container health check)")
    s.add_argument("--service", choices=SERVICES, help="default: what `clarke run` runs as --pid")
    s.add_argument("--pid", type=int, default=1, help="process id of the service on this host (default 1)")
    s.add_argument("--wait", type=float, default=1.5, help="seconds to wait for the token")
    _add_settings_flags(s)
    s.set_defaults(func=cmd_health)

    s = sub.add_parser("goto", help="ask the planner to move segments to goals (synchronized)")
    s.add_argument("--clarke", nargs=3, action="append", metavar=("SEG", "RE", "IM"),
                   help="goal in Clarke coordinates [m]")
    s.add_argument("--arc", nargs=3, action="append", metavar=("SEG", "KAPPA", "THETA"),
                   help="goal as curvature [1/m] and bending-plane angle [rad] (eq. (9))")
    s.add_argument("--bend", nargs=3, action="append", metavar=("SEG", "PHI", "THETA"),
                   help="goal as bending angle [rad] and bending-plane angle [rad] (eq. (12))")
    s.add_argument("--joints", nargs="+", action="append", metavar="SEG J",
                   help="goal as the segment's joint values [m]: SEG J1 ... Jn, summing to zero")
    s.add_argument("--project", action="store_true",
                   help="--joints that do not sum to zero: move to the nearest valid values (and say so) "
                        "instead of refusing them")
    s.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the planner")
    _add_settings_flags(s)
    s.set_defaults(func=cmd_goto)

    s = sub.add_parser("reset-faults", help="CANopen: clear the drives' faults and enable them again (the only way "
                                            "back after a fault stopped the robot)")
    s.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the bridge's answer")
    _add_settings_flags(s)
    s.set_defaults(func=cmd_reset_faults)


def _add_tool_commands(sub) -> None:
    """Tools: the CAN database and the security material."""
    s = sub.add_parser("dbc", help="the CAN database (DBC) of a robot's frames, for cantools and bus tools")
    s.add_argument("--robot-file", dest="robot_file", default=None, help="robot file (default the paper's robot)")
    s.add_argument("--fd", action="store_true", help="CAN FD command frames (one per segment)")
    s.add_argument("--robot-id", type=int, default=None, help="29-bit ids carrying this robot id (0..255)")
    s.add_argument("--out", default=None, help="file to write (default stdout)")
    s.set_defaults(func=cmd_dbc)

    s = sub.add_parser("busload", help="worst-case CAN bus load: the project's protocol, or CANopen CiA 402 (--canopen)")
    s.add_argument("--canopen", action="store_true", help="SYNC + RPDO1 + TPDO1 per drive and cycle, plus heartbeats")
    s.add_argument("--drives", type=int, default=None, help="with --canopen: drives on one bus (1..127)")
    s.add_argument("--rate-hz", dest="rate_hz", type=float, action="append", default=None,
                   help="with --drives: cycle rate [Hz], repeatable (default 100 and 1000)")
    s.add_argument("--bitrate", type=float, default=1_000_000, help="with --canopen: bit rate [bit/s]")
    s.add_argument("--heartbeat-period-s", dest="heartbeat_period_s", type=float, default=0.1,
                   help="with --canopen: each drive's heartbeat period [s] (0: off)")
    s.set_defaults(func=cmd_busload)

    s = sub.add_parser("certs", help="a CA, host certificates and per-role credentials for the security profile")
    s.add_argument("--out", help="folder to write (created, mode 0700)")
    s.add_argument("--host", action="append", metavar="NAME[=ADDR,...]",
                   help="a router's host to certify, with its addresses or DNS names (repeatable; default robot, ops)")
    s.add_argument("--client", action="append", metavar="NAME",
                   help="a client certificate, for a process reaching a router over TLS from another host "
                        "(repeatable; default view)")
    s.add_argument("--days", type=int, default=825, help="validity of the certificates (default 825)")
    s.add_argument("--overwrite", action="store_true", help="replace existing files (a new CA: every host needs new ones)")
    s.add_argument("--print-acl", metavar="ROBOT", help="print the routers' access control for ROBOT as JSON, write nothing")
    s.add_argument("--router", action="append", help="with --print-acl: a router's certificate name (repeatable)")
    s.set_defaults(func=cmd_certs)


def main(argv=None) -> int:
    """Run the ``clarke`` command; a ClarkeError becomes one line on stderr and exit code 2.

    As the program (``argv`` None) it first keeps stdout for its own output
    (:func:`_native_stdout_to_stderr`); called in-process with ``argv`` it leaves the caller's
    file descriptors alone.
    """
    if argv is None:
        _native_stdout_to_stderr()
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:   # said by the subcommand's parser, with its usage, not the top-level one's
        _subparsers(parser)[args.command].error(_unrecognized(parser, args.command, extra))
    if args.command == "certs" and not args.out and not args.print_acl:
        build_parser().error("certs: give --out DIR (or --print-acl ROBOT)")
    from services.log_format import configure

    configure(logging.DEBUG if args.verbose else logging.WARNING)
    try:
        check_options(args.command, args)     # every numeric option in its range, before anything starts
        return args.func(args)
    except ClarkeError as exc:
        # One line, whatever the message holds (a process's log tail, a parser's context).
        message = " | ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        print(f"clarke {args.command}: error: {message or type(exc).__name__}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `clarke status --json | head`
        return 0


if __name__ == "__main__":
    sys.exit(main())
