"""PDO configuration and timing of a simulated drive (CiA 301): RPDO1 and TPDO1 as the master mapped them, SYNC.

A PDO is built when the node starts (:meth:`_Pdos.load_pdos`) from the communication and
mapping parameters in the data store, as one precompiled :class:`struct.Struct`; mapping
writes are checked as CiA 301 asks (:meth:`_Pdos.check_pdo_write`). At a SYNC an operational
drive checks its following error, sends its synchronous TPDO (every n-th SYNC; type 0 only
when the data changed) and applies the buffered target of a synchronous RPDO.
"""

from __future__ import annotations

import struct

import can
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError

from robot_bridge.canopen402 import cia402 as c4

from .objects import (ABORT_CANNOT_MAP, ABORT_DEVICE_STATE, ABORT_PDO_LENGTH, ABORT_VALUE_RANGE, EMCY_FOLLOWING,
                      EMCY_PDO_LENGTH, PDO_INVALID, error_register)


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


class _Pdos:
    """The PDO side of a drive (a part of :class:`~simulators.drive_sim.state._Drive`)."""

    # ------------------------------------------------------------ SYNC (called by the simulator's pass)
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
