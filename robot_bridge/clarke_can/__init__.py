"""The project's own CAN protocol between the robot bridge and the joint actuator nodes (``bus_protocol = "clarke"``).

The protocol lives in three pure modules (no python-can, no bus); this package re-exports their
public names, so ``from robot_bridge import clarke_can as cp`` gives the whole protocol:

- :mod:`robot_bridge.clarke_can.can_ids`: arbitration ids (:func:`frame_id`, :func:`parse_id`,
  :class:`Kind`), robot ids, acceptance filters, :class:`Frame`;
- :mod:`robot_bridge.clarke_can.e2e`: CRC-8 SAE J1850, alive counters and the receiver-side
  :class:`E2EChecker` (AUTOSAR E2E profile 1);
- :mod:`robot_bridge.clarke_can.frames`: int16 fixed point, frame layouts, packing,
  :func:`decode` and :func:`check_robot_fits_protocol`.

The full contract, with tables, is ``docs/can-protocol.md``. Code of the bridge imports from the
three modules directly.
"""

from __future__ import annotations

from .can_ids import (CLASSIC_MAX_LENGTH, FD_LENGTHS, MAX_JOINTS, MAX_ROBOT_ID, MAX_SEGMENTS, Frame, Kind,
                      acceptance_filter, check_robot_fits, data_id, frame_id, parse_id)
from .e2e import (ACCEPTED, COUNTER_MODULUS, AliveCounter, AliveCounters, E2EChecker, E2EStatus, crc8_sae_j1850,
                  e2e_crc)
from .frames import (JOINTS_PER_FRAME, LSB_M, POSITION_MAX_M, POSITION_MIN_M, RAW_MAX, RAW_MIN, CommandFrame,
                     FeedbackFrame, FeedbackStatus, HeartbeatFrame, NodeState, check_robot_fits_protocol,
                     command_frame_count, command_lengths, decode, fd_length, pack_command, pack_feedback,
                     pack_heartbeat, position_m_from_raw, raw_from_position_m)

__all__ = [
    "Kind", "Frame", "FeedbackStatus", "NodeState", "E2EStatus", "ACCEPTED",
    "AliveCounter", "AliveCounters", "E2EChecker",
    "CommandFrame", "FeedbackFrame", "HeartbeatFrame",
    "frame_id", "parse_id", "data_id", "crc8_sae_j1850", "e2e_crc", "acceptance_filter",
    "raw_from_position_m", "position_m_from_raw", "command_frame_count", "command_lengths",
    "fd_length", "check_robot_fits", "check_robot_fits_protocol", "pack_command", "pack_feedback",
    "pack_heartbeat", "decode",
    "LSB_M", "RAW_MIN", "RAW_MAX", "POSITION_MIN_M", "POSITION_MAX_M", "COUNTER_MODULUS",
    "MAX_SEGMENTS", "MAX_JOINTS", "MAX_ROBOT_ID", "JOINTS_PER_FRAME", "FD_LENGTHS", "CLASSIC_MAX_LENGTH",
]
