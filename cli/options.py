"""The range of every numeric option of ``clarke``, checked after parsing and before a command starts.

argparse converts the types (``--seed abc`` is its error); this module checks the values: a
seed in [0, 2^32 - 1], a settle time, wait or timeout finite and at most an hour, counts
positive and bounded (:mod:`common.limits`, docs/robot-file.md). A value outside its range is a
:class:`~common.errors.ConfigError` naming the option and the value, which ``clarke`` prints as
one line with exit code 2, before anything is allocated or started.
"""

from __future__ import annotations

import argparse
import math
import re
import sys

from common.errors import ConfigError
from common.limits import MAX_DURATION_S, MAX_SEGMENTS, check_duration, check_seed

#: Largest process id on Linux (``/proc/sys/kernel/pid_max`` cannot exceed 2^22).
MAX_PID = 1 << 22


def _seconds(low_excluded: bool = False):
    """A finite number of seconds in [0, MAX_DURATION_S] (``(0, ...]`` with ``low_excluded``); None passes."""
    def check(flag: str, value) -> None:
        if value is None:
            return
        check_duration(flag, value)
        if low_excluded and value == 0:
            raise ConfigError(f"{flag} must be a finite number of seconds in (0, {MAX_DURATION_S:g}], got {value!r}")
    return check


def _integer(low: int, high: int, what: str = "an integer"):
    """An integer in [low, high]; None passes."""
    def check(flag: str, value) -> None:
        if value is not None and not low <= value <= high:
            raise ConfigError(f"{flag} must be {what} in [{low}, {high}], got {value!r}")
    return check


def _positive(high: float):
    """A finite number in (0, high]; None passes."""
    def check(flag: str, value) -> None:
        if value is not None and not (math.isfinite(value) and 0 < value <= high):
            raise ConfigError(f"{flag} must be a finite number in (0, {high:g}], got {value!r}")
    return check


def _seed(flag: str, value) -> None:
    if value is not None:
        check_seed(flag, value)


def _segment_count(flag: str, value) -> None:
    if value is not None and not 1 <= value <= MAX_SEGMENTS:
        raise ConfigError(f"{flag}: segments must be a positive integer <= {MAX_SEGMENTS}, got {value!r}")


def _segment_counts(flag: str, value: str | None) -> None:
    if value is None:
        return
    words = [w.strip() for w in str(value).split(",")]
    if not all(w.isdigit() and 1 <= int(w) <= MAX_SEGMENTS for w in words):
        raise ConfigError(f"{flag} must be segment counts in [1, {MAX_SEGMENTS}] separated by commas, got {value!r}")


#: ``{command: {(flag, dest): check}}``: every numeric option of a subcommand and its range.
OPTIONS = {
    "simulate": {("--seed", "seed"): _seed, ("--settle", "settle"): _seconds(),
                 ("--segment-count", "segment_count"): _segment_count},
    "demo": {("--seed", "seed"): _seed, ("--settle", "settle"): _seconds(),
             ("--viewer-port", "viewer_port"): _integer(0, 65535, "a TCP port"),
             ("--viewer-wait", "viewer_wait"): _seconds()},
    "export": {("--scene-period", "scene_period"): _seconds(low_excluded=True)},
    "status": {("--wait", "wait"): _seconds()},
    "health": {("--wait", "wait"): _seconds(), ("--pid", "pid"): _integer(1, MAX_PID, "a process id")},
    "goto": {("--timeout", "timeout"): _seconds()},
    "reset-faults": {("--timeout", "timeout"): _seconds()},
    "dbc": {("--robot-id", "robot_id"): _integer(0, 255)},
    "bench-net": {("--seconds", "seconds"): _seconds(low_excluded=True),
                  ("--segment-counts", "segment_counts"): _segment_counts,
                  ("--controllers", "controllers"): _integer(1, MAX_SEGMENTS),
                  ("--realtime-priority", "realtime_priority"): _integer(0, 99)},
    "bench-paths": {("--count", "count"): _integer(1, 10_000_000), ("--rate", "rate"): _positive(100_000.0)},
    "certs": {("--days", "days"): _integer(1, 36_500, "a number of days")},
}


def check_options(command: str, args) -> None:
    """Raise ConfigError naming the first option of ``command`` whose value in ``args`` is out of range."""
    for (flag, dest), check in OPTIONS.get(command, {}).items():
        check(flag, getattr(args, dest, None))


# ------------------------------------------------------------------------------ parsing helpers of cli.main

class _DeprecatedAlias(argparse.Action):
    """An old spelling of an option, kept for one release: it sets the new option's value and
    prints one deprecation line on stderr."""

    def __init__(self, option_strings, dest, new: str = "", later: str = "", **kwargs):
        super().__init__(option_strings, dest, **kwargs)
        self.new, self.later = new, later

    def __call__(self, parser, namespace, values, option_string=None):
        warned = getattr(namespace, "_deprecation_warned", set())
        if option_string not in warned:
            print(f"{parser.prog}: warning: {option_string} {self.metavar} is deprecated and goes in the next "
                  f"release: use {self.new} {self.metavar} ({self.later})", file=sys.stderr, flush=True)
            setattr(namespace, "_deprecation_warned", warned | {option_string})
        setattr(namespace, self.dest, values)


def _deprecated_alias(parser: argparse.ArgumentParser, old: str, dest: str, new: str, metavar: str,
                      later: str, type=None) -> None:
    """Add ``old`` as a deprecated spelling of the option ``new`` (stored in ``dest``)."""
    parser.add_argument(old, dest=dest, action=_DeprecatedAlias, new=new, later=later, metavar=metavar, type=type,
                        default=argparse.SUPPRESS, help=f"deprecated spelling of {new}")


_ROLE = re.compile(r":[a-z]+:`~?([^`<]*?)(?:\s*<[^>]*>)?`")


def _plain(text: str | None) -> str | None:
    """Help text without reStructuredText markup: roles (:func:`x`), ``literals``, `x`, escapes."""
    if not text:
        return text
    text = _ROLE.sub(lambda m: m.group(1), text)
    return text.replace("``", "").replace("`", "").replace("\\\\", "\\")


def _plain_help(parser: argparse.ArgumentParser) -> None:
    """Every help text, description and subcommand description of ``parser`` as plain text; a
    subcommand without a description gets the first paragraph of its ``cmd_*`` docstring."""
    parser.description = _plain(parser.description)
    for action in parser._actions:
        action.help = _plain(action.help) if action.help != argparse.SUPPRESS else action.help
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                choice.help = _plain(choice.help)
            for sub in action.choices.values():
                func = sub.get_default("func")
                if sub.description is None and func is not None and func.__doc__:
                    sub.description = func.__doc__.strip().split("\n\n")[0]
                _plain_help(sub)


#: Why an option is not one of a subcommand's, where that is worth saying.
_NOT_HERE = {("demo", "--segments"): "the demo runs every segment of its robot file; for fewer, give a robot "
                                     "file with fewer [[segments]] as --robot-file FILE"}


def _unrecognized(parser: argparse.ArgumentParser, command: str, extra: list[str]) -> str:
    """The error for arguments subcommand ``command`` does not know, naming where they belong."""
    line = "unrecognized arguments: " + " ".join(extra)
    for word in (w.split("=", 1)[0] for w in extra if w.startswith("--")):
        if (command, word) in _NOT_HERE:
            line += f"; {word}: {_NOT_HERE[command, word]}"
            continue
        owners = [name for name, sub in _subparsers(parser).items()
                  if name != command and word in sub._option_string_actions]
        if owners:
            line += f"; {word} is an option of clarke {', '.join(owners)}"
    return line


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The parser of each subcommand, by name."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}
