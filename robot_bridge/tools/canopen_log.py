"""Read a candump log of CANopen traffic: every frame classified and its PDOs decoded with the EDS.

The classification follows the CiA 301 predefined connection set (function code = id >> 7):
NMT 0x000, SYNC 0x080, EMCY 0x080 + node, TPDO1 0x180 + node, RPDO1 0x200 + node, SDO
0x580 / 0x600 + node, heartbeat 0x700 + node. PDO payloads are decoded with the object
dictionary of the shipped EDS (``canopen.import_od``), using the mapping the bridge configures
(RPDO1: controlword 0x6040 + target position 0x607A; TPDO1: statusword 0x6041 + position
actual 0x6064), so a log decodes without the live system.

Used by the tests and by anyone checking a bus log of a CANopen demo::

    from robot_bridge.tools.canopen_log import read_log, summary
    print(summary(read_log("out/co/bus.log")))
"""

from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass, field

import can
import canopen

from ..canopen402 import cia402
from ..canopen402.master import eds_path

_KINDS = {0x0: "nmt", 0x1: "emcy", 0x3: "tpdo1", 0x4: "rpdo1", 0xB: "sdo_tx", 0xC: "sdo_rx", 0xE: "heartbeat"}
_PDO_FIELDS = {"rpdo1": (cia402.CONTROLWORD, cia402.TARGET_POSITION),
               "tpdo1": (cia402.STATUSWORD, cia402.POSITION_ACTUAL)}


@dataclass(frozen=True)
class LogFrame:
    """One logged frame: time, kind (``nmt``, ``sync``, ``emcy``, ``tpdo1``, ``rpdo1``, ``sdo_tx``,
    ``sdo_rx``, ``heartbeat`` or ``other``), node id (0 for broadcasts) and decoded fields."""

    t: float
    kind: str
    node: int
    data: bytes
    fields: dict = field(default_factory=dict)


def classify(can_id: int) -> tuple[str, int]:
    """(kind, node) of an 11-bit CANopen id."""
    if can_id == cia402.SYNC_COB_ID:
        return "sync", 0
    if can_id == 0:
        return "nmt", 0
    return _KINDS.get(can_id >> 7, "other"), can_id & 0x7F


class _Decoder:
    """PDO decoding with the EDS's object dictionary: each mapped object's name and data type
    (its ``struct`` format) taken from the OD once, then one precompiled struct per PDO."""

    def __init__(self, eds: str):
        od = canopen.import_od(eds, 1)     # data types and names do not depend on the node id
        self.pdo = {}
        for kind, indices in _PDO_FIELDS.items():
            variables = [od[index] for index in indices]
            fmt = "<" + "".join(type(v).STRUCT_TYPES[v.data_type].format.lstrip("<") for v in variables)
            self.pdo[kind] = (struct.Struct(fmt), [v.name for v in variables], indices)

    def fields(self, kind: str, node: int, data: bytes) -> dict:
        """The decoded fields of one frame (empty for kinds without a payload to decode)."""
        if kind in self.pdo:
            layout, names, indices = self.pdo[kind]
            if len(data) == layout.size:
                return {**dict(zip(names, layout.unpack(data))), "index": indices}
            return {}
        if kind == "heartbeat" and data:
            return {"state": data[0]}
        if kind == "emcy" and len(data) == 8:
            code, register, _ = cia402.decode_emcy(data)
            return {"code": code, "register": register}
        if kind == "nmt" and len(data) == 2:
            return {"command": data[0], "target": data[1]}
        return {}


def read_log(path: str, eds: str | None = None) -> list[LogFrame]:
    """Every frame of a candump ``-L`` log, classified and decoded."""
    decoder = _Decoder(eds or eds_path())
    out = []
    for msg in can.CanutilsLogReader(str(path)):
        if msg.is_extended_id:
            out.append(LogFrame(msg.timestamp, "other", 0, bytes(msg.data)))
            continue
        kind, node = classify(msg.arbitration_id)
        data = bytes(msg.data)
        out.append(LogFrame(msg.timestamp, kind, node, data, decoder.fields(kind, node, data)))
    return out


def pdo_values(frame: LogFrame) -> tuple[int, int]:
    """(controlword or statusword, target or actual position) of a decoded PDO frame."""
    a, b = frame.fields["index"]
    values = [v for k, v in frame.fields.items() if k != "index"]
    return values[0], values[1]


def summary(frames: list[LogFrame]) -> dict:
    """Frames per kind, and the SYNC intervals' median and 99th percentile [ms]."""
    kinds = Counter(f.kind for f in frames)
    syncs = sorted(f.t for f in frames if f.kind == "sync")
    gaps = sorted(b - a for a, b in zip(syncs, syncs[1:]))
    pick = (lambda q: round(gaps[min(len(gaps) - 1, int(q * len(gaps)))] * 1e3, 3)) if gaps else (lambda q: None)
    return {"frames": dict(kinds), "sync_interval_ms": {"p50": pick(0.5), "p99": pick(0.99),
                                                        "max": round(gaps[-1] * 1e3, 3) if gaps else None}}
