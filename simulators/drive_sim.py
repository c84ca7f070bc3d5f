"""Simulated CiA 402 servo drives: every joint drive of a robot as a CANopen slave on one bus.

One process holds all drives of the simulated segments on one python-can bus. Each drive is a
canopen :class:`~canopen.LocalNode` built from the shipped EDS (``data/clarke_drive.eds``): its
object dictionary and data store hold what the master configured, and canopen's SDO server
answers the master's SDO reads and writes. Read and write callbacks tie the objects that are
live (statusword, position actual, controlword, target, heartbeat time, PDO parameters) to the
simulation. What canopen's slave side does not do the way CiA 301 wants, this module does:

- **NMT** (CiA 301): after power-on and after *reset node* / *reset communication* a node sends
  its boot-up message (0x700 + id, one byte 0) and is pre-operational; *start*, *stop* and
  *enter pre-operational* switch it. A stopped node answers neither SDO nor PDO. canopen's
  ``NmtSlave`` stays in "initialising" after a reset and runs one python-can cyclic task per
  node, so NMT and heartbeats are done here: one heartbeat thread for all drives, each due at
  absolute times ``t_boot + k * P`` (P from 0x1017, in ms; 0 switches it off). A late pass sends
  once and counts the periods it skipped (``heartbeats_missed``), never a burst. The heartbeat
  consumer (0x1016 sub 1: producer id, timeout) watches the master's heartbeat from its first
  one on; a timeout sends EMCY 0x8130 and faults a drive that has power on.
- **PDOs** (CiA 301): on NMT start a node reads RPDO1 (0x1400 / 0x1600) and TPDO1 (0x1800 /
  0x1A00) as the master wrote them (mapping entries ``index << 16 | sub << 8 | bits``) and
  builds one precompiled :class:`struct.Struct` per PDO. A PDO whose COB-ID has bit 31 set is
  not valid and is neither received nor sent. Mapping writes are checked as CiA 301 asks: only
  while the PDO is not valid, entries only while sub-index 0 is 0, and sub-index 0 only for
  mappable objects of the mapped length within 64 bits (else the SDO is aborted).
  An RPDO is taken only in NMT operational. Its controlword acts at once; a target of a
  synchronous RPDO (transmission type 0..240) takes effect at the next SYNC, of an
  asynchronous one (254, 255) at once. On SYNC (COB-ID 0x080) every operational drive samples
  its position, sends its synchronous TPDO (type 1..240: every n-th SYNC; type 0: when the
  data changed) and then applies its buffered target, all drives in one pass.
- **CiA 402** (:mod:`robot_bridge.canopen402.cia402`): the power state machine starts in *switch on
  disabled*; only in *operation enabled* with mode 8 (cyclic synchronous position, 0x6060,
  mirrored in 0x6061) does the target drive the joint. Entering that, the position demand
  starts at the actual position (no jump). Leaving it (quick stop, disable, fault) the joint
  stops where it is. The statusword (0x6041, SDO and TPDO) always shows the state.
- **Dynamics**: every joint is a PT1 (``robot.plant.time_constant_s``), stepped in closed form
  over the elapsed monotonic time, :math:`y \\leftarrow a y + (1-a) u`, :math:`a = e^{-\\Delta t/T_1}`,
  exact for the held input u (the target in metres). A drive reports ``counts(y + w)``, w
  uniform noise of ``robot.plant.noise_amplitude_m`` (seeded by ``settings.plant_seed``, the seed
  of the other simulated actuators). The start is straight unless ``settings.sim_start_clarke_m``
  is set (decoded by each segment's layout, as in :mod:`simulators.actuator_sim`).
- **Monitoring**: in operation enabled, ``|demand - actual| > 0x6065`` (counts) at a SYNC sets
  statusword bit 13 and faults the drive with EMCY 0x8611. Every fault sends an EMCY
  (0x080 + id: code, error register 0x1001 = generic bit | class bit); a fault reset sends
  the "error reset" EMCY (code 0).

Faults for tests (:meth:`SimulatedDrives.set_faults`, checked as a whole before anything
changes): ``drive_fault``, ``following_error`` (the joint slips by twice the window),
``heartbeat_stop`` / ``heartbeat_resume`` (heartbeat and TPDOs), ``reboot`` and ``sdo_abort``.

Threads: canopen's notifier thread runs every reception (SDO, NMT, SYNC, RPDO, heartbeats of
a watched producer); the heartbeat thread sends heartbeats and checks the consumer deadlines;
:meth:`SimulatedDrives.set_faults` runs in its caller's thread. One lock guards the drives'
state; frames are sent with canopen's send lock.

Cost: a SYNC is one pass over all drives (one numpy PT1 step and one noise draw for all,
then per drive a precompiled ``Struct.pack_into`` into the TPDO's preallocated message). 20
drives with 20 RPDOs and a SYNC every 10 ms take 11-14 % of one core (notifier and
heartbeat threads, python-can's virtual bus, whose per-frame deepcopy is most of it).

Not modelled: TPDOs of transmission types 254/255 (event timer, inhibit time), PDOs other
than the first, SYNC counter, 0x6007 / 0x605A option codes (a consumer timeout always faults,
a quick stop always holds in quick stop active), 0x1003 error history, LSS.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import struct
import threading
import time
from importlib import resources
from numbers import Integral

import can
import canopen
import numpy as np
from canopen import LocalNode
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError

from common.config import Settings
from common.drives import INT32_MAX, INT32_MIN, JointDrive, robot_drives
from common.errors import ValidationError
from common.robot import RobotConfig
from robot_bridge.canopen402 import cia402 as c4
from robot_bridge.canopen402.cia402 import State

log = logging.getLogger(__name__)

#: The shipped EDS of the simulated drive.
EDS_NAME = "data/clarke_drive.eds"
#: NMT command specifiers (CiA 301).
NMT_START, NMT_STOP, NMT_ENTER_PRE_OP, NMT_RESET_NODE, NMT_RESET_COMM = 0x01, 0x02, 0x80, 0x81, 0x82
NMT_NAMES = {c4.NMT_BOOTUP: "INITIALISING", c4.NMT_STOPPED: "STOPPED", c4.NMT_OPERATIONAL: "OPERATIONAL",
             c4.NMT_PRE_OPERATIONAL: "PRE-OPERATIONAL"}
#: SDO abort codes (CiA 301) the drive answers with.
ABORT_CANNOT_MAP = 0x06040041         # object cannot be mapped to the PDO
ABORT_PDO_LENGTH = 0x06040042         # number and length of mapped objects exceed the PDO
ABORT_VALUE_RANGE = 0x06090030        # value range of parameter exceeded
ABORT_DEVICE_STATE = 0x08000022       # not possible in the present device state
PDO_INVALID = 1 << 31
#: EMCY codes of the drive's reactions.
EMCY_OVER_CURRENT, EMCY_FOLLOWING, EMCY_PDO_LENGTH, EMCY_HEARTBEAT = 0x2310, 0x8611, 0x8210, 0x8130
#: The counters of :meth:`SimulatedDrives.snapshot` (all there from the start).
COUNTS = ("syncs", "tpdos", "rpdos", "emcy", "late_steps", "bootups", "heartbeats", "heartbeats_missed",
          "heartbeat_timeouts", "rpdo_length_errors", "send_errors")
FAULT_FIELDS = ("drive_fault", "following_error", "heartbeat_stop", "heartbeat_resume", "reboot", "sdo_abort")
_EPS_S = 1e-6
#: The notifier's receive timeout [s]: how long :meth:`SimulatedDrives.close` may wait for it.
NOTIFIER_CYCLE_S = 0.1


def eds_path() -> str:
    """Path of the shipped EDS (``robot_bridge/canopen402/data/clarke_drive.eds``)."""
    return str(resources.files("robot_bridge.canopen402").joinpath(EDS_NAME))


def error_register(code: int) -> int:
    """Error register 0x1001 for an EMCY code (CiA 301): bit 0 generic, plus the class bit
    (1 current 0x2xxx, 2 voltage 0x3xxx, 3 temperature 0x4xxx, 4 communication 0x81xx,
    5 device profile 0x86xx-0x8Fxx / 0xFFxx); 0 for code 0 (no error)."""
    if code == 0:
        return 0
    bit = {0x2: 1, 0x3: 2, 0x4: 3}.get(code >> 12)
    if bit is None and code >> 8 in (0x81, 0x82):
        bit = 4
    elif bit is None and code >> 12 in (0x8, 0xF):
        bit = 5
    return 0x01 | (1 << bit if bit is not None else 0)


def _json_map(text: str):
    try:
        return json.loads(text)
    except ValueError as exc:
        raise ValidationError(f"must be JSON (a map of fault fields), got {text!r:.80}: {exc}") from None


class _DriveNode(LocalNode):
    """canopen's LocalNode (object dictionary, data store, SDO server) without canopen's NMT
    slave, whose work the simulator does for all drives; ``after_write`` runs after a store."""

    def __init__(self, node_id: int, od):
        super().__init__(node_id, od)
        self._write_callbacks.remove(self.nmt.on_write)     # no python-can cyclic heartbeat task
        self.after_write = None

    def associate_network(self, network) -> None:
        """Attach to a network without canopen's NmtSlave heartbeat task (this module runs NMT)."""
        self.network = self.sdo.network = self.emcy.network = self.nmt.network = network

    def set_data(self, index, subindex, data, check_writable=False) -> None:
        """Store an SDO write, then let the drive act on it (PDO parameters, 0x1016, 0x1017, ...)."""
        super().set_data(index, subindex, data, check_writable)
        if self.after_write is not None:
            self.after_write(index, subindex, data)

    def obj(self, index: int, subindex: int = 0) -> ODVariable:
        """The object dictionary entry (SdoAbortedError 0x06020000 / 0x06090011 if none)."""
        return self._find_object(index, subindex)

    def stored(self, index: int, subindex: int = 0) -> int:
        """The stored (else default) value of an object, without read callbacks."""
        obj = self.obj(index, subindex)
        data = self.data_store.get(index, {}).get(subindex)
        return obj.decode_raw(data) if data is not None else obj.default


class _Pdo:
    """One PDO as configured: COB-ID, transmission type, mapped objects, packed layout."""

    def __init__(self, cob_id: int, trans_type: int, fields: list[tuple[int, int]], layout: struct.Struct):
        self.cob_id, self.trans_type, self.fields, self.layout = cob_id, trans_type, fields, layout
        self.synchronous = trans_type <= 240
        self.every = max(trans_type, 1)
        self.sync_count = 0
        self.handlers: list = []        # RPDO: one setter per field
        self.getters: list = []         # TPDO: one getter per field
        self.msg = can.Message(arbitration_id=cob_id, data=bytearray(layout.size), is_extended_id=False)
        self.last = None


def _struct_code(obj: ODVariable) -> str:
    return ODVariable.STRUCT_TYPES[obj.data_type].format.lstrip("<>=!@")


class _Drive:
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

    # ------------------------------------------------------------ SYNC (called by the sim's pass)
    def on_sync(self) -> None:
        """At a SYNC, operational: following error check, TPDO, then the buffered target."""
        if self.active and abs(self.demand - self.position_counts) > self.window:
            self.fault(EMCY_FOLLOWING)
        tpdo = self.tpdo
        if tpdo is not None and tpdo.synchronous and self.heartbeat_on:
            tpdo.sync_count += 1
            if tpdo.sync_count >= tpdo.every:
                tpdo.sync_count = 0
                self.send_tpdo(tpdo)
        if self.pending is not None:
            self.apply_demand(self.pending)
            self.pending = None

    def send_tpdo(self, tpdo: _Pdo) -> None:
        """Pack and send one TPDO (a type-0 TPDO only when its data changed)."""
        tpdo.layout.pack_into(tpdo.msg.data, 0, *[get() for get in tpdo.getters])
        if tpdo.trans_type == 0:        # acyclic synchronous: only when the data changed
            if tpdo.msg.data == tpdo.last:
                return
            tpdo.last = bytes(tpdo.msg.data)
        self.sim.send_msg(tpdo.msg)
        self.sim.counts["tpdos"] += 1

    def on_rpdo(self, data) -> None:
        """An RPDO: controlword at once, target at the next SYNC (synchronous) or at once."""
        rpdo = self.rpdo
        if rpdo is None or self.nmt != c4.NMT_OPERATIONAL:
            return
        if len(data) < rpdo.layout.size:    # CiA 301: too short a PDO is not processed
            self.sim.counts["rpdo_length_errors"] += 1
            self.sim.emcy(self, EMCY_PDO_LENGTH)
            return
        self.sim.counts["rpdos"] += 1
        for handler, value in zip(rpdo.handlers, rpdo.layout.unpack_from(data)):
            handler(value)

    # ------------------------------------------------------------ PDO configuration
    def load_pdos(self) -> None:
        """Build RPDO1 and TPDO1 from the communication and mapping parameters in the store."""
        self.set_pdos(self.build_pdo(c4.RPDO1_COMM, c4.RPDO1_MAP, rx=True),
                      self.build_pdo(c4.TPDO1_COMM, c4.TPDO1_MAP, rx=False))

    def set_pdos(self, rpdo: _Pdo | None, tpdo: _Pdo | None) -> None:
        """The PDOs the drive runs with (None: not valid)."""
        self.rpdo, self.tpdo = rpdo, tpdo
        self.sim.route_rpdo(self, rpdo.cob_id if rpdo is not None else None)

    def build_pdo(self, comm: int, mapping: int, rx: bool) -> _Pdo | None:
        """A PDO from its communication and mapping parameters as the master wrote them (None: not valid)."""
        cob_id = self.node.stored(comm, 1)
        if cob_id & PDO_INVALID:
            return None
        fields = [self.mapped(self.node.stored(mapping, k))[:2] for k in range(1, self.node.stored(mapping, 0) + 1)]
        layout = struct.Struct("<" + "".join(_struct_code(self.node.obj(i, s)) for i, s in fields))
        pdo = _Pdo(cob_id & 0x7FF, self.node.stored(comm, 2), fields, layout)
        if rx:
            pdo.handlers = [self.rx_handler(i, s) for i, s in fields]
        else:
            pdo.getters = [self.tx_getter(i, s) for i, s in fields]
        return pdo

    def mapped(self, entry: int) -> tuple[int, int, int]:
        """(index, sub-index, bits) of a mapping entry."""
        return entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF

    def rx_handler(self, index: int, subindex: int):
        """What an RPDO field does: controlword, target, mode; any other object is stored."""
        if (index, subindex) == (c4.CONTROLWORD, 0):
            return self.command
        if (index, subindex) == (c4.TARGET_POSITION, 0):
            return lambda v: self.set_target(v, not self.rpdo.synchronous)
        if (index, subindex) == (c4.MODES_OF_OPERATION, 0):
            return self.set_mode
        obj = self.node.obj(index, subindex)
        return lambda v: self.node.data_store.setdefault(index, {}).__setitem__(subindex, obj.encode_raw(v))

    def tx_getter(self, index: int, subindex: int):
        """What a TPDO field sends: the live value of the drive's objects, else the stored one."""
        live = {c4.STATUSWORD: self.statusword, c4.POSITION_ACTUAL: lambda: self.position_counts,
                c4.MODES_DISPLAY: lambda: self.mode, c4.CONTROLWORD: lambda: self.controlword,
                c4.TARGET_POSITION: lambda: self.target, c4.ERROR_REGISTER: lambda: error_register(self.error_code)}
        if subindex == 0 and index in live:
            return live[index]
        return lambda: self.node.stored(index, subindex)

    def check_mapping(self, mapping: int, count: int) -> None:
        """CiA 301 rules for a new number of mapped objects (SDO abort if broken)."""
        rx = mapping == c4.RPDO1_MAP
        if count > 8:
            raise SdoAbortedError(ABORT_PDO_LENGTH)
        bits = 0
        for k in range(1, count + 1):
            index, subindex, length = self.mapped(self.node.stored(mapping, k))
            try:
                obj = self.node.obj(index, subindex)
            except SdoAbortedError:
                raise SdoAbortedError(ABORT_CANNOT_MAP) from None
            if (not obj.pdo_mappable or len(obj) != length or obj.data_type not in ODVariable.STRUCT_TYPES
                    or not (obj.writable if rx else obj.readable)):
                raise SdoAbortedError(ABORT_CANNOT_MAP)
            bits += length
        if bits > 64:
            raise SdoAbortedError(ABORT_PDO_LENGTH)

    def check_pdo_write(self, index: int, subindex: int, value: int) -> None:
        """Abort an SDO write to a PDO parameter that CiA 301 does not allow now."""
        comm = index - 0x200 if index in (c4.RPDO1_MAP, c4.TPDO1_MAP) else index
        valid = not self.node.stored(comm, 1) & PDO_INVALID
        if index in (c4.RPDO1_COMM, c4.TPDO1_COMM):
            if subindex == 1 and (value & (1 << 29) or (valid and not value & PDO_INVALID
                                                         and value & 0x7FF != self.node.stored(comm, 1) & 0x7FF)):
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            if subindex == 2 and 241 <= value <= 253:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            return
        if valid or (subindex != 0 and self.node.stored(index, 0) != 0):
            raise SdoAbortedError(ABORT_DEVICE_STATE)
        if subindex == 0:
            self.check_mapping(index, value)

    # ------------------------------------------------------------ SDO callbacks
    def on_read(self, index: int, subindex: int, od) -> int | None:
        """Live objects for an SDO upload (the notifier thread, under the sim's lock)."""
        if self.sdo_abort is not None and self.sdo_abort[0] == index:
            raise SdoAbortedError(self.sdo_abort[1])
        if index == c4.STATUSWORD:
            return self.statusword()
        if index == c4.POSITION_ACTUAL:
            return self.sim.measure_one(self)
        if index == c4.MODES_DISPLAY:
            return self.mode
        if index == c4.CONTROLWORD:
            return self.controlword
        if index == c4.TARGET_POSITION:
            return self.target
        if index == c4.ERROR_REGISTER:
            return error_register(self.error_code)
        return None

    def on_write(self, index: int, subindex: int, od, data) -> None:
        """Checks before an SDO download is stored: the sdo_abort fault, PDO parameter rules."""
        if self.sdo_abort is not None and self.sdo_abort[0] == index:
            raise SdoAbortedError(self.sdo_abort[1])
        if index in (c4.RPDO1_COMM, c4.RPDO1_MAP, c4.TPDO1_COMM, c4.TPDO1_MAP):
            self.check_pdo_write(index, subindex, od.decode_raw(data))

    def after_write(self, index: int, subindex: int, data) -> None:
        """Effects of a stored SDO download."""
        value = self.node.obj(index, subindex).decode_raw(bytes(data))
        if index == c4.CONTROLWORD:
            self.command(value)
        elif index == c4.TARGET_POSITION:
            self.set_target(value, now_effective=True)
        elif index == c4.MODES_OF_OPERATION:
            self.set_mode(value)
        elif index == c4.FOLLOWING_ERROR_WINDOW:
            self.window = value
        elif index == c4.PRODUCER_HEARTBEAT:
            self.hb_period_s = value / 1000.0
            self.hb_due = time.monotonic() + self.hb_period_s if value else math.inf
            self.sim.wake_heartbeats()
        elif index == c4.CONSUMER_HEARTBEAT and subindex == 1:
            self.set_consumer(value)
        elif index in (c4.RPDO1_COMM, c4.RPDO1_MAP, c4.TPDO1_COMM, c4.TPDO1_MAP) and self.nmt == c4.NMT_OPERATIONAL:
            self.load_pdos()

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


class SimulatedDrives:
    """Every CiA 402 joint drive of a robot (or of ``segments``) on one python-can bus.

    Parameters
    ----------
    robot, settings
        The robot file (drives from :func:`common.drives.robot_drives`, PT1 from its plant) and
        the settings (``plant_seed``, ``sim_start_clarke_m``, ``heartbeat_period_s`` as the
        default of 0x1017, ``sample_time_s`` for counting late SYNCs).
    bus
        A python-can bus (not the project's ``CanBus``): canopen gets it raw and runs its
        notifier thread on it. The bus stays the caller's: :meth:`close` does not shut it down.
    segments
        The segments whose drives this process simulates (default all).
    faults
        Faults in force from the start (the fields of :meth:`set_faults`); by default the JSON
        request of ``settings.sim_drive_faults``, if any.

    The drives boot (boot-up messages) when constructed. Raises ValidationError for a bad
    fault request (naming ``sim_drive_faults`` when it came from the settings).
    """

    def __init__(self, robot: RobotConfig, settings: Settings, bus: can.BusABC, segments: list[int] | None = None,
                 faults: dict | None = None):
        self.robot, self.bus = robot, bus
        self.segments = list(range(len(robot.segments))) if segments is None else list(segments)
        joints = [d for d in robot_drives(robot) if d.segment in self.segments]
        # Keys written outside the lock exist from the start (a snapshot iterates the counter).
        self.counts: collections.Counter = collections.Counter(dict.fromkeys(COUNTS, 0))
        self._lock = threading.RLock()
        self._init_plant(robot, settings, joints)
        self.late_s = settings.sample_time_for(robot) / 2
        heartbeat_ms = int(round(settings.heartbeat_period_s * 1000))
        self.drives = [_Drive(self, i, joint, heartbeat_ms) for i, joint in enumerate(joints)]
        self.by_node = {(d.joint.segment, d.joint.joint): d for d in self.drives}
        self.by_id = {d.id: d for d in self.drives}
        self._rpdo_routes: dict[int, _Drive] = {}
        self._watched: set[int] = set()
        self._subscribed: set[tuple] = set()
        self._abort: tuple | None = None
        self._closing, self._wake = threading.Event(), threading.Event()
        self._attach(bus)
        self._heartbeat_thread = threading.Thread(target=self._heartbeat_loop, name="drive-sim-heartbeat", daemon=True)
        try:
            with self._lock:        # a master's first SDO waits until the start faults are in force
                now = time.monotonic()
                for d in self.drives:
                    d.reset_communication()
                    d.boot(now)
                self._start_faults(settings, faults)
        except ValidationError:
            self.close()
            raise
        self._heartbeat_thread.start()

    def _start_faults(self, settings: Settings, faults: dict | None) -> None:
        """The faults in force from the start; ValidationError naming where a bad request came from."""
        source = "faults" if faults is not None else "sim_drive_faults"
        try:
            if faults is None and settings.sim_drive_faults:
                faults = _json_map(settings.sim_drive_faults)
            if faults and not isinstance(faults, dict):
                raise ValidationError(f"must be a map of fault fields, got {faults!r:.80}")
            if faults:
                self.set_faults(**faults)
        except ValidationError as exc:
            raise ValidationError(f"{source}: {exc}") from None

    def _init_plant(self, robot: RobotConfig, settings: Settings, joints: list[JointDrive]) -> None:
        start = (np.array(settings.sim_start_clarke_m, dtype=float).reshape(-1, 2)
                 if settings.sim_start_clarke_m else None)
        y0 = [seg.layout.joints_from_clarke(start[seg.index]) if start is not None else np.zeros(seg.n)
              for seg in robot.segments]
        self._y = np.array([y0[d.segment][d.joint] for d in joints], dtype=float)
        self._u = self._y.copy()
        self._tmp = np.empty_like(self._y)
        self._gain = np.array([d.polarity * d.counts_per_m for d in joints], dtype=float)
        self._offset = np.array([d.offset_counts for d in joints], dtype=float)
        self._t1 = robot.plant.time_constant_s
        self._noise = robot.plant.noise_amplitude_m
        self._rng = np.random.default_rng(settings.plant_seed)
        self._t = time.monotonic()

    def _attach(self, bus: can.BusABC) -> None:
        """canopen on the caller's bus: ``Network(bus).connect()`` only starts the notifier when
        a bus is given (it opens no bus); the drives' SDO servers, NMT and SYNC subscribe."""
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
        for d in self.drives:
            d.node.associate_network(self.network)
            self._subscribe(c4.SDO_RX_BASE + d.id, self._on_sdo)
        self._subscribe(0x000, self._on_nmt)
        self._subscribe(c4.SYNC_COB_ID, self._on_sync)
        self.network.connect()

    def _subscribe(self, cob_id: int, callback) -> None:
        self.network.subscribe(cob_id, callback)
        self._subscribed.add((cob_id, callback))

    # ------------------------------------------------------------ plant
    def advance(self, now: float) -> None:
        """Every PT1 to ``now`` (monotonic) in closed form, holding the inputs in force."""
        dt = now - self._t
        if dt <= 0:
            return
        a = math.exp(-dt / self._t1)
        np.multiply(self._u, 1.0 - a, out=self._tmp)
        self._y *= a
        self._y += self._tmp
        self._t = now

    def _measure(self) -> list[int]:
        """Every drive's position actual [counts]: counts of position plus noise, int32-clipped."""
        if self._noise > 0:
            np.add(self._y, self._rng.uniform(-self._noise, self._noise, self._y.shape), out=self._tmp)
        else:
            self._tmp[:] = self._y
        self._tmp *= self._gain
        self._tmp += self._offset
        np.rint(self._tmp, out=self._tmp)
        np.clip(self._tmp, INT32_MIN, INT32_MAX, out=self._tmp)
        return self._tmp.astype(np.int64).tolist()

    def measure_one(self, drive: _Drive) -> int:
        """One drive's position actual now [counts], with noise."""
        self.advance(time.monotonic())
        drive.position_counts = self._measure()[drive.i]
        return drive.position_counts

    def true_counts(self, i: int) -> int:
        """Drive i's position without noise [counts]."""
        return int(np.clip(np.rint(self._offset[i] + self._gain[i] * self._y[i]), INT32_MIN, INT32_MAX))

    def hold(self, i: int) -> None:
        """Drive i stops where it is (input = position)."""
        self.advance(time.monotonic())
        self._u[i] = self._y[i]

    def set_input(self, i: int, metres: float) -> None:
        """The held input [m] of joint ``i``'s PT1."""
        self._u[i] = metres

    def position_m(self, segment: int, joint: int) -> float:
        """The true (noise-free) joint position [m] now (tests, diagnostics)."""
        with self._lock:
            self.advance(time.monotonic())
            return float(self._y[self.by_node[(segment, joint)].i])

    # ------------------------------------------------------------ bus
    def send(self, cob_id: int, data: bytes) -> None:
        """Send one 11-bit frame."""
        self.send_msg(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def send_msg(self, msg: can.Message) -> None:
        """Send with canopen's send lock (the message may be reused: python-can's virtual and
        socketcan buses copy it within ``send``)."""
        try:
            with self.network.send_lock:
                self.bus.send(msg)
        except can.CanError as exc:
            self.counts["send_errors"] += 1
            if self.counts["send_errors"] in (1, 10, 100, 1000):
                log.warning("drive-sim: %s", exc)

    def emcy(self, drive: _Drive, code: int) -> None:
        """EMCY of ``drive`` (CiA 301: code, error register, 5 manufacturer bytes)."""
        self.send(c4.EMCY_BASE + drive.id, c4.encode_emcy(code, error_register(code)))
        self.counts["emcy"] += 1

    def route_rpdo(self, drive: _Drive, cob_id: int | None) -> None:
        """RPDO COB-IDs -> drives; subscriptions are only ever added (races none with the notifier)."""
        for cob, d in list(self._rpdo_routes.items()):
            if d is drive:
                del self._rpdo_routes[cob]
        if cob_id is None:
            return
        self._rpdo_routes[cob_id] = drive
        if (cob_id, self._on_rpdo) not in self._subscribed:
            self._subscribe(cob_id, self._on_rpdo)

    def watch_heartbeat(self, producer: int) -> None:
        """Receive the heartbeats of node ``producer`` (for the drives' heartbeat consumers)."""
        if producer not in self._watched:
            self._watched.add(producer)
            self._subscribe(c4.HEARTBEAT_BASE + producer, self._on_heartbeat)

    def _on_heartbeat(self, can_id: int, data, timestamp: float) -> None:
        producer, now = can_id - c4.HEARTBEAT_BASE, time.monotonic()
        with self._lock:
            for d in self.drives:
                if d.consumer is not None and d.consumer[0] == producer:
                    d.heartbeat_seen(now)
        self.wake_heartbeats()

    def _on_rpdo(self, can_id: int, data, timestamp: float) -> None:
        with self._lock:
            drive = self._rpdo_routes.get(can_id)
            if drive is not None:
                drive.on_rpdo(data)

    def _on_sdo(self, can_id: int, data, timestamp: float) -> None:
        drive = self.by_id[can_id - c4.SDO_RX_BASE]
        with self._lock:
            if drive.nmt in (c4.NMT_PRE_OPERATIONAL, c4.NMT_OPERATIONAL):   # not when stopped
                drive.node.sdo.on_request(can_id, data, timestamp)

    def _on_nmt(self, can_id: int, data, timestamp: float) -> None:
        if len(data) < 2:
            return
        cs, node_id = data[0], data[1]
        with self._lock:
            now = time.monotonic()
            for d in self.drives if node_id == 0 else [self.by_id[node_id]] if node_id in self.by_id else []:
                d.nmt_command(cs, now)
        self.wake_heartbeats()

    def _on_sync(self, can_id: int, data, timestamp: float) -> None:
        """One SYNC for every drive in one pass: sample, check, TPDOs, buffered targets."""
        now = time.monotonic()
        with self._lock:
            self.counts["syncs"] += 1
            if time.time() - timestamp > self.late_s:
                self.counts["late_steps"] += 1
            self.advance(now)
            positions = self._measure()
            for d in self.drives:
                d.position_counts = positions[d.i]
                if d.nmt == c4.NMT_OPERATIONAL:
                    d.on_sync()

    # ------------------------------------------------------------ heartbeats
    def wake_heartbeats(self) -> None:
        """Wake the heartbeat thread (a period or a deadline changed)."""
        self._wake.set()

    def _heartbeat_loop(self) -> None:
        """Heartbeats at absolute due times; a late pass sends once and counts the skipped periods."""
        while not self._closing.is_set():
            self._wake.clear()
            now = time.monotonic()
            due, frames = now + 1.0, []
            with self._lock:
                for d in self.drives:
                    if d.hb_due <= now + _EPS_S:
                        missed = int((now - d.hb_due) // d.hb_period_s)
                        d.hb_due += (missed + 1) * d.hb_period_s
                        self.counts["heartbeats_missed"] += missed
                        if d.heartbeat_on:
                            frames.append((c4.HEARTBEAT_BASE + d.id, bytes((d.nmt,))))
                    if d.consumer_deadline <= now:
                        d.heartbeat_lost()
                    due = min(due, d.hb_due, d.consumer_deadline)
                self.counts["heartbeats"] += len(frames)
            for cob_id, data in frames:
                self.send(cob_id, data)
            self._wake.wait(max(0.0, due - time.monotonic()))

    # ------------------------------------------------------------ faults
    def set_faults(self, **fields) -> dict:
        """Inject faults and return the faults now in force; all or nothing.

        Parameters (each optional)
        --------------------------
        drive_fault : list of [segment, joint]
            These drives fault (EMCY 0x2310 continuous over-current, state Fault).
        following_error : list of [segment, joint]
            These joints slip by twice their following error window: the next SYNC in
            operation enabled sees the following error (bit 13, EMCY 0x8611, Fault).
        heartbeat_stop, heartbeat_resume : list of [segment, joint]
            Stop (resume) these drives' heartbeats and TPDOs.
        reboot : list of [segment, joint]
            Power-cycle these drives: data store to EDS defaults, switch on disabled,
            boot-up message, pre-operational.
        sdo_abort : {"node": [segment, joint], "index": int, "abort_code": int} or None
            Every SDO upload and download of ``index`` on that node is aborted with
            ``abort_code``; None clears it.

        Nodes must exist in the robot file; a node another process simulates has no effect.

        Raises
        ------
        ValidationError
            Naming the first bad field; then nothing has changed.
        """
        unknown = sorted(map(str, set(fields) - set(FAULT_FIELDS)))
        if unknown:
            raise ValidationError(f"unknown fault field(s) {unknown}; known: {list(FAULT_FIELDS)}")
        lists = {name: self._nodes(name, fields.get(name)) for name in FAULT_FIELDS if name != "sdo_abort"}
        both = lists["heartbeat_stop"] & lists["heartbeat_resume"]
        if both:
            raise ValidationError(f"heartbeat_resume: {sorted(both)} also in heartbeat_stop")
        abort = self._sdo_abort(fields["sdo_abort"]) if "sdo_abort" in fields else False
        with self._lock:
            self._apply(lists, abort)
            return self.faults()

    def _apply(self, lists: dict, abort) -> None:
        now = time.monotonic()
        mine = {name: [self.by_node[n] for n in sorted(nodes) if n in self.by_node] for name, nodes in lists.items()}
        for d in mine["drive_fault"]:
            d.fault(EMCY_OVER_CURRENT)
        for d in mine["following_error"]:
            self.advance(now)
            self._y[d.i] += 2.0 * (d.window + 1) / abs(self._gain[d.i])
            if not d.active:
                self._u[d.i] = self._y[d.i]
        for d in mine["heartbeat_stop"]:
            d.heartbeat_on = False
        for d in mine["heartbeat_resume"]:
            d.heartbeat_on = True
        for d in mine["reboot"]:
            d.reboot(now)
        if abort is not False:
            for d in self.drives:
                d.sdo_abort = None
            if abort is not None and abort[0] in self.by_node:
                self.by_node[abort[0]].sdo_abort = abort[1:]
            self._abort = abort
        self.wake_heartbeats()

    def faults(self) -> dict:
        """The faults in force: stopped heartbeats, the SDO abort, drives in Fault."""
        abort = self._abort
        return {"heartbeat_stopped": [[d.joint.segment, d.joint.joint] for d in self.drives if not d.heartbeat_on],
                "sdo_abort": None if abort is None else {"node": list(abort[0]), "index": abort[1],
                                                         "abort_code": abort[2]},
                "in_fault": [[d.joint.segment, d.joint.joint] for d in self.drives if d.state is State.FAULT]}

    def _nodes(self, name: str, value) -> set[tuple[int, int]]:
        """``value`` as a set of (segment, joint) nodes of the robot, or ValidationError naming ``name``."""
        if value is None:
            return set()
        if not isinstance(value, (list, tuple)):
            raise ValidationError(f"{name} must be a list of [segment, joint] pairs, got {value!r:.80}")
        return {self._node(name, pair) for pair in value}

    def _node(self, name: str, pair) -> tuple[int, int]:
        if (not isinstance(pair, (list, tuple)) or len(pair) != 2
                or not all(isinstance(x, Integral) and not isinstance(x, bool) for x in pair)):
            raise ValidationError(f"{name} must be a list of [segment, joint] pairs, got {pair!r:.80} in it")
        s, j = int(pair[0]), int(pair[1])
        if not (0 <= s < len(self.robot.segments) and 0 <= j < self.robot.segments[s].n):
            raise ValidationError(f"{name}: no node segment {s} joint {j} in robot {self.robot.name!r} "
                                  f"({len(self.robot.segments)} segments)")
        return s, j

    def _sdo_abort(self, value) -> tuple | None:
        if value is None:
            return None
        if not isinstance(value, dict) or set(value) != {"node", "index", "abort_code"}:
            raise ValidationError(f"sdo_abort must be None or a map with node, index, abort_code, got {value!r:.80}")
        node = self._node("sdo_abort.node", value["node"])
        for key, top in (("index", 0xFFFF), ("abort_code", 0xFFFFFFFF)):
            v = value[key]
            if isinstance(v, bool) or not isinstance(v, Integral) or not 0 < v <= top:
                raise ValidationError(f"sdo_abort.{key} must be an integer in 1..0x{top:X}, got {v!r:.80}")
        return node, int(value["index"]), int(value["abort_code"])

    # ------------------------------------------------------------ stats, lifecycle
    def snapshot(self) -> dict:
        """Plain data for stats: ``counts`` (:data:`COUNTS`; ``late_steps``: SYNCs handled more than
        half a sample time after their receive stamp), the faults in force (:meth:`faults`) and
        per node (``S<s>J<j>``) its node id, NMT state, CiA 402 state and statusword."""
        with self._lock:
            return {"counts": dict(self.counts), "faults": self.faults(),
                    "nodes": {d.name: d.describe() for d in self.drives}}

    def run(self, stop: threading.Event, on_snapshot=None, period_s: float = 1.0) -> None:
        """Block until ``stop`` is set (the notifier and heartbeat threads do the work); every
        ``period_s`` hand :meth:`snapshot` to ``on_snapshot`` and re-raise a notifier failure."""
        while not stop.wait(period_s):
            self.network.check()
            if on_snapshot is not None:
                on_snapshot(self.snapshot())

    def close(self) -> None:
        """Stop heartbeats and the notifier, unsubscribe; the bus stays open (it is the caller's)."""
        self._closing.set()
        self._wake.set()
        if self._heartbeat_thread.is_alive():
            self._heartbeat_thread.join(2.0)
        if self.network.notifier is not None:
            self.network.notifier.stop(self.network.NOTIFIER_SHUTDOWN_TIMEOUT)
        for cob_id, callback in self._subscribed:
            self.network.unsubscribe(cob_id, callback)
        self._subscribed.clear()

    def __enter__(self) -> "SimulatedDrives":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
