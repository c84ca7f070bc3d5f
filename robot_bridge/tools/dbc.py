"""A DBC database of the CAN protocol of one robot, generated from its design.

Pure: returns text. A DBC lets standard tools (cantools, SavvyCAN, CANalyzer, Wireshark
plugins) decode the bridge's traffic; the layout it describes is the one of
:mod:`robot_bridge.can_ids` and :mod:`robot_bridge.frames` (``docs/can-protocol.md``).

==================  =====================  ==========  ======================================
message             id                     sender      signals
==================  =====================  ==========  ======================================
``CMD_S<s>_F<k>``   frame_id(1, s, k)      Bridge      CRC, Counter, Target_J<3k> .. (3 max)
``FB_S<s>_J<i>``    frame_id(2, s, i)      S<s>_J<i>   CRC, Counter, Status, Position
``HB_S<s>_J<i>``    frame_id(3, s, i)      S<s>_J<i>   CRC, Counter, State
==================  =====================  ==========  ======================================

With CAN FD there is one command message per segment, ``CMD_S<s>_F0``, carrying every
``Target_J<i>`` of the segment. Joint signals are signed 16-bit little endian, factor 1e-06,
unit ``m``; CRC is bits 0..7, Counter bits 8..11, Status/State bits 12..15.

Regenerate the shipped database of the paper's robot with ``python -m robot_bridge.tools.dbc``.
"""

from __future__ import annotations

import sys
from importlib import resources
from pathlib import Path

from common.errors import ValidationError
from common.robot import RobotConfig

from ..can_ids import Kind, check_robot_fits, frame_id
from ..e2e import COUNTER_MODULUS
from ..frames import JOINTS_PER_FRAME, LSB_M, POSITION_MAX_M, POSITION_MIN_M, NodeState, command_lengths

__all__ = ["dbc_for_robot", "message_name", "node_name", "demo_dbc_path"]

BRIDGE = "Bridge"
_EXTENDED_FLAG = 0x80000000     # how a DBC marks a 29-bit id
_V_FRAME_FORMATS = ('"StandardCAN","ExtendedCAN","reserved","J1939PG","reserved","reserved",'
                    '"reserved","reserved","reserved","reserved","reserved","reserved","reserved",'
                    '"reserved","StandardCAN_FD","ExtendedCAN_FD"')
_FORMAT_INDEX = {(False, False): 0, (True, False): 1, (False, True): 14, (True, True): 15}


def node_name(segment: int, joint: int) -> str:
    """The DBC node of one joint actuator, e.g. ``S0_J3``."""
    return f"S{segment}_J{joint}"


def message_name(kind: Kind, segment: int, index: int) -> str:
    """``CMD_S<s>_F<k>``, ``FB_S<s>_J<i>`` or ``HB_S<s>_J<i>``."""
    if kind == Kind.COMMAND:
        return f"CMD_S{segment}_F{index}"
    return {Kind.FEEDBACK: "FB", Kind.HEARTBEAT: "HB"}[Kind(kind)] + f"_S{segment}_J{index}"


def _factor() -> str:
    return repr(LSB_M)  # "1e-06"


def _signal(name: str, start: int, length: int, signed: bool, factor: str, lo, hi, unit: str,
            receivers: list[str]) -> str:
    sign = "-" if signed else "+"
    return (f' SG_ {name} : {start}|{length}@1{sign} ({factor},0) [{lo}|{hi}] "{unit}" '
            f'{",".join(receivers)}')


def _header_signals(receivers: list[str]) -> list[str]:
    return [_signal("CRC", 0, 8, False, "1", 0, 255, "", receivers),
            _signal("Counter", 8, 4, False, "1", 0, COUNTER_MODULUS - 1, "", receivers)]


def _joint_signal(name: str, start: int, receivers: list[str]) -> str:
    return _signal(name, start, 16, True, _factor(), f"{POSITION_MIN_M:.6f}", f"{POSITION_MAX_M:.6f}", "m", receivers)


def _text(value: str) -> str:
    """A DBC string literal body: no double quotes."""
    return str(value).replace('"', "'")


def dbc_for_robot(robot: RobotConfig, fd: bool = False, robot_id: int | None = None,
                  heartbeat_hz: float = 10.0) -> str:
    """The DBC text of every command, feedback and heartbeat message of ``robot``.

    Parameters
    ----------
    robot : RobotConfig
        At most 16 segments of at most 16 joints each.
    fd : bool
        Commands as one CAN FD message per segment (``VFrameFormat`` ``StandardCAN_FD`` or
        ``ExtendedCAN_FD``, ``CANFD_BRS`` 1, ``BusType`` ``CAN FD``).
    robot_id : int, optional
        0..255: extended 29-bit ids (``id | 0x80000000`` in the file). One database describes
        one robot; several robots on one bus use one database each.
    heartbeat_hz : float
        Heartbeat rate for the ``GenMsgCycleTime`` attribute; commands and feedback use the
        robot's ``framework.sample_time_s``.

    Returns
    -------
    str
        DBC text with ``\\n`` line ends; deterministic (no dates), so a generated file can be
        compared with a fresh one.

    Raises
    ------
    ValidationError
        The robot does not fit the id scheme, or a bad ``robot_id`` / ``heartbeat_hz``.
    """
    check_robot_fits(robot)
    if robot_id is not None:
        frame_id(Kind.COMMAND, 0, 0, robot_id)  # validates robot_id
    if isinstance(heartbeat_hz, bool) or not isinstance(heartbeat_hz, (int, float)) or not heartbeat_hz > 0:
        raise ValidationError(f"heartbeat_hz must be > 0, got {heartbeat_hz!r}")
    extended = robot_id is not None
    cycle_ms = max(1, round(robot.framework.sample_time_s * 1000.0))
    heartbeat_ms = max(1, round(1000.0 / heartbeat_hz))

    nodes = [BRIDGE] + [node_name(s, j) for s, seg in enumerate(robot.segments) for j in range(seg.n)]
    messages, comments, attributes, values = [], [], [], []

    def add(kind, segment, index, length, sender, signals, comment, cycle, is_fd=False):
        """One message with its signals and comment."""
        dbc_id = frame_id(kind, segment, index, robot_id) | (_EXTENDED_FLAG if extended else 0)
        messages.append(f"BO_ {dbc_id} {message_name(kind, segment, index)}: {length} {sender}")
        messages.extend(signals)
        messages.append("")
        comments.append(f'CM_ BO_ {dbc_id} "{comment}";')
        attributes.append(f'BA_ "GenMsgCycleTime" BO_ {dbc_id} {cycle};')
        if fd or extended:
            attributes.append(f'BA_ "VFrameFormat" BO_ {dbc_id} {_FORMAT_INDEX[(extended, is_fd)]};')
        if is_fd:
            attributes.append(f'BA_ "CANFD_BRS" BO_ {dbc_id} 1;')
        return dbc_id

    for s, seg in enumerate(robot.segments):
        lengths = command_lengths(seg.n, fd)
        for k, length in enumerate(lengths):
            joints = range(seg.n) if fd else range(JOINTS_PER_FRAME * k, min(seg.n, JOINTS_PER_FRAME * (k + 1)))
            receivers = [node_name(s, j) for j in joints]
            signals = _header_signals(receivers) + [
                _joint_signal(f"Target_J{j}", 16 + 16 * (j - joints[0]), [node_name(s, j)]) for j in joints]
            what = "CAN FD, zero padded" if fd else f"frame {k}"
            add(Kind.COMMAND, s, k, length, BRIDGE, signals,
                f"segment {s} joint targets {joints[0]}..{joints[-1]} [m] ({what})", cycle_ms, is_fd=fd)
        for j in range(seg.n):
            node = node_name(s, j)
            dbc_id = add(Kind.FEEDBACK, s, j, 4, node,
                         _header_signals([BRIDGE]) + [
                             _signal("Status", 12, 4, False, "1", 0, 15, "", [BRIDGE]),
                             _joint_signal("Position", 16, [BRIDGE])],
                         f"segment {s} joint {j} measured position [m]", cycle_ms)
            comments.append(f'CM_ SG_ {dbc_id} Status "bit 0 fault, bit 1 saturated, bit 2 not homed, '
                            f'bit 3 reserved";')
        for j in range(seg.n):
            dbc_id = add(Kind.HEARTBEAT, s, j, 2, node_name(s, j),
                         _header_signals([BRIDGE]) + [_signal("State", 12, 4, False, "1", 0, len(NodeState) - 1,
                                                              "", [BRIDGE])],
                         f"segment {s} joint {j} heartbeat", heartbeat_ms)
            values.append(f"VAL_ {dbc_id} State " + " ".join(
                f'{state.value} "{state.name.lower()}"' for state in reversed(NodeState)) + " ;")

    bus = "CAN FD" if fd else "CAN"
    ids = "extended ids, robot_id " + str(robot_id) if extended else "standard ids"
    lines = [
        'VERSION ""',
        "",
        "",
        "NS_ :",
        *(f"\t{tag}" for tag in ("NS_DESC_", "CM_", "BA_DEF_", "BA_", "VAL_", "CAT_DEF_", "CAT_",
                                 "FILTER", "BA_DEF_DEF_", "EV_DATA_", "ENVVAR_DATA_", "SGTYPE_",
                                 "SGTYPE_VAL_", "BA_DEF_SGTYPE_", "BA_SGTYPE_", "SIG_TYPE_REF_",
                                 "VAL_TABLE_", "SIG_GROUP_", "SIG_VALTYPE_", "SIGTYPE_VALTYPE_",
                                 "BO_TX_BU_", "BA_DEF_REL_", "BA_REL_", "BA_DEF_DEF_REL_",
                                 "BU_SG_REL_", "BU_EV_REL_", "BU_BO_REL_", "SG_MUL_VAL_")),
        "",
        "BS_:",
        "",
        "BU_: " + " ".join(nodes),
        "",
        "",
        *messages,
        "",
        f'CM_ "clarke-framework CAN protocol (docs/can-protocol.md), robot {_text(robot.name)}: '
        f'{len(robot.segments)} segments, {bus}, {ids}. Generated by robot_bridge.tools.dbc; do not edit.";',
        f'CM_ BU_ {BRIDGE} "the robot bridge: sends joint targets, receives feedback and heartbeats";',
        *(f'CM_ BU_ {node_name(s, j)} "actuator node of segment {s} joint {j}";'
          for s, seg in enumerate(robot.segments) for j in range(seg.n)),
        *comments,
        'BA_DEF_ "BusType" STRING ;',
        'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;',
        f'BA_DEF_ BO_ "VFrameFormat" ENUM {_V_FRAME_FORMATS};',
        'BA_DEF_ BO_ "CANFD_BRS" ENUM "0","1";',
        'BA_DEF_DEF_ "BusType" "CAN";',
        'BA_DEF_DEF_ "GenMsgCycleTime" 0;',
        'BA_DEF_DEF_ "VFrameFormat" "StandardCAN";',
        'BA_DEF_DEF_ "CANFD_BRS" "1";',
        f'BA_ "BusType" "{bus}";',
        *attributes,
        *values,
        "",
    ]
    return "\n".join(lines)


def demo_dbc_path() -> Path:
    """The shipped database of the paper's robot, ``robot_bridge/data/demo.dbc``."""
    return Path(str(resources.files("robot_bridge").joinpath("data/demo.dbc")))


def main(argv: list[str] | None = None) -> int:
    """Write ``dbc_for_robot(paper_demo())`` to the given path (default: the shipped demo.dbc)."""
    from common.robot import paper_demo

    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0]) if args else demo_dbc_path()
    path.write_text(dbc_for_robot(paper_demo()), encoding="ascii", newline="\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
