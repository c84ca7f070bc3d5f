"""Entry point of the ``clarke`` command: ``clarke <subcommand> --help`` tells more.

This is the parser's root; each command group is a module of its own: :mod:`cli.system`
(simulate, demo), :mod:`cli.records` (plot, recover, export), :mod:`cli.bench` (bench,
bench-net, bench-paths), :mod:`cli.run` (run, status, health, goto, reset-faults),
:mod:`cli.tools` (dbc, busload, certs).

Subcommands import their modules lazily, so ``clarke --help`` is fast and ``clarke bench``
can pin numpy's thread pools before numpy loads.
"""

from __future__ import annotations

import argparse
import logging
import sys

from cli import bench, records, run, system, tools
from cli.console import native_stdout_to_stderr
from cli.options import _plain_help, _subparsers, _unrecognized, check_options
from common.errors import ClarkeError

#: The command groups, in the order of ``clarke --help``.
GROUPS = (system, records, bench, run, tools)


def build_parser() -> argparse.ArgumentParser:
    """The ``clarke`` argument parser: one subcommand per ``cmd_*`` function of the command groups."""
    p = argparse.ArgumentParser(prog="clarke", description="The clarke command: continuum-robot control in Clarke "
                                                           "coordinates. clarke <subcommand> --help tells more.")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True, metavar="<subcommand>")
    for group in GROUPS:
        group.add_commands(sub)
    _plain_help(p)
    return p


def main(argv=None) -> int:
    """Run the ``clarke`` command; a ClarkeError becomes one line on stderr and exit code 2.

    As the program (``argv`` None) it first keeps stdout for its own output
    (:func:`cli.console.native_stdout_to_stderr`); called in-process with ``argv`` it leaves the caller's
    file descriptors alone.
    """
    if argv is None:
        native_stdout_to_stderr()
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
