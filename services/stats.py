"""Counters of one service instance (:class:`Stats`), published periodically on its stats key."""

from __future__ import annotations

import threading
from collections import deque
from typing import Any

import numpy as np


class Stats:
    """Thread-safe counters of one service instance, published periodically.

    Tables: ``received`` (accepted messages by kind), ``published``, ``rejected`` (by reason),
    ``dropped`` (valid or not, never looked at: ``queue_full:<kind>``, or inferred from sequence
    gaps ``lost:<kind>``), ``events``. Every sample a service's subscriber gets is counted exactly
    once in ``received``, ``rejected`` or ``dropped`` (``lost`` counts samples that never arrived).

    Writers for observation (bus log, recording, service log) that fail :meth:`degrade` the
    stats: the published ``status`` then carries ``log_degraded:<which>`` next to the status the
    service set (in place of ``ok``), and ``detail["log_degraded"]`` the reason per writer, until
    :meth:`restored`. What such a writer lost is in ``dropped`` as ``log_write_failed:<which>``
    (:mod:`services.observation_writer`).
    """

    def __init__(self):
        self._lock = threading.Lock()
        self.received: dict[str, int] = {}
        self.published: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self.dropped: dict[str, int] = {}
        self.events: dict[str, int] = {}
        self.inputs: dict[str, dict[str, int]] = {}   # per input kind: outcome -> samples (count_input)
        self._latency: dict[str, deque] = {}
        self.status = "starting"
        self.detail: dict[str, Any] = {}
        self._degraded: dict[str, str] = {}   # writer -> reason (``ENOSPC``)

    def degrade(self, which: str, reason: str = "") -> None:
        """The observation writer ``which`` fails (``reason``): the status says ``log_degraded:<which>``."""
        with self._lock:
            self._degraded[which] = reason

    def restored(self, which: str) -> None:
        """The writer ``which`` writes again: its ``log_degraded`` leaves the status."""
        with self._lock:
            self._degraded.pop(which, None)

    def degraded(self) -> dict[str, str]:
        """The degraded writers and their reasons."""
        with self._lock:
            return dict(self._degraded)

    def count(self, table: str, name: str, n: int = 1) -> None:
        """Add ``n`` to ``name`` in ``table``."""
        with self._lock:
            d = getattr(self, table)
            d[name] = d.get(name, 0) + n

    def count_input(self, kind: str, outcome: str, table: str | None = None, name: str | None = None,
                    n: int = 1) -> None:
        """Add ``n`` to ``outcome`` of input ``kind`` in ``inputs`` and, with ``table``, to ``name`` in it.

        ``inputs[kind]`` holds ``received``, ``rejected``, ``superseded``, ``queue_full`` and
        ``lost``: per input, sent = their sum (:mod:`services.inputs`). One lock for both.
        """
        with self._lock:
            d = self.inputs.setdefault(kind, {})
            d[outcome] = d.get(outcome, 0) + n
            if table is not None:
                t = getattr(self, table)
                t[name] = t.get(name, 0) + n

    def latency(self, kind: str, seconds: float) -> None:
        """Keep one latency sample of ``kind`` (the last 2000)."""
        with self._lock:
            samples = self._latency.get(kind)
            if samples is None:   # not setdefault: it built a deque per call (0.4 us of a controller step)
                samples = self._latency[kind] = deque(maxlen=2000)
            samples.append(seconds)

    def snapshot(self) -> dict:
        """Copies of every table, the latency percentiles, status and detail.

        The tables are copied under the lock and the percentiles computed after it is released:
        the control path's :meth:`count` and :meth:`latency` never wait for the sort (about a
        millisecond per second of a controller's samples, issue 12).
        """
        with self._lock:
            samples = {kind: list(values) for kind, values in self._latency.items() if values}
            tables = {"received": dict(self.received), "published": dict(self.published),
                      "rejected": dict(self.rejected), "dropped": dict(self.dropped), "events": dict(self.events),
                      "inputs": {kind: dict(d) for kind, d in self.inputs.items()}}
            degraded = dict(self._degraded)
        lat = {}
        for kind, values in samples.items():
            arr = np.array(values) * 1e6
            p50, p99 = np.percentile(arr, (50, 99))
            lat[kind] = {"p50": float(p50), "p99": float(p99), "max": float(arr.max()), "count": int(arr.size)}
        detail = dict(self.detail)
        if degraded:
            detail["log_degraded"] = degraded
        return {**tables, "latency_us": lat, "status": status_with_degraded(self.status, degraded), "detail": detail}


def status_with_degraded(status: str, degraded) -> str:
    """``status`` with ``log_degraded:<which>`` for each degraded writer (sorted), in place of ``ok``."""
    if not degraded:
        return status
    tags = [f"log_degraded:{which}" for which in sorted(degraded)]
    return " ".join(([] if status in ("ok", "") else [status]) + tags)
