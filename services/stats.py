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
    """

    def __init__(self):
        self._lock = threading.Lock()
        self.received: dict[str, int] = {}
        self.published: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self.dropped: dict[str, int] = {}
        self.events: dict[str, int] = {}
        self._latency: dict[str, deque] = {}
        self.status = "starting"
        self.detail: dict[str, Any] = {}

    def count(self, table: str, name: str, n: int = 1) -> None:
        """Add ``n`` to ``name`` in ``table``."""
        with self._lock:
            d = getattr(self, table)
            d[name] = d.get(name, 0) + n

    def latency(self, kind: str, seconds: float) -> None:
        """Keep one latency sample of ``kind`` (the last 2000)."""
        with self._lock:
            self._latency.setdefault(kind, deque(maxlen=2000)).append(seconds)

    def snapshot(self) -> dict:
        """Copies of every table, the latency percentiles, status and detail.

        The tables are copied under the lock and the percentiles computed after it is released:
        the control path's :meth:`count` and :meth:`latency` never wait for the sort (about a
        millisecond per second of a controller's samples, issue 12).
        """
        with self._lock:
            samples = {kind: list(values) for kind, values in self._latency.items() if values}
            tables = {"received": dict(self.received), "published": dict(self.published),
                      "rejected": dict(self.rejected), "dropped": dict(self.dropped), "events": dict(self.events)}
        lat = {}
        for kind, values in samples.items():
            arr = np.array(values) * 1e6
            p50, p99 = np.percentile(arr, (50, 99))
            lat[kind] = {"p50": float(p50), "p99": float(p99), "max": float(arr.max()), "count": int(arr.size)}
        return {**tables, "latency_us": lat, "status": self.status, "detail": dict(self.detail)}
