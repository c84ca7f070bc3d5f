"""10,000 EMCY frames against the CANopen master: counted exactly, and a few log lines (issue 26.4).

Before the rate limit every EMCY was one WARNING line (10,005 lines for 10,000 frames). In-process on
python-can's virtual bus: the master's seam bus with a receive thread as the bridge has, and a
second bus on the channel as the babbling drive. The log is the process's one handler, set up as
every ``clarke`` process sets it up (:func:`services.log_format.configure`).
"""

from __future__ import annotations

import logging
import re
import struct
import threading
import time
import uuid

import can

from common.drives import robot_drives
from common.robot import paper_demo
from robot_bridge.bus import open_bus
from robot_bridge.canopen402.master import CanopenMaster
from services.log_format import configure
from services.stats import Stats

FRAMES = 10_000
MAX_GROWTH_BYTES = 4096
CODES = (0x2310, 0x4210, 0x3210, 0x8611, 0x5530)    # over-current, temperature, over-voltage, following error, EEPROM


def test_an_emcy_flood_is_counted_exactly_and_logged_a_few_times(capsys):
    root = logging.getLogger()
    saved = root.handlers[:], root.level
    channel = f"emcy-{uuid.uuid4().hex}"
    bus = open_bus("virtual", channel)
    drive_bus = can.Bus(interface="virtual", channel=channel)
    stats = Stats()
    robot = paper_demo(1)
    master = CanopenMaster(bus, robot_drives(robot), 0.01, 0.1, stats=stats)
    nodes = [d.node_id for d in robot_drives(robot)]
    stop = threading.Event()

    def receive():
        while not stop.is_set():
            got = bus.recv(0.05)
            if got is not None:
                master.notify(*got)

    rx = threading.Thread(target=receive, daemon=True)
    try:
        configure(logging.INFO)
        capsys.readouterr()
        rx.start()
        deadline = time.monotonic() + 60

        def counted():
            return stats.snapshot()["events"].get("emcy", 0)
        for i in range(FRAMES):
            payload = struct.pack("<HB5s", CODES[i % len(CODES)], 0x01, bytes(5))
            drive_bus.send(can.Message(arbitration_id=0x80 + nodes[i % len(nodes)], data=payload,
                                       is_extended_id=False))
            while i + 1 - counted() > 1000 and time.monotonic() < deadline:   # within the seam's queue (4096)
                time.sleep(0.002)
        while counted() < FRAMES and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.2)
        assert bus.overflows == 0 and counted() == FRAMES
        written = capsys.readouterr().err
        assert len(written.encode()) < MAX_GROWTH_BYTES, \
            f"{len(written.encode())} bytes, {written.count(chr(10))} lines for {FRAMES} EMCY frames"
        from services import log_limit
        log_limit.flush()           # what a process writes at exit
        lines = [line for line in (written + capsys.readouterr().err).splitlines() if "EMCY from" in line]
        total = 0
        for line in lines:
            summary = re.search(r"suppressed (\d+) like this in the last [\d.]+ s, the last: ", line)
            more = re.search(r"\((\d+) more like this in the last [\d.]+ s\)$", line)
            total += int(summary.group(1)) if summary else 1 + (int(more.group(1)) if more else 0)
        assert total == FRAMES and len(lines) <= 3, lines
        assert len(master.detail()["emcy"]) == 8     # the latest, bounded
        from robot_bridge.canopen402.master import EMCY_KEPT
        kept = {len(node.emcy.log) for node in master.network.nodes.values()}
        assert kept and max(kept) <= EMCY_KEPT, f"the canopen library keeps {sorted(kept)} EMCY entries per drive"
    finally:
        stop.set()
        if rx.is_alive():
            rx.join(5)
        drive_bus.shutdown()
        bus.close()
        root.handlers[:] = saved[0]
        root.setLevel(saved[1])
