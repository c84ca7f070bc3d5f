"""CANopen master of a robot's CiA 402 drives: start-up, the cyclic SYNC/PDO exchange, supervision.

Built on the ``canopen`` package (object dictionary from the shipped EDS, SDO client, NMT,
PDO maps, EMCY consumer), with its network routed through this project's bus seam
(:class:`_SeamNetwork`: frames leave by :meth:`robot_bridge.bus.CanBus.send`, so they are in
the bus log, and enter by :meth:`CanopenMaster.notify` from the bridge's receive thread).

Start-up (:meth:`CanopenMaster.start`; docs/canopen.md shows it as a timeline of frames):

1. NMT reset communication (broadcast), then every node's boot-up message, within a bounded
   time; the error names the missing nodes.
2. SDO configuration per node, all nodes at once: RPDO1 = controlword 0x6040 + target
   position 0x607A, TPDO1 = statusword 0x6041 + position actual 0x6064, both synchronous
   (transmission type 1); producer heartbeat 0x1017; modes of operation 0x6060 = 8 (cyclic
   synchronous position, checked on 0x6061); interpolation period 0x60C2 = the sample time;
   following error window 0x6065. A refused SDO names node, object and abort code.
3. The master consumes the heartbeats (:class:`~robot_bridge.node_monitor.NodeMonitor`: silent
   after 1.5 periods).
4. NMT start (broadcast).
5. Each drive through the CiA 402 state machine to Operation enabled (Shutdown, Switch on,
   Enable operation) by SDO, each step checked on the statusword, within a bounded time; the
   error names the node and the state it stayed in. Before that the drive's target position is
   set to its actual position, so enabling moves nothing.

Cyclic (:meth:`CanopenMaster.cycle`, once per sample): an RPDO1 to every drive in Operation
enabled with the latest target, then SYNC (COB-ID 0x080). The drives act on the SYNC and answer
with TPDO1; each answer gives the joint's position to ``on_position``. A drive whose answer to
the previous SYNC has not been read yet gets no RPDO1 in that cycle (its statusword may be stale).

Supervision: a drive whose statusword shows Fault (bit 3) or a following error (bit 13), a
heartbeat timeout, a heartbeat that reports an NMT state other than operational (a stopped or
pre-operational drive sends no PDOs), a boot-up message during the run (a reboot), or a frame
that only a second master or a babbling node would send (:mod:`robot_bridge.canopen402.watch`:
a SYNC, NMT command or RPDO to its drives that the master did not send, more TPDOs than SYNCs;
``fault_on_foreign``, default on) faults the robot: every
drive still enabled gets Quick stop (controlword 0x0002, target = its actual position) at
once, only once, and no RPDO goes to a drive that is not in Operation enabled. EMCY frames are
decoded and counted. :meth:`CanopenMaster.reset_faults` is the only way back: a fault-reset
edge (0x6040 bit 7) on faulted drives, re-configuration of rebooted ones, then the start-up's
step 5 for every drive.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from importlib import resources

import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from common.drives import BRIDGE_NODE_ID, JointDrive
from common.errors import ClarkeError

from ..bus import BusError, CanBus
from ..clarke_can.can_ids import Frame
from . import cia402
from .watch import FOREIGN_TEXT, BusWatch, drive_seen, tpdo_window

log = logging.getLogger(__name__)
EMCY_KEPT = 64   # EMCY frames the canopen library keeps per drive (its log and active lists)

#: SDO abort codes (CiA 301) named in errors.
ABORT_CODES = {
    0x05040000: "SDO protocol timed out", 0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write-only object", 0x06010002: "attempt to write a read-only object",
    0x06020000: "object does not exist", 0x06040041: "object cannot be mapped to the PDO",
    0x06040042: "PDO length exceeded", 0x06060000: "access failed due to a hardware error",
    0x06070010: "data type does not match", 0x06090011: "sub-index does not exist",
    0x06090030: "value range exceeded", 0x08000000: "general error",
    0x08000020: "data cannot be stored or transferred", 0x08000021: "local control prevents it",
    0x08000022: "device state prevents it",
}


#: The master's own node id: it produces a heartbeat that every drive consumes (0x1016), so a
#: drive stops by itself when the bridge dies.
MASTER_NODE_ID = BRIDGE_NODE_ID
#: The drives' consumer timeout of the master's heartbeat, in heartbeat periods.
MASTER_HEARTBEAT_TIMEOUT_PERIODS = 3


#: RPDO1 (controlword u16, target position i32) and TPDO1 (statusword u16, position actual
#: i32) as _configure maps them: little-endian, 6 bytes.
PDO_LAYOUT = struct.Struct("<Hi")


def eds_path() -> str:
    """The shipped EDS of the simulated drive (``robot_bridge/canopen402/data/clarke_drive.eds``)."""
    return str(resources.files("robot_bridge.canopen402").joinpath("data/clarke_drive.eds"))


class StartupError(ClarkeError):
    """The drives did not reach Operation enabled; the message names node and reason."""


class _SeamNetwork(canopen.Network):
    """A canopen network whose frames go through a :class:`CanBus` (canopen's documented hook)."""

    def __init__(self, bus: CanBus, on_send_error):
        super().__init__(None)
        self.seam, self.on_send_error = bus, on_send_error

    def send_message(self, can_id: int, data, remote: bool = False) -> None:
        """Put one frame on the seam; a failed send is reported, never raised into canopen."""
        try:
            self.seam.send(Frame(can_id, bytes(data), False, False))
        except BusError as exc:
            self.on_send_error(exc)
            raise


class Drive:
    """One drive as the master sees it (state from the latest statusword)."""

    def __init__(self, joint: JointDrive, node: canopen.RemoteNode):
        self.joint, self.node = joint, node
        self.state: cia402.State | None = None   # as its latest statusword (TPDO or SDO) says
        self.nmt: int | None = None              # NMT state of its latest heartbeat
        self.nmt_rx_s = 0.0                      # bus time of its latest heartbeat (0: none yet)
        self.actual_counts: int | None = None
        self.target_counts: int | None = None
        self.status_rx_s = 0.0                   # bus time of its latest statusword (TPDO1 or SDO; 0: none yet)
        self.enabled = False                # brought to operation enabled by the master, not stopped since
        self.needs_config = False           # rebooted: configure again before enabling
        self.rpdo_cob_id = cia402.RPDO1_BASE + joint.node_id

    @property
    def commandable(self) -> bool:
        """Enabled by the master, reporting Operation enabled, and with a target: it may get an RPDO1."""
        return self.enabled and self.state is cia402.State.OPERATION_ENABLED and self.target_counts is not None

    @property
    def key(self) -> tuple[int, int]:
        """(segment, joint)."""
        return self.joint.segment, self.joint.joint

    @property
    def name(self) -> str:
        """``S<s>J<j> (node <id>)``."""
        return f"{self.joint.name} (node {self.joint.node_id})"


class CanopenMaster:
    """The bridge's CANopen side for a set of drives on one bus."""

    def __init__(self, bus: CanBus, drives: list[JointDrive], sample_time_s: float, heartbeat_period_s: float,
                 on_position=None, on_heartbeat=None, on_fault=None, stats=None, eds: str | None = None,
                 sdo_timeout_s: float = 0.5, fault_on_foreign: bool = True):
        """``on_position(key, metres, rx_s)``, ``on_heartbeat(key, monotonic_s)`` and
        ``on_fault(key, reason)`` (key None: the bus, not one drive) are called from the receive
        thread; ``stats`` counts events. ``fault_on_foreign``: a foreign frame (a second master,
        a babbling node) faults the robot; off, it is only counted and logged once per kind."""
        self.sample_time_s, self.heartbeat_period_s = sample_time_s, heartbeat_period_s
        self.on_position = on_position or (lambda key, m, t: None)
        self.on_heartbeat = on_heartbeat or (lambda key, t: None)
        self.on_fault = on_fault or (lambda key, reason: None)
        self.stats = stats
        self.lock = threading.Lock()
        self.network = _SeamNetwork(bus, lambda exc: self._count("events", "send_failed"))
        self.drives: dict[int, Drive] = {}
        path = eds or eds_path()
        for joint in drives:
            node = canopen.RemoteNode(joint.node_id, canopen.import_od(path, joint.node_id))
            node.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
            self.network.add_node(node)
            drive = self.drives[joint.node_id] = Drive(joint, node)
            # TPDO1 straight from canopen's dispatch: the mapping is the one _configure writes
            # (PDO_LAYOUT), so the payload unpacks with one precompiled struct.
            self.network.subscribe(cia402.TPDO1_BASE + joint.node_id,
                                   lambda can_id, data, ts, d=drive: self._on_tpdo(d, data, ts))
            node.emcy.add_callback(lambda e, d=drive, n=node: self._on_emcy(d, e, n.emcy))
            self.network.subscribe(cia402.HEARTBEAT_BASE + joint.node_id,
                                   lambda can_id, data, ts, d=drive: self._on_heartbeat(d, data, ts))
        self._by_key = {d.key: d for d in self.drives.values()}
        self.fault_on_foreign = fault_on_foreign
        self.watch = BusWatch(self.drives, MASTER_NODE_ID, tpdo_window(sample_time_s, heartbeat_period_s))
        # Wall times of the latest SYNCs: a statusword older than the oldest is no longer current.
        self._sync_times: deque[float] = deque(maxlen=self.watch.window)
        if MASTER_NODE_ID in self.drives:
            raise StartupError(f"node id {MASTER_NODE_ID} is the bridge's own (its heartbeat); give "
                               f"{self.drives[MASTER_NODE_ID].name} another node id in [segments.drives]")
        self.faults: dict[str, str] = {}     # S<s>J<j> -> reason; non-empty: the robot is stopped
        self.emcy: list[dict] = []           # the latest EMCY frames, newest last
        self.started = False
        self.phase = "CANopen start-up"     # names what failed in errors
        self.resetting = False              # reset_faults running: no RPDO
        self.cycle_lock = threading.Lock()  # one RPDO pass at a time (cycle, quick_stop_all)
        self._boot_seen: set[int] = set()
        self.sync_sent = 0
        self.last_sync_s = 0.0              # wall time just before the latest SYNC (0: none yet)
        self.held_stale = 0                 # RPDOs held back: the statusword after the last SYNC not read yet

    # ------------------------------------------------------------ plumbing
    def _count(self, group: str, name: str) -> None:
        if self.stats is not None:
            self.stats.count(group, name)

    def notify(self, frame: Frame, rx_s: float) -> None:
        """Feed one received frame to canopen (called by the bridge's receive thread)."""
        if frame.is_extended_id:
            self._count("events", "foreign_frame")
            return
        kind = self.watch.frame(frame.arbitration_id)
        if kind is not None:   # only this master may send it: nothing for canopen to act on
            self._foreign(kind, frame.arbitration_id,
                          self.drives.get(frame.arbitration_id - cia402.RPDO1_BASE) if kind == "foreign_rpdo" else None)
            return
        self.network.notify(frame.arbitration_id, frame.data, rx_s)

    # ------------------------------------------------------------ receive side
    def _on_heartbeat(self, drive: Drive, data: bytes, timestamp: float = 0.0) -> None:
        if not data:
            return
        drive.nmt, drive.nmt_rx_s = data[0], timestamp or time.time()
        # When it was on the bus, on the monotonic clock (the frame's receive stamp is wall time).
        # A boot-up message counts as heard too: the drive's next heartbeat follows it by a
        # whole period, and the last one before the reboot may be a period older still.
        now = time.monotonic()
        self.on_heartbeat(drive.key, now - max(0.0, time.time() - timestamp) if timestamp > 0 else now)
        if data[0] == cia402.NMT_BOOTUP:
            self._boot_seen.add(drive.joint.node_id)
            if self.started:
                self._count("events", "drive_reboot")
                drive.needs_config = True
                drive.state = None
                self._fault(drive, "reboot")
            return
        if self.started and data[0] != cia402.NMT_OPERATIONAL:   # stopped or pre-operational: no PDOs
            self._fault(drive, "nmt_state")

    def _on_tpdo(self, drive: Drive, data, timestamp: float) -> None:
        if len(data) != PDO_LAYOUT.size:
            self._count("rejected", "tpdo_length")
            return
        if self.watch.tpdo(drive.joint.node_id):   # more TPDOs than SYNCs: a babbling node, a second master
            self._foreign("extra_tpdo", cia402.TPDO1_BASE + drive.joint.node_id, drive)
        statusword, counts = PDO_LAYOUT.unpack_from(data)
        state = cia402.state_of(statusword)
        drive.actual_counts = counts
        drive.state = state
        drive.status_rx_s = timestamp or time.time()    # after the state: cycle() reads it first
        if self.started and drive.enabled:
            if statusword & cia402.SW_FOLLOWING_ERROR:
                self._fault(drive, "following_error")
            elif state in (cia402.State.FAULT, cia402.State.FAULT_REACTION_ACTIVE):
                self._fault(drive, "drive_fault")
            elif state is not cia402.State.OPERATION_ENABLED:   # left it without being told
                self._fault(drive, "not_enabled")
        self.on_position(drive.key, drive.joint.metres(counts), timestamp or time.time())

    def _on_emcy(self, drive: Drive, entry, consumer=None) -> None:
        """One EMCY frame: counted, kept among the last 8, logged (rate-limited per kind, services/log_limit.py).

        ``consumer`` is the canopen library's ``EmcyConsumer`` of the drive, which appends every
        frame to its ``log`` and ``active`` lists and never trims them: a flood would grow the
        master's memory without bound, so both are cut to their last :data:`EMCY_KEPT` entries.
        """
        self._count("events", "emcy")
        if consumer is not None:
            with consumer.emcy_received:
                del consumer.log[:-EMCY_KEPT]
                del consumer.active[:-EMCY_KEPT]
        record = {"drive": drive.joint.name, "node": drive.joint.node_id, "code": f"0x{entry.code:04X}",
                  "register": f"0x{entry.register:02X}", "name": cia402.emcy_name(entry.code)}
        with self.lock:
            self.emcy = (self.emcy + [record])[-8:]
        log.warning("EMCY from %s: %s (code %s, register %s)", drive.name, record["name"], record["code"],
                    record["register"])

    def heartbeat_lost(self, key: tuple[int, int]) -> None:
        """The bridge's node monitor judged a drive silent: the robot stops."""
        drive = self._by_key.get(key)
        if drive is not None and self.started:
            self._fault(drive, "heartbeat")

    def _foreign(self, kind: str, cob_id: int, drive: Drive | None = None) -> None:
        """A frame that only a second master or a babbling node sends (counted): a fault of the
        drive it concerns, or of ``bus``, when ``fault_on_foreign`` and the drives run."""
        self._count("events", kind)
        what = f"{FOREIGN_TEXT[kind]} (COB-ID 0x{cob_id:03X})"
        if self.fault_on_foreign and self.started:
            self._fault(drive, kind, what)
        elif self.watch.counts[kind] == 1:
            log.error("CANopen: %s on the bus: a second master or a babbling node? Not a fault (%s)", what,
                      "fault_on_foreign is off" if self.started else "during start-up")

    def _fault(self, drive: Drive | None, reason: str, what: str = "") -> None:
        """Fault ``drive`` (None: the bus, named ``bus``) for ``reason``: quick stop of every drive, once."""
        name = drive.joint.name if drive is not None else "bus"
        with self.lock:
            new = name not in self.faults
            self.faults.setdefault(name, reason)
            if drive is not None:
                drive.enabled = False     # the faulted drive itself gets nothing more
        if new:
            self._count("events", f"fault_{reason}")
            log.error("%s: %s: quick stop of every drive", f"drive {drive.name}" if drive is not None else "CANopen bus",
                      what or reason.replace("_", " "))
            self.quick_stop_all()
            self.on_fault(drive.key if drive is not None else None, reason)

    def quick_stop_all(self) -> None:
        """Quick stop now, not at the next cycle: an RPDO1 with controlword 0x0002 and the actual
        position to every drive still enabled. (A drive acts on a synchronous RPDO at the next
        SYNC, so the stop takes effect within one sample either way; sending it at once keeps
        the receive path's delay out of it.) Each drive gets it once; nothing follows."""
        with self.cycle_lock:
            for drive in self.drives.values():
                self._send_rpdo(drive, stop=True)

    # ------------------------------------------------------------ cyclic
    def heartbeat(self) -> None:
        """The master's heartbeat (0x700 + MASTER_NODE_ID, operational), once per heartbeat period."""
        try:
            self.network.send_message(cia402.HEARTBEAT_BASE + MASTER_NODE_ID, bytes([cia402.NMT_OPERATIONAL]))
        except BusError:
            pass

    def set_target(self, key: tuple[int, int], counts: int) -> None:
        """The target of a joint for the next cycle (counts, within int32 by JointDrive.counts)."""
        self._by_key[key].target_counts = counts

    def cycle(self) -> None:
        """RPDO1 to every drive the master enabled and whose statusword shows Operation enabled;
        while the robot is faulted, each of them gets Quick stop once (and nothing after), then SYNC.

        A target goes only to a drive whose answer to the previous SYNC has been read: its TPDO1
        was received after that SYNC went out (bus times). Otherwise the statusword the master
        holds may be one cycle old while the drive's newer one (Fault, say) waits in the receive
        path of a busy machine; that drive gets nothing this cycle (it keeps its last target) and
        ``held_stale`` counts it. On a bus where the receive thread keeps up, the TPDO1 arrives
        within a frame time of the SYNC and nothing is held. A quick stop is never held."""
        with self.cycle_lock:
            faulted = bool(self.faults)
            since = self.last_sync_s
            for drive in self.drives.values():
                if self.resetting:
                    break
                if not faulted and since > 0.0 and drive.status_rx_s <= since:
                    self._hold(drive)
                    continue
                if not self._send_rpdo(drive, stop=faulted):
                    return
        try:
            self.last_sync_s = time.time()
            self._sync_times.append(self.last_sync_s)
            self.watch.sync_sent()    # before it goes out: the answers may be read before transmit returns
            self.network.sync.transmit()
            self.sync_sent += 1
        except BusError:
            pass

    def _hold(self, drive: Drive) -> None:
        """No RPDO for ``drive`` this cycle: its statusword is older than the last SYNC."""
        if not drive.commandable:
            return
        self.held_stale += 1
        self._count("events", "rpdo_held_stale_status")
        if self.held_stale in (1, 10, 100, 1000, 10000):
            log.warning("drive %s: no statusword read since the last SYNC: its target held back this cycle "
                        "(%d so far: the receive path lags)", drive.name, self.held_stale)

    def _send_rpdo(self, drive: Drive, stop: bool) -> bool:
        """RPDO1 to ``drive`` if the master enabled it and it reports operation enabled; with
        ``stop``, Quick stop at its actual position, after which it is no longer enabled (under
        ``cycle_lock``). False when the bus refused the frame."""
        if not drive.commandable:
            return True
        if stop:
            drive.enabled = False
            if drive.actual_counts is not None:
                drive.target_counts = drive.actual_counts
            self._count("events", "quick_stop_sent")
        control = cia402.CW_QUICK_STOP if stop else cia402.CW_ENABLE_OPERATION
        try:
            self.network.send_message(drive.rpdo_cob_id, PDO_LAYOUT.pack(control, drive.target_counts))
        except BusError:
            return False
        return True

    # ------------------------------------------------------------ start-up
    def start(self, boot_timeout_s: float = 5.0, enable_timeout_s: float = 3.0) -> float:
        """Bring every drive to Operation enabled (steps 1-5 above); returns the time it took [s]."""
        t0 = time.monotonic()
        self._boot_seen.clear()
        self.network.nmt.send_command(0x82)      # reset communication, all nodes
        deadline = time.monotonic() + boot_timeout_s
        while time.monotonic() < deadline and not self._boot_seen >= set(self.drives):
            time.sleep(0.005)
        missing = sorted(set(self.drives) - self._boot_seen)
        if missing:
            names = ", ".join(self.drives[i].name for i in missing)
            raise StartupError(f"CANopen start-up: no boot-up message from {names} within {boot_timeout_s:g} s "
                               f"after NMT reset communication; check power, node ids and bitrate")
        self._each(self._configure)
        self.network.nmt.send_command(0x01)      # start remote node, all nodes
        self._each(lambda d: self._enable(d, enable_timeout_s))
        self.started = True
        took = time.monotonic() - t0
        log.info("CANopen: %d drives in operation enabled after %.2f s", len(self.drives), took)
        return took

    def _each(self, fn, drives=None) -> None:
        todo = list(drives if drives is not None else self.drives.values())
        with ThreadPoolExecutor(max_workers=max(1, len(todo)), thread_name_prefix="canopen-sdo") as pool:
            errors = [f.exception() for f in [pool.submit(fn, d) for d in todo]]
        errors = [e for e in errors if e is not None]
        if errors:
            if isinstance(errors[0], StartupError):
                raise errors[0]
            raise StartupError(f"{self.phase}: {errors[0]}") from errors[0]

    def _sdo(self, drive: Drive, what: str, fn):
        try:
            return fn()
        except SdoAbortedError as exc:
            text = ABORT_CODES.get(exc.code, "abort")
            raise StartupError(f"{self.phase}: {drive.name}: SDO {what} refused with abort code "
                               f"0x{exc.code:08X} ({text})") from None
        except SdoCommunicationError as exc:
            raise StartupError(f"{self.phase}: {drive.name}: SDO {what} got no answer ({exc})") from None

    def _write(self, drive: Drive, index: int, sub: int, value: int) -> None:
        od = drive.node.sdo[index] if not sub else drive.node.sdo[index][sub]
        self._sdo(drive, f"write of 0x{index:04X}:{sub:02X} = {value}", lambda: setattr(od, "raw", value))

    def _read(self, drive: Drive, index: int, sub: int = 0) -> int:
        od = drive.node.sdo[index] if not sub else drive.node.sdo[index][sub]
        return self._sdo(drive, f"read of 0x{index:04X}:{sub:02X}", lambda: od.raw)

    def _configure(self, drive: Drive) -> None:
        node_id = drive.joint.node_id
        for pdo, base, entries in ((drive.node.rpdo[1], cia402.RPDO1_BASE, (cia402.CONTROLWORD, cia402.TARGET_POSITION)),
                                   (drive.node.tpdo[1], cia402.TPDO1_BASE, (cia402.STATUSWORD, cia402.POSITION_ACTUAL))):
            pdo.clear()
            for index in entries:
                pdo.add_variable(index)
            pdo.cob_id, pdo.trans_type, pdo.enabled = base + node_id, 1, True
            self._sdo(drive, f"PDO mapping 0x{pdo.com_record.od.index:04X}", pdo.save)
            if base == cia402.TPDO1_BASE:   # save() subscribed canopen's own decoder; ours is in __init__
                self.network.unsubscribe(pdo.cob_id, pdo.on_message)
        period_ms = max(1, int(round(self.heartbeat_period_s * 1e3)))
        self._write(drive, cia402.PRODUCER_HEARTBEAT, 0, period_ms)
        # A write of 0x1017 restarts the drive's heartbeat timer (CiA 301): its next heartbeat
        # comes a whole period after the write. The SDO answer is a sign of life, so the
        # supervision restarts here too; otherwise a drive re-configured by reset-faults could be
        # judged silent up to two periods after its last heartbeat, and fault the robot again.
        self.on_heartbeat(drive.key, time.monotonic())
        # Consumer heartbeat on the drive: the master's heartbeat, so the drive faults by itself
        # (EMCY 0x8130) when the bridge is gone for MASTER_HEARTBEAT_TIMEOUT_PERIODS periods.
        timeout_ms = min(0xFFFF, MASTER_HEARTBEAT_TIMEOUT_PERIODS * period_ms)
        self._write(drive, cia402.CONSUMER_HEARTBEAT, 1, MASTER_NODE_ID << 16 | timeout_ms)
        self._write(drive, cia402.MODES_OF_OPERATION, 0, cia402.MODE_CSP)
        value, exponent = _interpolation_period(self.sample_time_s)
        self._write(drive, cia402.INTERPOLATION_PERIOD, 1, value)
        self._write(drive, cia402.INTERPOLATION_PERIOD, 2, exponent)
        self._write(drive, cia402.FOLLOWING_ERROR_WINDOW, 0, drive.joint.following_error_window_counts)
        mode = self._read(drive, cia402.MODES_DISPLAY)
        if mode != cia402.MODE_CSP:
            raise StartupError(f"{self.phase}: {drive.name} shows mode {mode} in 0x6061 after 0x6060 = 8 "
                               f"(cyclic synchronous position): the drive does not support it")
        drive.needs_config = False

    def _enable(self, drive: Drive, timeout_s: float) -> None:
        """To operation enabled by SDO, each step checked on the statusword; the target is the
        actual position first. A drive in Fault gets one fault-reset edge (the start of the
        bridge, or ``clarke reset-faults``, is the operator's decision to go on); Not ready to
        switch on is waited for."""
        actual = self._read(drive, cia402.POSITION_ACTUAL)
        drive.actual_counts = drive.target_counts = actual
        self._write(drive, cia402.TARGET_POSITION, 0, actual)
        deadline = time.monotonic() + timeout_s
        state, reset_sent = cia402.state_of(self._read(drive, cia402.STATUSWORD)), False
        while state is not cia402.State.OPERATION_ENABLED:
            if time.monotonic() > deadline:
                raise StartupError(f"{self.phase}: {drive.name} stayed in '{state.value if state else 'an undefined state'}'"
                                   f": did not reach operation enabled within {timeout_s:g} s"
                                   + (" (a fault reset did not clear its fault)" if reset_sent else ""))
            if state is cia402.State.FAULT and not reset_sent:
                log.warning("%s: %s is in fault: sending a fault reset", self.phase, drive.name)
                self._count("events", "fault_reset_sent")
                self._write(drive, cia402.CONTROLWORD, 0, cia402.CW_DISABLE_VOLTAGE)
                self._write(drive, cia402.CONTROLWORD, 0, cia402.CW_FAULT_RESET)
                reset_sent = True
            elif state in cia402.TOWARDS_ENABLED:
                self._write(drive, cia402.CONTROLWORD, 0, cia402.TOWARDS_ENABLED[state])
            time.sleep(0.002)
            state = cia402.state_of(self._read(drive, cia402.STATUSWORD))
        drive.state, drive.status_rx_s = state, time.time()
        drive.enabled = True

    # ------------------------------------------------------------ recovery
    def reset_faults(self, timeout_s: float = 3.0, silent: list[str] = ()) -> dict:
        """``clarke reset-faults``: re-configure rebooted drives, NMT start where needed, then
        every drive to operation enabled (a fault-reset edge where it is in fault). While it runs
        no RPDO is sent; only when every drive is enabled are the faults cleared. If a drive
        fails, the faults stay (that drive's reason ``reset_failed``) and the others are quick-
        stopped again. Refused while a drive is ``silent`` (names given by the bridge)."""
        self.phase = "CANopen reset-faults"
        if silent:
            raise StartupError(f"{self.phase}: {', '.join(silent)} still without heartbeat; reset when it is back")
        with self.lock:
            faults = dict(self.faults)
        self.resetting = True
        try:
            for drive in self.drives.values():
                if drive.needs_config:
                    self._configure(drive)
            if any(d.nmt != cia402.NMT_OPERATIONAL for d in self.drives.values()):
                self.network.nmt.send_command(0x01)
            self._each(lambda d: self._enable(d, timeout_s))
        except StartupError:
            for drive in self.drives.values():
                if not drive.enabled:
                    with self.lock:
                        self.faults.setdefault(drive.joint.name, "reset_failed")
            raise
        finally:
            self.resetting = False
        with self.lock:
            for name in faults:
                self.faults.pop(name, None)
        self._count("events", "faults_reset")
        return {"cleared": faults}

    def status(self) -> list[str]:
        """``fault:S<s>J<j>`` per faulted drive."""
        with self.lock:
            return [f"fault:{name}" for name in sorted(self.faults)]

    def detail(self) -> dict:
        """Per-drive state as last seen, faults with reasons, the latest EMCY frames, SYNC count,
        RPDOs held back, foreign frames.

        ``drives``: per drive its CiA 402 state while it is current, else ``unknown since <t>``
        (:func:`drive_seen`); ``seen``: per drive the NMT state of its latest heartbeat and the
        CiA 402 state of its latest statusword, each with its bus time (s since the epoch)."""
        oldest = self._sync_times[0] if len(self._sync_times) == self._sync_times.maxlen else 0.0
        seen = {d.joint.name: drive_seen(d, oldest) for d in self.drives.values()}
        with self.lock:
            return {"drives": {name: v["text"] for name, v in seen.items()},
                    "seen": {name: {k: v for k, v in s.items() if k != "text"} for name, s in seen.items()},
                    "faults": dict(self.faults), "emcy": list(self.emcy), "sync_sent": self.sync_sent,
                    "rpdo_held_stale_status": self.held_stale,
                    "foreign": {"counts": {k: n for k, n in self.watch.counts.items() if n},
                                "last": ({"kind": self.watch.last[0], "cob_id": f"0x{self.watch.last[1]:03X}"}
                                         if self.watch.last else None)}}


def _interpolation_period(sample_time_s: float) -> tuple[int, int]:
    """0x60C2: the sample time as value (u8) x 10^index (i8), e.g. 10 ms -> (10, -3)."""
    for exponent in (-3, -4, -5, -6, -2, -1, 0):
        value = sample_time_s / 10.0 ** exponent
        if 1 <= round(value) <= 255 and abs(round(value) - value) < 1e-6 * max(1.0, value):
            return int(round(value)), exponent
    raise StartupError(f"the sample time {sample_time_s!r} s has no exact 0x60C2 form (value 1..255 x 10^index)")
