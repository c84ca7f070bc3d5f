"""One simulated CiA 402 drive: NMT state (CiA 301), the power state machine (CiA 402), its heartbeat consumer.

:class:`_Drive` is the drive; its PDOs are :class:`~simulators.drive_sim.pdo._Pdos`, its SDO
callbacks :class:`~simulators.drive_sim.objects._ObjectAccess`. Its joint's PT1, the bus and
the lock are the :class:`~simulators.drive_sim.drives.SimulatedDrives` that holds it (``sim``).
"""

from __future__ import annotations

import math
import time

import canopen

from common.drives import JointDrive
from robot_bridge.canopen402 import cia402 as c4
from robot_bridge.canopen402.cia402 import State

from .objects import (EMCY_FOLLOWING, EMCY_HEARTBEAT, NMT_ENTER_PRE_OP, NMT_NAMES, NMT_RESET_COMM, NMT_RESET_NODE,
                      NMT_START, NMT_STOP, _DriveNode, _ObjectAccess, eds_path)
from .pdo import _Pdos


class _Drive(_Pdos, _ObjectAccess):
    """One CiA 402 drive: NMT state, power state machine, PDO configuration, its PT1 slot ``i``."""

    def __init__(self, sim: "SimulatedDrives", i: int, joint: JointDrive, heartbeat_ms: int):
        self.sim, self.i, self.joint, self.id = sim, i, joint, joint.node_id
        od = canopen.import_od(eds_path(), joint.node_id)
        od[c4.FOLLOWING_ERROR_WINDOW].default = joint.following_error_window_counts
        od[c4.PRODUCER_HEARTBEAT].default = heartbeat_ms
        self.node = _DriveNode(joint.node_id, od)
        self.node.add_read_callback(self.on_read)
        self.node.add_write_callback(self.on_write)
        self.node.after_write = self.after_write
        self.name = joint.name
        self.nmt = c4.NMT_BOOTUP
        self.heartbeat_on, self.hb_period_s, self.hb_due = True, 0.0, math.inf
        self.consumer: tuple[int, float] | None = None     # (producer node id, timeout [s]) of 0x1016 sub 1
        self.consumer_deadline = math.inf
        self.sdo_abort: tuple[int, int] | None = None      # (index, abort code)
        self.rpdo = self.tpdo = None
        self.position_counts = 0
        self.reset_application()

    # ------------------------------------------------------------ resets (CiA 301 NMT)
    def reset_application(self) -> None:
        """Power-on values of the application: switch on disabled, demand at the actual position."""
        for index in [i for i in self.node.data_store if i >= 0x2000]:
            del self.node.data_store[index]
        self.state, self.controlword, self.following_error, self.error_code = State.SWITCH_ON_DISABLED, 0, False, 0
        self.mode = self.node.stored(c4.MODES_OF_OPERATION)
        self.window = self.node.stored(c4.FOLLOWING_ERROR_WINDOW)
        self.active = False
        self.sim.hold(self.i)
        self.target = self.demand = self.sim.true_counts(self.i)
        self.pending = None

    def reset_communication(self) -> None:
        """Communication objects (0x1000-0x1FFF) back to their defaults, PDOs off until start."""
        for index in [i for i in self.node.data_store if i < 0x2000]:
            del self.node.data_store[index]
        self.set_pdos(None, None)
        self.hb_period_s = self.node.stored(c4.PRODUCER_HEARTBEAT) / 1000.0
        self.set_consumer(self.node.stored(c4.CONSUMER_HEARTBEAT, 1))

    def boot(self, now: float) -> None:
        """Boot-up message, then pre-operational; the heartbeat is due one period later."""
        self.sim.send(c4.HEARTBEAT_BASE + self.id, b"\x00")
        self.nmt = c4.NMT_PRE_OPERATIONAL
        self.hb_due = now + self.hb_period_s if self.hb_period_s > 0 else math.inf
        self.sim.counts["bootups"] += 1

    def nmt_command(self, cs: int, now: float) -> None:
        """Apply an NMT command specifier (start, stop, pre-operational, the two resets)."""
        if cs == NMT_START:
            self.nmt = c4.NMT_OPERATIONAL
            self.load_pdos()
        elif cs == NMT_STOP:
            self.nmt = c4.NMT_STOPPED
        elif cs == NMT_ENTER_PRE_OP:
            self.nmt = c4.NMT_PRE_OPERATIONAL
        elif cs in (NMT_RESET_NODE, NMT_RESET_COMM):
            if cs == NMT_RESET_NODE:
                self.reset_application()
            self.reset_communication()
            self.boot(now)

    def reboot(self, now: float) -> None:
        """Power cycle: the whole data store back to the EDS defaults, boot-up."""
        self.node.data_store.clear()
        self.nmt_command(NMT_RESET_NODE, now)

    # ------------------------------------------------------------ CiA 402
    def command(self, controlword: int) -> None:
        """A controlword (SDO or RPDO) through the CiA 402 state machine."""
        new = c4.next_state(self.state, controlword, self.controlword)
        self.controlword = controlword
        if new is not self.state:
            if self.state is State.FAULT:
                self.clear_fault()
            self.state = new
            self.update_active()

    def set_mode(self, mode: int) -> None:
        """Modes of operation (0x6060), mirrored in 0x6061."""
        self.mode = mode
        self.update_active()

    def update_active(self) -> None:
        """Does the target drive the joint? Entering: demand from the actual position; leaving: hold."""
        active = self.state is State.OPERATION_ENABLED and self.mode == c4.MODE_CSP
        if active != self.active:
            self.active = active
            self.sim.hold(self.i)
            self.target = self.demand = self.sim.true_counts(self.i)
            self.pending = None

    def statusword(self) -> int:
        """The statusword (0x6041) of the drive's state and following-error bit."""
        return c4.statusword_for(self.state, following_error=self.following_error)

    def fault(self, code: int) -> None:
        """The drive faults: state Fault (the joint stops), error register, EMCY."""
        self.state = State.FAULT
        self.error_code = code
        self.following_error = self.following_error or code == EMCY_FOLLOWING
        self.update_active()
        self.sim.emcy(self, code)

    def clear_fault(self) -> None:
        """Transition 15 (fault reset): errors cleared, the "error reset" EMCY (code 0)."""
        self.following_error, self.error_code = False, 0
        self.sim.emcy(self, 0)

    def set_target(self, counts: int, now_effective: bool) -> None:
        """A new target position [counts]; it drives the joint only when active."""
        self.target = counts
        if not self.active:
            return
        if now_effective:
            self.sim.advance(time.monotonic())
            self.apply_demand(counts)
        else:
            self.pending = counts

    def apply_demand(self, counts: int) -> None:
        """The position demand [counts] the joint now follows."""
        self.demand = counts
        self.sim.set_input(self.i, self.joint.metres(counts))

    # ------------------------------------------------------------ heartbeat consumer (CiA 301)
    def set_consumer(self, entry: int) -> None:
        """0x1016 sub 1: producer node id in bits 16-23, timeout [ms] in bits 0-15; 0 is unused.
        Monitoring starts with the first heartbeat received from the producer."""
        producer, timeout_ms = (entry >> 16) & 0x7F, entry & 0xFFFF
        self.consumer = (producer, timeout_ms / 1000.0) if producer and timeout_ms else None
        self.consumer_deadline = math.inf
        if self.consumer is not None:
            self.sim.watch_heartbeat(producer)

    def heartbeat_seen(self, now: float) -> None:
        """The consumed heartbeat arrived: its deadline moves on."""
        self.consumer_deadline = now + self.consumer[1]

    def heartbeat_lost(self) -> None:
        """Heartbeat consumer timeout: EMCY 0x8130; a drive with power on faults (the reaction
        of abort connection option code 1, CiA 402 object 0x6007); re-armed by the next heartbeat."""
        self.consumer_deadline = math.inf
        self.sim.counts["heartbeat_timeouts"] += 1
        if self.state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
                          State.QUICK_STOP_ACTIVE):
            self.fault(EMCY_HEARTBEAT)
        else:
            self.sim.emcy(self, EMCY_HEARTBEAT)

    def describe(self) -> dict:
        """The drive in the snapshot: node id, NMT state, CiA 402 state, statusword."""
        return {"node_id": self.id, "nmt": NMT_NAMES.get(self.nmt, str(self.nmt)), "state": self.state.value,
                "statusword": self.statusword(), "heartbeat": self.heartbeat_on and self.hb_period_s > 0}
