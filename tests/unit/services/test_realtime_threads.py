"""Service.make_realtime: once per OS thread, also on Zenoh's own threads (issue 12).

Event inputs run their callbacks on the Zenoh thread that received the sample
(``indirect=False``). Such a thread gets a fresh Python thread state, and so a fresh
``threading.local``, for every call: a once-per-thread rule kept in thread-local state would
call ``sched_setscheduler`` (and log) for every message. These tests count the calls.
"""

from __future__ import annotations

import os
import threading
import time

import zenoh

from common.config import Settings
from common.robot import paper_demo
from services.runtime import Service

from zenoh_harness import free_port


def service(monkeypatch, priority: int) -> tuple[Service, list[int]]:
    calls: list[int] = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda pid, policy, param: calls.append(threading.get_native_id()))
    return Service("rt-test", paper_demo(1), Settings(realtime_priority=priority), [0], handle_signals=False), calls


def test_each_thread_is_made_realtime_once(monkeypatch):
    svc, calls = service(monkeypatch, 50)
    for _ in range(3):
        svc.make_realtime()
    worker = threading.Thread(target=lambda: [svc.make_realtime() for _ in range(3)])
    worker.start()
    worker.join()
    assert len(calls) == 2 and calls[0] == threading.get_native_id() and calls[1] != calls[0]


def test_priority_zero_never_touches_the_scheduler(monkeypatch):
    svc, calls = service(monkeypatch, 0)
    svc.make_realtime()
    assert calls == []


def _config(**entries) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    for key, value in entries.items():
        conf.insert_json5(key, value)
    return conf


def test_callbacks_on_zenohs_own_threads_are_made_realtime_once_per_thread_not_per_message(monkeypatch):
    svc, calls = service(monkeypatch, 50)
    endpoint = f'["tcp/127.0.0.1:{free_port()}"]'
    seen: list[int] = []
    local = threading.local()
    fresh_states = []

    def on_sample(_sample):
        fresh_states.append(not hasattr(local, "mark"))
        local.mark = True
        seen.append(threading.get_native_id())
        svc.make_realtime()

    with zenoh.open(_config(**{"listen/endpoints": endpoint})) as rx, \
            zenoh.open(_config(**{"connect/endpoints": endpoint})) as tx:
        sub = rx.declare_subscriber("rt-test/k", zenoh.handlers.Callback(on_sample, indirect=False))
        pub = tx.declare_publisher("rt-test/k")
        deadline = time.monotonic() + 10
        while len(seen) < 30 and time.monotonic() < deadline:
            pub.put(b"x")
            time.sleep(0.01)
        sub.undeclare()
    assert len(seen) >= 30, f"only {len(seen)} samples arrived"
    assert sum(fresh_states) > 1, "Zenoh kept the callback's thread-local state: this test no longer shows the case"
    assert sorted(calls) == sorted(set(seen)), f"{len(calls)} scheduler calls for {len(set(seen))} threads"
