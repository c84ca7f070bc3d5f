"""`clarke plot`, `recover`, `export`: the figures and summary of a recording, a truncated recording made whole, a recording in Foxglove's schemas."""

from __future__ import annotations

import json

from cli.console import out as _out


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


def add_commands(sub) -> None:
    """plot, recover, export."""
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
