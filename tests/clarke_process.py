"""Running the real ``clarke`` command (``python -m cli.main``) as a test's own process, as a user would.

For the table-driven command-line tests: each case runs in a session (process group) of its
own, so that a case still running at its timeout (a hang) is killed with everything it started.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def clarke_env(dead_port: int, **extra: str) -> dict:
    """This process's environment without any ``CLARKE_*`` setting, connecting to ``dead_port``
    on loopback (where nothing listens), plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CLARKE_")}
    env.update(CLARKE_ZENOH_CONNECT=f"tcp/127.0.0.1:{dead_port}", PYTHONUNBUFFERED="1")
    env.update(extra)
    return env


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL to ``proc``'s process group, then reap it."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def run_clarke(argv: list[str], env: dict, timeout_s: float, preexec_fn=None) -> dict:
    """``clarke *argv``: ``returncode`` (None: still running at ``timeout_s``, killed), ``stdout``,
    ``stderr`` and ``seconds``."""
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "cli.main", *argv], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, errors="replace", start_new_session=True,
                            preexec_fn=preexec_fn)
    try:
        out, err = proc.communicate(timeout=timeout_s)
        code = proc.returncode
    except subprocess.TimeoutExpired:
        kill_group(proc)
        out, err = proc.communicate()
        code = None
    return {"returncode": code, "stdout": out, "stderr": err, "seconds": time.monotonic() - t0}
