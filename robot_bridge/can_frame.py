"""One CAN data frame as plain data (:class:`Frame`): what crosses the bus seam, whatever the protocol.

Classic CAN (ISO 11898-1: 11-bit or 29-bit identifier, at most 8 data bytes) and CAN FD (the
lengths :data:`FD_LENGTHS`, sent with bit-rate switching). Pure: no python-can, no bus. The
project's own protocol gives the ids a meaning (:mod:`robot_bridge.clarke_can.can_ids`); CANopen
its own (:mod:`robot_bridge.canopen402`). Every check raises :class:`common.errors.ValidationError`.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

from common.errors import ValidationError

__all__ = ["Frame", "FD_LENGTHS", "CLASSIC_MAX_LENGTH"]

#: Payload lengths a CAN FD frame can have (DLC 0..15).
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
#: Payload length of a classic CAN frame, at most [bytes].
CLASSIC_MAX_LENGTH = 8
_STANDARD_ID_MAX = 0x7FF
_EXTENDED_ID_MAX = 0x1FFFFFFF


def _int(name: str, value, low: int, high: int, where: str = "") -> int:
    """``value`` as int after checking it is an integer (not a bool) in low..high."""
    if type(value) is int:   # the common case, without the slower ABC check below
        if low <= value <= high:
            return value
    elif isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValidationError(f"{where}{name} must be an integer in {low}..{high}, got {value!r:.80}")
    if not low <= value <= high:
        raise ValidationError(f"{where}{name} must be in {low}..{high}, got {value!r}")
    return int(value)


def _flag(name: str, value) -> bool:
    if value is True or value is False:
        return value
    if not isinstance(value, np.bool_):
        raise ValidationError(f"{name} must be a bool, got {value!r:.80}")
    return bool(value)


@dataclass(frozen=True)
class Frame:
    """One CAN data frame as plain data.

    Parameters
    ----------
    arbitration_id : int
        0..0x7FF for a standard id, 0..0x1FFFFFFF for an extended id.
    data : bytes
        The payload; any bytes-like value is stored as ``bytes``. At most 8 bytes for a
        classic frame; for CAN FD one of :data:`FD_LENGTHS`.
    is_extended_id : bool
        29-bit identifier.
    is_fd : bool
        CAN FD frame (the bus sends it with bit-rate switching).

    Raises
    ------
    ValidationError
        Any field out of range or of the wrong type.
    """

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_fd: bool = False

    def __post_init__(self):
        extended = _flag("is_extended_id", self.is_extended_id)
        fd = _flag("is_fd", self.is_fd)
        limit = _EXTENDED_ID_MAX if extended else _STANDARD_ID_MAX
        ident = _int("arbitration_id", self.arbitration_id, 0, limit)
        data = self.data
        if type(data) is not bytes:
            if not isinstance(data, (bytes, bytearray, memoryview)):
                raise ValidationError(f"data must be bytes, got {type(data).__name__}")
            data = bytes(data)
        if fd and len(data) not in FD_LENGTHS:
            raise ValidationError(f"a CAN FD payload must have one of the lengths {FD_LENGTHS}, got {len(data)}")
        if not fd and len(data) > CLASSIC_MAX_LENGTH:
            raise ValidationError(f"a classic CAN payload has at most 8 bytes, got {len(data)}")
        for name, value in (("arbitration_id", ident), ("data", data), ("is_extended_id", extended),
                            ("is_fd", fd)):
            if getattr(self, name) is not value:   # normalised (an int subclass, a bytearray, np.bool_)
                object.__setattr__(self, name, value)
