"""The log rate limit (services/log_limit.py): per kind the first line, then at most one line with an
exact count per interval; kinds kept apart by logger, level and template; bounded under any flood."""

from __future__ import annotations

import io
import logging
import re
import threading

import numpy as np
import pytest

from services import log_limit
from services.log_limit import RateLimit

COUNT = re.compile(r"\((\d+) more (?:like this|of other kinds from this logger) in the last [\d.]+ s\)$")
SUMMARY = re.compile(r"^suppressed (\d+) (?:like this|of other kinds from this logger) in the last [\d.]+ s, the last: ")


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class Rig:
    """A logger whose one handler carries a RateLimit on a clock the test moves."""

    def __init__(self, interval_s: float = 10.0, max_kinds: int = log_limit.MAX_KINDS, clock=None):
        self.clock = clock or Clock()
        self.out = io.StringIO()
        self.handler = logging.StreamHandler(self.out)
        self.handler.setFormatter(logging.Formatter("%(name)s %(levelname)s %(message)s"))
        self.limit = RateLimit(interval_s, max_kinds, clock=self.clock).attach(self.handler)
        self.log = logging.getLogger(f"test.log_limit.{id(self)}")
        self.log.handlers[:] = [self.handler]
        self.log.propagate = False
        self.log.setLevel(logging.DEBUG)

    def lines(self) -> list[str]:
        return self.out.getvalue().splitlines()


def accounted(lines: list[str]) -> int:
    """The lines logged that ``lines`` account for: each written event plus every count."""
    total = 0
    for line in lines:
        message = line.split(" ", 2)[2]
        summary = SUMMARY.match(message)
        if summary:
            total += int(summary.group(1))
            continue
        total += 1
        count = COUNT.search(message)
        if count:
            total += int(count.group(1))
    return total


def test_the_first_line_is_written_and_the_rest_of_the_interval_only_counted():
    rig = Rig()
    for i in range(1000):
        rig.log.warning("EMCY from %s: code %s", "S0J1", i)
        rig.clock.t += 0.001
    assert rig.lines() == [f"{rig.log.name} WARNING EMCY from S0J1: code 0"]
    assert rig.limit.suppressed == 999


def test_the_next_line_after_the_interval_carries_the_exact_count():
    rig = Rig()
    for i in range(1234 + 1):
        rig.log.error("frame %d rejected", i)
    rig.clock.t += 10.0
    rig.log.error("frame %d rejected", 99999)
    lines = rig.lines()
    assert len(lines) == 2
    assert lines[1].endswith("frame 99999 rejected (1234 more like this in the last 10.0 s)"), lines[1]
    assert accounted(lines) == 1236


def test_a_pending_count_is_written_when_due_and_at_exit():
    rig = Rig()
    for i in range(500):
        rig.log.warning("drive %s: EMCY %d", "S0J2", i)
    rig.clock.t += 5.0
    rig.limit.flush_due()                       # not due yet
    assert len(rig.lines()) == 1
    rig.clock.t += 5.0
    rig.limit.flush_due()
    lines = rig.lines()
    assert len(lines) == 2 and lines[1].split(" ", 2)[2] == \
        "suppressed 499 like this in the last 10.0 s, the last: drive S0J2: EMCY 499", lines[1]
    for i in range(7):
        rig.log.warning("drive %s: EMCY %d", "S0J2", i)
    rig.limit.flush()                           # at exit: whatever is pending, due or not
    lines = rig.lines()
    assert len(lines) == 3 and SUMMARY.match(lines[2].split(" ", 2)[2]).group(1) == "7"
    assert accounted(lines) == 507


def test_a_due_count_is_written_with_any_later_line_of_another_kind():
    rig = Rig()
    for _ in range(300):
        rig.log.error("unknown channel %d", 77)
    rig.clock.t += 11.0
    rig.log.info("service ready")
    lines = rig.lines()
    assert len(lines) == 3, lines
    assert SUMMARY.match(lines[1].split(" ", 2)[2]).group(1) == "299" and lines[2].endswith("service ready")


def test_at_most_one_line_per_kind_per_interval_over_a_long_flood_and_every_line_counted():
    rig = Rig(interval_s=10.0)
    rng = np.random.default_rng(26)
    gaps = rng.exponential(0.002, 60_000)       # about 120 s of a 500/s flood
    for i, gap in enumerate(gaps):
        rig.clock.t += float(gap)
        rig.log.warning("EMCY from %s", f"S{i % 4}J{i % 5}")
    rig.limit.flush()
    lines = rig.lines()
    duration = float(gaps.sum())
    assert len(lines) <= 2 + duration / 10.0, (len(lines), duration)
    assert accounted(lines) == 60_000


def test_kinds_are_logger_level_and_template_not_the_formatted_text():
    rig = Rig()
    other = logging.getLogger(rig.log.name + ".other")
    for i in range(100):
        rig.log.warning("EMCY from %s", f"S0J{i}")                        # one template, many texts
        rig.log.error("EMCY from %s", f"S0J{i}")                          # another level
        other.warning("EMCY from %s", f"S0J{i}")                          # another logger
        rig.log.warning("heartbeat lost: %s", f"S0J{i}")                 # another template
        rig.log.error(f"Received message for unknown channel: {i}")        # formatted: numbers as '#'
        rig.log.error(f"Error sending message to client 127.0.0.1:{40000 + i}: IO error: Broken pipe (os error 32)")
    messages = [line.split(" ", 2)[2] for line in rig.lines()]
    assert messages == ["EMCY from S0J0", "EMCY from S0J0", "EMCY from S0J0", "heartbeat lost: S0J0",
                        "Received message for unknown channel: 0",
                        "Error sending message to client 127.0.0.1:40000: IO error: Broken pipe (os error 32)"]
    assert log_limit.template(logging.LogRecord("x", 40, "", 0, "Unregistered client 10.0.0.7:5123", None, None)) \
        == "Unregistered client #.#.#.#:#"


def test_texts_that_differ_in_words_cannot_grow_the_table_or_the_log():
    """Beyond max_kinds, a logger and level share one kind: 10,000 distinct words stay a few lines."""
    rig = Rig(max_kinds=16)
    rng = np.random.default_rng(4)
    letters = np.array(list("ghijklmnopqrstuvwxyz"))
    for _ in range(10_000):
        rig.log.error("unknown key " + "".join(rng.choice(letters, 12)))
    rig.limit.flush()
    lines = rig.lines()
    assert len(lines) == 16 + 2 and len(rig.limit.totals()) == 17
    assert lines[-1].split(" ", 2)[2].startswith("suppressed 9983 of other kinds from this logger")  # 16 kinds, the shared one's first
    assert accounted(lines) == 10_000


def test_counts_stay_exact_when_many_threads_log_at_once():
    rig = Rig(interval_s=3600.0, clock=__import__("time").monotonic)
    threads, per_thread = 8, 5_000
    start = threading.Barrier(threads)

    def flood(n):
        start.wait()
        for i in range(per_thread):
            rig.log.error("Received message for unknown channel: %d", i)
            rig.log.warning("client %d vanished", n)

    workers = [threading.Thread(target=flood, args=(n,)) for n in range(threads)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert len(rig.lines()) == 2
    rig.limit.flush()
    lines = rig.lines()
    assert len(lines) == 4 and accounted(lines) == 2 * threads * per_thread
    assert sum(rig.limit.totals().values()) == 2 * threads * per_thread


def test_the_interval_has_a_range():
    for bad in (0, 0.01, -1, float("nan"), float("inf"), 1e5):
        with pytest.raises(ValueError, match="log_interval_s"):
            RateLimit(bad)


def test_configure_puts_the_limit_on_the_processs_one_handler(capsys):
    """Every clarke process: the root handler bounds any logger, a library's too."""
    from services.log_format import configure

    root = logging.getLogger()
    saved = root.handlers[:], root.level
    try:
        configure(logging.WARNING, interval_s=10.0)
        lib = logging.getLogger("foxglove.websocket.connected_client")
        for i in range(20_000):
            lib.error(f"Received message for unknown channel: {i}")
        log_limit.flush()
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 2 and err[0].endswith("Received message for unknown channel: 0")
        assert "suppressed 19999 like this" in err[1]
        assert log_limit.active().suppressed == 19_999
    finally:
        root.handlers[:], _ = saved
        root.setLevel(saved[1])


def test_log_interval_s_is_a_setting_with_its_range():
    from common.config import load_settings
    from common.errors import ConfigError

    settings, _ = load_settings(environ={"CLARKE_LOG_INTERVAL_S": "2.5"})
    assert settings.log_interval_s == 2.5
    for bad in ("0.01", "1e5", "nan"):
        with pytest.raises(ConfigError, match=r"log_interval_s \(CLARKE_LOG_INTERVAL_S\)"):
            load_settings(environ={"CLARKE_LOG_INTERVAL_S": bad})


def test_set_interval_changes_the_processs_limiter():
    handler = logging.StreamHandler(io.StringIO())
    try:
        limiter = log_limit.install(handler, 10.0)
        log_limit.set_interval(0.5)
        assert limiter.interval_s == 0.5 and log_limit.active() is limiter
    finally:
        log_limit.install(handler, log_limit.DEFAULT_INTERVAL_S)


def test_a_log_kind_keeps_lines_about_different_nodes_apart_through_the_services_adapter():
    """One template about 20 nodes: each node's first line is written (the operator sees which went silent),
    each node's repeats are limited; the service's logger passes the call's log_kind along with its fields."""
    from services.runtime import FieldsAdapter

    rig = Rig()
    log = FieldsAdapter(rig.log, {"robot": "demo", "service": "bridge", "segments": "0-3"})
    nodes = [(s, j) for s in range(4) for j in range(5)]
    for _ in range(50):
        for node in nodes:
            log.error("node S%dJ%d silent", *node, extra={"log_kind": node})
    lines = rig.lines()
    assert [line.split(" ", 2)[2] for line in lines] == [f"node S{s}J{j} silent" for s, j in nodes]
    assert rig.limit.totals()[(rig.log.name, logging.ERROR, "node S%dJ%d silent")] == 50 * len(nodes)
    rig.clock.t += 10.0
    rig.limit.flush_due()                   # each node's 49 repeats in one summary line of its own
    lines = rig.lines()
    assert len(lines) == 2 * len(nodes) and accounted(lines) == 50 * len(nodes)
    assert all(f"node S{s}J{j} silent" in "\n".join(lines[len(nodes):]) for s, j in nodes)
