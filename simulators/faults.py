"""The fault queryable of a simulator: a msgpack request names the faults to put in force, the answer the faults in force.

Both simulators serve one (``clarke/<robot>/actuator-sim/faults``,
``clarke/<robot>/drive-sim/faults``), whether in their own process or in the bridge's.
"""

from __future__ import annotations

import msgpack

from services.runtime import Service


def serve_fault_requests(svc: Service, key: str, fields: tuple[str, ...], apply) -> None:
    """A fault queryable on ``key``: a msgpack map of ``fields`` in, ``{"ok": True, **apply(**request)}``
    out, or ``{"ok": False, "error": ...}`` for a bad request (counted, nothing changed by it)."""
    def on_query(query):
        """Apply one fault request and answer with the faults in force."""
        try:
            req = msgpack.unpackb(query.payload.to_bytes(), raw=False) if query.payload is not None else {}
            if not isinstance(req, dict):
                raise ValueError("request must be a map")
            unknown = sorted(map(str, set(req) - set(fields)))
            if unknown:
                raise ValueError(f"unknown field(s) {unknown}; known: {list(fields)}")
            reply = {"ok": True, **apply(**req)}
            svc.stats.count("events", "fault_request")
        except Exception as exc:  # a bad request gets an answer, never an exception in Zenoh's thread
            svc.stats.count("rejected", "fault_request")
            reply = {"ok": False, "error": str(exc)}
        query.reply(key, msgpack.packb(reply, use_bin_type=True))
    svc.queryable(key, on_query)
