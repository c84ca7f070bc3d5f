"""The simulated drive's object dictionary: the shipped EDS, canopen's LocalNode without its NMT slave, the SDO callbacks.

:class:`_DriveNode` holds what the master configured (data store) and answers SDOs; the drive's
live objects (statusword, position actual, controlword, target, error register) are read
through :meth:`_ObjectAccess.on_read`, and a stored download acts through
:meth:`_ObjectAccess.after_write`. Also the codes the drive answers and reports with (NMT
commands, SDO aborts, EMCY) and the error register of an EMCY code (CiA 301).
"""

from __future__ import annotations

import math
import time
from importlib import resources

from canopen import LocalNode
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError

from robot_bridge.canopen402 import cia402 as c4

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


class _ObjectAccess:
    """The SDO callbacks of a drive (a part of :class:`~simulators.drive_sim.state._Drive`)."""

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
