"""Seeded generator of hostile payloads for the wire schema (the fuzz test's input).

Each payload is built from a valid message of its kind by one of a few strategies: random
bytes, random msgpack values, one field deleted or replaced (wrong type, NaN/inf, huge or
negative integers, bools, wrong lengths), bit flips in the encoded bytes, stamps outside the
time window, unknown extra fields, wrong versions, and valid messages. Deterministic for a seed.

Every payload of a stream (one key) takes that stream's next seq, hostile or not, as a
publisher's every message does: a receiver that counts what arrived exactly once infers no
loss from the seq gaps (issue 26). :attr:`Fuzzer.seq_kept` says whether the payload still
carries that seq where it can be read; :meth:`Fuzzer.take_back` returns a seq that was not sent.
"""

from __future__ import annotations

import math
import random
import time

import msgpack

from common import schema

WEIRD = [None, True, False, 0, -1, 2**63, -(2**63), 2**64 - 1, 1.5, math.nan, math.inf, -math.inf, "", "x" * 300,
         b"\x00\xff", [], {}, [None], {"a": 1}, [0.0], [0.0, 0.0, 0.0], [math.nan, 0.0], ["a", "b"], [True, False]]


def valid_fields(kind: str, joints: int) -> dict:
    return {"goal": {"position": [0.001, -0.0005]},
            "desired": {"position": [0.0, 0.0], "velocity": [0.0, 0.0], "acceleration": [0.0, 0.0]},
            "command": {"position": [0.0002, 0.0]},
            "measured": {"position": [0.0, 0.0], "joints": [0.0] * joints},
            "joints": {"joints": [0.0] * joints}}[kind]


def random_value(rng: random.Random, depth: int = 0):
    r = rng.random()
    if depth > 3 or r < 0.5:
        return rng.choice(WEIRD) if rng.random() < 0.5 else rng.choice(
            [rng.randint(-10**6, 10**6), rng.uniform(-1e3, 1e3), rng.randbytes(rng.randint(0, 8)),
             "".join(rng.choice("abcv²/*") for _ in range(rng.randint(0, 6)))])
    if r < 0.75:
        return [random_value(rng, depth + 1) for _ in range(rng.randint(0, 5))]
    return {rng.choice(["v", "seq", "stamp", "position", "joints", "k", 1]): random_value(rng, depth + 1)
            for _ in range(rng.randint(0, 5))}


class Fuzzer:
    """``next(kind, joints, stream)`` -> one payload; keeps a seq per stream (key) and the stamps."""

    def __init__(self, seed: int):
        self.rng = random.Random(seed)
        self.seqs: dict[str, int] = {}
        self.seq = 0               # the seq of the latest payload
        self.seq_kept = True       # whether it carries that seq, if it decodes at all
        self._stream: str | None = None

    def _good(self, kind: str, joints: int, stream: str | None) -> dict:
        self.seq = self.seqs[stream] = self.seqs.get(stream, 0) + 1
        self._stream = stream
        return {"v": 1, "seq": self.seq, "stamp": time.time_ns(), **valid_fields(kind, joints)}

    def take_back(self) -> None:
        """The latest payload was not sent: its stream's next payload takes its seq again."""
        self.seqs[self._stream] -= 1

    def next(self, kind: str, joints: int, stream: str | None = None) -> bytes:
        """One payload of ``kind``, the next seq of ``stream`` (None: one stream for all calls)."""
        payload = self._next(kind, joints, stream)
        try:
            decoded = msgpack.unpackb(payload, strict_map_key=False)
            self.seq_kept = not isinstance(decoded, dict) or "seq" not in decoded or decoded["seq"] == self.seq
        except Exception:
            self.seq_kept = True     # unreadable: no seq to mislead a receiver
        return payload

    def _next(self, kind: str, joints: int, stream: str | None) -> bytes:
        rng = self.rng
        good = self._good(kind, joints, stream)
        strategy = rng.randrange(9)
        if strategy == 0:
            return rng.randbytes(rng.randint(0, 80))
        if strategy == 1:
            return msgpack.packb(random_value(rng), use_bin_type=rng.random() < 0.5)
        if strategy == 2:                      # one field deleted
            del good[rng.choice(list(good))]
        elif strategy == 3:                    # one field replaced by a weird value
            good[rng.choice(list(good))] = rng.choice(WEIRD)
        elif strategy == 4:                    # one vector entry replaced
            vec = [k for k, v in good.items() if isinstance(v, list)]
            if vec:
                name = rng.choice(vec)
                good[name] = list(good[name])
                good[name][rng.randrange(len(good[name]))] = rng.choice(WEIRD)
        elif strategy == 5:                    # bit flips in the encoded message
            data = bytearray(msgpack.packb(good))
            for _ in range(rng.randint(1, 4)):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            return bytes(data)
        elif strategy == 6:                    # outside the time window
            good["stamp"] += rng.choice([-1, 1]) * rng.choice([10**9, 10**10, 10**17])
            good["stamp"] = max(0, good["stamp"])
        elif strategy == 7:                    # unknown fields, wrong version
            good[rng.choice(["extra", "v2", "position_"])] = random_value(rng)
            if rng.random() < 0.5:
                good["v"] = rng.choice([0, 2, 255])
        # strategy 8: valid as it is
        try:
            return msgpack.packb(good, use_bin_type=True)
        except (TypeError, ValueError, OverflowError):
            return rng.randbytes(8)


def acceptable(kind: str, payload: bytes, joints: int | None, max_age_s: float = 0.5, max_future_s: float = 0.05) -> bool:
    """Whether a receiver could accept ``payload`` (schema and time window; ordering aside)."""
    try:
        msg = schema.decode(kind, payload, joints=joints)
    except Exception:
        return False
    now = time.time_ns()
    return now - max_age_s * 1e9 <= msg["stamp"] <= now + max_future_s * 1e9
