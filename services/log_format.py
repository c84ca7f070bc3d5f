"""The log line format of every ``clarke`` process, with the service's structured fields.

``services.runtime.Service`` logs through a ``LoggerAdapter`` that attaches ``robot``,
``service`` and ``segments`` to each record; the plain ``%(message)s`` format dropped them,
so two services' lines in one journal (or a compose log) could not be told apart. Records that
carry them get ``[<service> <robot>/<segments>]`` after the logger name; others print as before.
The time stamp stays first (tools and tests parse it).
"""

from __future__ import annotations

import logging

from . import log_limit
from .observation_writer import GuardedStreamHandler

BASE = "%(asctime)s %(levelname)s %(name)s"


class FieldsFormatter(logging.Formatter):
    """``<time> <level> <logger> [<service> <robot>/<segments>]: <message>``; the bracket only when known."""

    def __init__(self):
        super().__init__(f"{BASE}: %(message)s")
        self._with_fields = logging.Formatter(f"{BASE} [%(service)s %(robot)s/%(segments)s]: %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        """The line, with the fields when the record carries them."""
        if all(hasattr(record, name) for name in ("service", "robot", "segments")):
            return self._with_fields.format(record)
        return super().format(record)


def configure(level: int, interval_s: float = log_limit.DEFAULT_INTERVAL_S) -> None:
    """Log to stderr at ``level`` with :class:`FieldsFormatter` (the root logger's one handler).

    Every line is rate-limited per kind (:mod:`services.log_limit`): the first, then at most one
    line with a count per ``interval_s`` [s].
    """
    handler = GuardedStreamHandler()   # a failing stderr degrades the log, never the service (observation_writer)
    handler.setFormatter(FieldsFormatter())
    log_limit.install(handler, interval_s)
    logging.basicConfig(level=level, handlers=[handler], force=True)
