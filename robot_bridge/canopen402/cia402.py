"""CiA 402 drive profile: the power state machine, controlword commands, statusword decoding.

Pure and bus-free; used by the bridge's CANopen master (:mod:`robot_bridge.canopen402.master`)
and by the simulated drives (:mod:`simulators.drive_sim`), so both sides read the same table.

The device control state machine of CiA 402 (IEC 61800-7-201), states and the statusword
bits that identify them (mask, value):

================================  ==========  ===========
state                             mask        value
================================  ==========  ===========
Not ready to switch on            0x004F      0x0000
Switch on disabled                0x004F      0x0040
Ready to switch on                0x006F      0x0021
Switched on                       0x006F      0x0023
Operation enabled                 0x006F      0x0027
Quick stop active                 0x006F      0x0007
Fault reaction active             0x004F      0x000F
Fault                             0x004F      0x0008
================================  ==========  ===========

Controlword commands (bits 0-3 and 7: switch on, enable voltage, quick stop (active low),
enable operation, fault reset): Shutdown 0x0006, Switch on 0x0007, Disable voltage 0x0000,
Quick stop 0x0002, Disable operation 0x0007, Enable operation 0x000F, Fault reset: a rising
edge of bit 7 (0x0080).
"""

from __future__ import annotations

import enum
import struct

# Object dictionary indices used by the bridge (CiA 301 and CiA 402).
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
CONSUMER_HEARTBEAT = 0x1016
PRODUCER_HEARTBEAT = 0x1017
RPDO1_COMM, RPDO1_MAP = 0x1400, 0x1600
TPDO1_COMM, TPDO1_MAP = 0x1800, 0x1A00
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
FOLLOWING_ERROR_WINDOW = 0x6065
TARGET_POSITION = 0x607A
INTERPOLATION_PERIOD = 0x60C2   # sub 1: value, sub 2: index (power of ten of the second)

#: Modes of operation (0x6060): cyclic synchronous position.
MODE_CSP = 8
#: COB-IDs (CiA 301 predefined connection set): function code + node id.
SYNC_COB_ID = 0x080
EMCY_BASE, TPDO1_BASE, RPDO1_BASE = 0x080, 0x180, 0x200
SDO_TX_BASE, SDO_RX_BASE, HEARTBEAT_BASE = 0x580, 0x600, 0x700
#: NMT states as a heartbeat reports them.
NMT_BOOTUP, NMT_STOPPED, NMT_OPERATIONAL, NMT_PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F
NMT_NAMES = {NMT_BOOTUP: "initialising", NMT_STOPPED: "stopped", NMT_OPERATIONAL: "operational",
             NMT_PRE_OPERATIONAL: "pre-operational"}

# Controlword commands.
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_DISABLE_OPERATION = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080

# Statusword bits.
SW_FAULT = 1 << 3
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_FOLLOWING_ERROR = 1 << 13   # operation-mode specific bit 13 in CSP: following error

#: EMCY error codes (CiA 301 / 402) the simulated drive raises and the bridge names.
EMCY_CODES = {
    0x0000: "error reset or no error",
    0x1000: "generic error",
    0x2310: "continuous over-current",
    0x3210: "DC link over-voltage",
    0x4310: "drive temperature",
    0x5530: "EEPROM or parameter error",
    0x8130: "heartbeat or life guard error",
    0x8611: "following error",
    0xFF00: "device specific",
}


class State(enum.Enum):
    """CiA 402 power states."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


# (mask, value, state), in the order the table above is tested.
_STATUS_PATTERNS = (
    (0x004F, 0x0000, State.NOT_READY_TO_SWITCH_ON),
    (0x004F, 0x0040, State.SWITCH_ON_DISABLED),
    (0x006F, 0x0021, State.READY_TO_SWITCH_ON),
    (0x006F, 0x0023, State.SWITCHED_ON),
    (0x006F, 0x0027, State.OPERATION_ENABLED),
    (0x006F, 0x0007, State.QUICK_STOP_ACTIVE),
    (0x004F, 0x000F, State.FAULT_REACTION_ACTIVE),
    (0x004F, 0x0008, State.FAULT),
)

#: The statusword bits 0-6 a drive shows in each state (bit 4 "voltage enabled" set where
#: power is on; the simulated drive reports exactly these, plus bit 9 "remote").
STATUS_BITS = {
    State.NOT_READY_TO_SWITCH_ON: 0x0000,
    State.SWITCH_ON_DISABLED: 0x0040,
    State.READY_TO_SWITCH_ON: 0x0021,
    State.SWITCHED_ON: 0x0033,
    State.OPERATION_ENABLED: 0x0037,
    State.QUICK_STOP_ACTIVE: 0x0017,
    State.FAULT_REACTION_ACTIVE: 0x001F,
    State.FAULT: 0x0008,
}


def state_of(statusword: int) -> State | None:
    """The power state a statusword shows, or None for a pattern CiA 402 does not define."""
    for mask, value, state in _STATUS_PATTERNS:
        if statusword & mask == value:
            return state
    return None


def statusword_for(state: State, following_error: bool = False, target_reached: bool = False) -> int:
    """The statusword a drive in ``state`` reports (bit 9 remote always set)."""
    word = STATUS_BITS[state] | SW_REMOTE
    if following_error:
        word |= SW_FOLLOWING_ERROR
    if target_reached:
        word |= SW_TARGET_REACHED
    return word


def command_of(controlword: int) -> str:
    """The state-machine command a controlword encodes: ``shutdown``, ``switch_on``,
    ``enable_operation``, ``disable_voltage``, ``quick_stop``, ``disable_operation`` or
    ``fault_reset`` (bit 7; its rising edge is what counts), following the CiA 402 table of
    controlword bits 0-3 and 7."""
    if controlword & 0x0080:
        return "fault_reset"
    bits = controlword & 0x000F
    if not bits & 0x0002:                    # enable voltage clear
        return "disable_voltage"
    if not bits & 0x0004:                    # quick stop (active low)
        return "quick_stop"
    if bits & 0x0001 == 0:                   # x110
        return "shutdown"
    if bits & 0x0008:
        return "enable_operation"            # 1111
    return "switch_on"                       # 0111 (also: disable operation from enabled)


def next_state(state: State, controlword: int, previous_controlword: int = 0) -> State:
    """The drive's state after receiving ``controlword`` (slave side of the state machine).

    Transitions by CiA 402 number; commands that do not apply in a state leave it unchanged.
    A fault reset acts only on the rising edge of bit 7 (``previous_controlword`` lacks it).
    Quick stop active stays there until Disable voltage (transition 12; quick stop option
    code 5 or 6: the drive holds, stopped, in quick stop).
    """
    command = command_of(controlword)
    if command == "fault_reset":
        if state is State.FAULT and not previous_controlword & 0x0080:
            return State.SWITCH_ON_DISABLED                                    # 15
        return state
    if state in (State.FAULT, State.FAULT_REACTION_ACTIVE, State.NOT_READY_TO_SWITCH_ON):
        return state
    if state is State.SWITCH_ON_DISABLED:
        return State.READY_TO_SWITCH_ON if command == "shutdown" else state    # 2
    if state is State.READY_TO_SWITCH_ON:
        if command == "switch_on":
            return State.SWITCHED_ON                                           # 3
        if command == "enable_operation":   # 3 + 4 at once, as most drives accept
            return State.OPERATION_ENABLED
        if command in ("disable_voltage", "quick_stop"):
            return State.SWITCH_ON_DISABLED                                    # 7
        return state
    if state is State.SWITCHED_ON:
        if command == "enable_operation":
            return State.OPERATION_ENABLED                                     # 4
        if command == "shutdown":
            return State.READY_TO_SWITCH_ON                                    # 6
        if command in ("disable_voltage", "quick_stop"):
            return State.SWITCH_ON_DISABLED                                    # 10
        return state
    if state is State.OPERATION_ENABLED:
        if command == "switch_on":
            return State.SWITCHED_ON                                           # 5 (disable operation)
        if command == "shutdown":
            return State.READY_TO_SWITCH_ON                                    # 8
        if command == "disable_voltage":
            return State.SWITCH_ON_DISABLED                                    # 9
        if command == "quick_stop":
            return State.QUICK_STOP_ACTIVE                                     # 11
        return state
    if state is State.QUICK_STOP_ACTIVE:
        if command == "disable_voltage":
            return State.SWITCH_ON_DISABLED                                    # 12
        return state
    return state


#: Master side: the controlword that moves a drive from each state towards Operation
#: enabled (None: already there). Fault needs an explicit reset (:data:`CW_FAULT_RESET`).
TOWARDS_ENABLED = {
    State.SWITCH_ON_DISABLED: CW_SHUTDOWN,
    State.READY_TO_SWITCH_ON: CW_SWITCH_ON,
    State.SWITCHED_ON: CW_ENABLE_OPERATION,
    State.OPERATION_ENABLED: None,
    State.QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE,
}


def decode_emcy(data: bytes) -> tuple[int, int, bytes]:
    """An EMCY frame's payload -> (error code, error register, 5 manufacturer bytes)."""
    if len(data) != 8:
        raise ValueError(f"an EMCY frame carries 8 bytes, got {len(data)}")
    code, register = struct.unpack_from("<HB", data)
    return code, register, bytes(data[3:8])


def encode_emcy(code: int, register: int, vendor: bytes = b"") -> bytes:
    """An EMCY payload: error code (u16), error register (u8), up to 5 manufacturer bytes."""
    return struct.pack("<HB", code, register) + bytes(vendor[:5]).ljust(5, b"\0")


def emcy_name(code: int) -> str:
    """A readable name of an EMCY error code (its class when the code is not in the table)."""
    if code in EMCY_CODES:
        return EMCY_CODES[code]
    return {0x1: "generic", 0x2: "current", 0x3: "voltage", 0x4: "temperature", 0x5: "device hardware",
            0x6: "device software", 0x7: "additional modules", 0x8: "monitoring", 0x9: "external",
            0xF: "additional functions"}.get(code >> 12, "unknown") + f" error 0x{code:04X}"
