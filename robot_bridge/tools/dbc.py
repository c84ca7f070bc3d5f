"""A DBC database of the CAN protocol of one robot, generated from its design.

Pure: returns text. A DBC lets standard tools (cantools, SavvyCAN, CANalyzer, Wireshark
plugins) decode the bridge's traffic; the layout it describes is the one of
:mod:`robot_bridge.clarke_can.can_ids` and :mod:`robot_bridge.clarke_can.frames` (``docs/can-protocol.md``).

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

The database is built from cantools' own objects (:class:`cantools.database.can.Database`,
``Message``, ``Signal``, ``Node``; :func:`database_for_robot`) and cantools writes the DBC text
(``Database.as_dbc_string``), so cantools is a product dependency (``clarke dbc``).

Regenerate the shipped database of the paper's robot with ``python -m robot_bridge.tools.dbc``.

Why the hot path does not use this database: :mod:`robot_bridge.clarke_can.frames` packs frames by hand
(numpy / struct). Measured with ``timeit`` (best of 7 x 20000, cantools 45.1, Python 3.11, one
classic ``CMD_S0_F0`` frame of 3 targets):

=================================================================  ========
per frame                                                          time
=================================================================  ========
payload bytes, numpy ``astype("<i2").tobytes()`` as in frames.py   0.7 us
payload bytes, cantools ``Message.encode`` (scaled, strict)        9.2 us
payload bytes, cantools ``Message.encode(strict=False)``           3.6 us
payload + E2E CRC + Frame, hand-written                            5.1 us
payload + E2E CRC + Frame, cantools encode                         14.8 us
``frames.pack_command`` whole (checks, saturation, counters, CRC)  23-24 us
=================================================================  ========

cantools' encoding costs about 13 times the hand-written packing of the bytes (about 8.5 us
more per frame, some 70 us per sample time for the 8 command frames of the paper's robot);
most of ``pack_command``'s time is its argument checks and counter bookkeeping, which any
encoder would keep.
"""

from __future__ import annotations

import sys
from collections import OrderedDict
from importlib import resources
from pathlib import Path

from cantools.database.can import Bus, Database, Message, Node, Signal
from cantools.database.can.formats.dbc import DbcAttribute, DbcAttributeDefinition, DbcSpecifics
from cantools.database.conversion import BaseConversion

from common.errors import ValidationError
from common.robot import RobotConfig

from ..clarke_can.can_ids import Kind, check_robot_fits, frame_id
from ..clarke_can.e2e import COUNTER_MODULUS
from ..clarke_can.frames import JOINTS_PER_FRAME, LSB_M, POSITION_MAX_M, POSITION_MIN_M, NodeState, command_lengths

__all__ = ["dbc_for_robot", "database_for_robot", "message_name", "node_name", "demo_dbc_path"]

BRIDGE = "Bridge"
_V_FRAME_FORMATS = ["StandardCAN", "ExtendedCAN", "reserved", "J1939PG", *["reserved"] * 10,
                    "StandardCAN_FD", "ExtendedCAN_FD"]
_BUS_TYPE = DbcAttributeDefinition("BusType", default_value="CAN", type_name="STRING")
_CANFD_BRS = DbcAttributeDefinition("CANFD_BRS", default_value="1", kind="BO_", type_name="ENUM", choices=["0", "1"])
_DEFINITIONS = (
    _BUS_TYPE,
    DbcAttributeDefinition("GenMsgCycleTime", default_value=0, kind="BO_", type_name="INT", minimum=0, maximum=65535),
    DbcAttributeDefinition("VFrameFormat", default_value="StandardCAN", kind="BO_", type_name="ENUM",
                           choices=_V_FRAME_FORMATS),
    _CANFD_BRS,
)


def node_name(segment: int, joint: int) -> str:
    """The DBC node of one joint actuator, e.g. ``S0_J3``."""
    return f"S{segment}_J{joint}"


def message_name(kind: Kind, segment: int, index: int) -> str:
    """``CMD_S<s>_F<k>``, ``FB_S<s>_J<i>`` or ``HB_S<s>_J<i>``."""
    if kind == Kind.COMMAND:
        return f"CMD_S{segment}_F{index}"
    return {Kind.FEEDBACK: "FB", Kind.HEARTBEAT: "HB"}[Kind(kind)] + f"_S{segment}_J{index}"


def _unsigned(name: str, start: int, length: int, maximum: int, receivers: list[str], comment=None,
              choices=None) -> Signal:
    conversion = BaseConversion.factory(scale=1, offset=0, choices=choices)
    return Signal(name, start, length, byte_order="little_endian", is_signed=False, conversion=conversion,
                  minimum=0, maximum=maximum, unit="", receivers=receivers, comment=comment)


def _header_signals(receivers: list[str]) -> list[Signal]:
    return [_unsigned("CRC", 0, 8, 255, receivers), _unsigned("Counter", 8, 4, COUNTER_MODULUS - 1, receivers)]


def _joint_signal(name: str, start: int, receivers: list[str]) -> Signal:
    return Signal(name, start, 16, byte_order="little_endian", is_signed=True,
                  conversion=BaseConversion.factory(scale=LSB_M, offset=0), minimum=round(POSITION_MIN_M, 6),
                  maximum=round(POSITION_MAX_M, 6), unit="m", receivers=receivers)


def _text(value: str) -> str:
    """A DBC string literal body: no double quotes."""
    return str(value).replace('"', "'")


def database_for_robot(robot: RobotConfig, fd: bool = False, robot_id: int | None = None,
                       heartbeat_hz: float = 10.0) -> Database:
    """The cantools database of every command, feedback and heartbeat message of ``robot``.

    Parameters and errors as :func:`dbc_for_robot`.
    """
    check_robot_fits(robot)
    if robot_id is not None:
        frame_id(Kind.COMMAND, 0, 0, robot_id)  # validates robot_id
    if isinstance(heartbeat_hz, bool) or not isinstance(heartbeat_hz, (int, float)) or not heartbeat_hz > 0:
        raise ValidationError(f"heartbeat_hz must be > 0, got {heartbeat_hz!r}")
    extended = robot_id is not None
    cycle_ms = max(1, round(robot.framework.sample_time_s * 1000.0))
    heartbeat_ms = max(1, round(1000.0 / heartbeat_hz))
    messages: list[Message] = []

    def add(kind, segment, index, length, sender, signals, comment, cycle, is_fd=False):
        """One message with its signals and comment."""
        brs = DbcSpecifics(attributes=OrderedDict(CANFD_BRS=DbcAttribute("1", _CANFD_BRS))) if is_fd else None
        messages.append(Message(frame_id(kind, segment, index, robot_id), message_name(kind, segment, index),
                                length, signals, comment=comment, senders=[sender], cycle_time=cycle,
                                is_extended_frame=extended, is_fd=is_fd, dbc_specifics=brs, sort_signals=None))

    states = OrderedDict((state.value, state.name.lower()) for state in reversed(NodeState))
    for s, seg in enumerate(robot.segments):
        for k, length in enumerate(command_lengths(seg.n, fd)):
            joints = range(seg.n) if fd else range(JOINTS_PER_FRAME * k, min(seg.n, JOINTS_PER_FRAME * (k + 1)))
            signals = _header_signals([node_name(s, j) for j in joints]) + [
                _joint_signal(f"Target_J{j}", 16 + 16 * (j - joints[0]), [node_name(s, j)]) for j in joints]
            what = "CAN FD, zero padded" if fd else f"frame {k}"
            add(Kind.COMMAND, s, k, length, BRIDGE, signals,
                f"segment {s} joint targets {joints[0]}..{joints[-1]} [m] ({what})", cycle_ms, is_fd=fd)
        for j in range(seg.n):
            status = _unsigned("Status", 12, 4, 15, [BRIDGE],
                               comment="bit 0 fault, bit 1 saturated, bit 2 not homed, bit 3 reserved")
            add(Kind.FEEDBACK, s, j, 4, node_name(s, j),
                _header_signals([BRIDGE]) + [status, _joint_signal("Position", 16, [BRIDGE])],
                f"segment {s} joint {j} measured position [m]", cycle_ms)
        for j in range(seg.n):
            state = _unsigned("State", 12, 4, len(NodeState) - 1, [BRIDGE], choices=states)
            add(Kind.HEARTBEAT, s, j, 2, node_name(s, j), _header_signals([BRIDGE]) + [state],
                f"segment {s} joint {j} heartbeat", heartbeat_ms)

    bus = "CAN FD" if fd else "CAN"
    ids = "extended ids, robot_id " + str(robot_id) if extended else "standard ids"
    nodes = [Node(BRIDGE, "the robot bridge: sends joint targets, receives feedback and heartbeats")] + [
        Node(node_name(s, j), f"actuator node of segment {s} joint {j}")
        for s, seg in enumerate(robot.segments) for j in range(seg.n)]
    comment = (f"clarke-framework CAN protocol (docs/can-protocol.md), robot {_text(robot.name)}: "
               f"{len(robot.segments)} segments, {bus}, {ids}. Generated by robot_bridge.tools.dbc; do not edit.")
    specifics = DbcSpecifics(attributes=OrderedDict(BusType=DbcAttribute(bus, _BUS_TYPE)),
                             attribute_definitions=OrderedDict((d.name, d) for d in _DEFINITIONS))
    return Database(messages, nodes, [Bus("", comment=comment)], version="", dbc_specifics=specifics,
                    sort_signals=None)


def dbc_for_robot(robot: RobotConfig, fd: bool = False, robot_id: int | None = None,
                  heartbeat_hz: float = 10.0) -> str:
    """The DBC text of every command, feedback and heartbeat message of ``robot`` (written by cantools).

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
    db = database_for_robot(robot, fd=fd, robot_id=robot_id, heartbeat_hz=heartbeat_hz)
    return db.as_dbc_string(sort_signals=None).replace("\r\n", "\n")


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
