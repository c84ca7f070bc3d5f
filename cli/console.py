"""The ``clarke`` command's own output: its lines on stdout, and native code's writes to fd 1 kept out of them."""

from __future__ import annotations

import os
import sys


def out(line: str) -> None:
    """One line of the command's output on stdout, flushed."""
    print(line, flush=True)


def native_stdout_to_stderr() -> None:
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
