"""What the CANopen master sees on its bus: foreign frames, and the states its drives were last seen in.

Pure: no bus, no canopen.

The master hears every frame on the bus. Some of them only it may send, and some a drive may
send only once per SYNC. Seen otherwise, they are signs of a second master or of a babbling
node (issue 26: a rogue SYNC at 1 kHz was caught only after 1.51 s, through the following
errors it caused):

================  =========================  ==============================================
kind              COB-ID                     why it is foreign
================  =========================  ==============================================
``foreign_sync``  0x080                      the master produces the only SYNC; it never
                                             receives its own frames
``foreign_nmt``   0x000                      NMT commands come from the master alone
``foreign_rpdo``  0x200 + id of its drives   its drives' targets come from the master alone
``master_id``     0x700 + 127                a heartbeat with the master's own node id
``extra_tpdo``    0x180 + id of its drives   more TPDO1s from a drive than SYNCs sent
================  =========================  ==============================================

``extra_tpdo``: a drive answers each SYNC with one TPDO1 (transmission type 1). Each TPDO1 is
put against the oldest SYNC of that drive not yet answered; one with no such SYNC is extra.
A foreign SYNC counts as a SYNC here: the drives' answers to it are not foreign, the SYNC is.
A drive that answers late (a busy machine, a stalled emulator) answers every SYNC it got,
so nothing is extra; but the SYNCs a drive left unanswered (stopped, rebooted, silent) are
forgotten beyond the latest ``window`` of them, so that a babbling node is still seen within
a bounded time after a silence. :func:`tpdo_window` sets ``window`` to the SYNCs of the
heartbeat supervision's longest allowance.

The drives' states (:func:`drive_seen`): the NMT state comes from the latest heartbeat, the
CiA 402 state from the latest statusword (TPDO1, or SDO at start-up and reset), each with the
bus time it was seen. A stopped or pre-operational drive sends no PDOs, so its CiA 402 state is
not known: it is reported as ``unknown since <time of its last statusword>``, with the state
it was last seen in, never as that state (issue 26: after an NMT stop the status showed 20/20
drives in operation enabled next to 20 faults). So is a drive whose statusword is older than
the ``window`` of SYNCs.
"""

from __future__ import annotations

import math
import time

from . import cia402

#: The kinds of foreign frames, in the order of the table above.
KINDS = ("foreign_sync", "foreign_nmt", "foreign_rpdo", "master_id", "extra_tpdo")


def tpdo_window(sample_time_s: float, heartbeat_period_s: float) -> int:
    """SYNCs a drive may leave unanswered and still answer later: 3.5 heartbeat periods (1.5 to
    be judged silent, plus the receive path's allowance of 2, ``CanopenBridge.monitor_now``),
    plus 2 SYNCs, at least 2."""
    return max(2, math.ceil(3.5 * heartbeat_period_s / sample_time_s) + 2)


class BusWatch:
    """Classifies received frames as foreign or not (:meth:`frame`, :meth:`tpdo`) and counts them.

    ``node_ids``: the master's drives; ``master_id``: its own node id (heartbeat);
    ``window``: see the module docstring. :meth:`sync_sent` is called just before each SYNC
    the master sends (from its cycle); :meth:`tpdo` from the receive thread. ``counts`` holds
    the foreign frames per kind, ``last`` the latest as ``(kind, cob_id)``.
    """

    def __init__(self, node_ids, master_id: int, window: int):
        self.window = window
        self.rpdo_ids = {cia402.RPDO1_BASE + n for n in node_ids}
        self.master_heartbeat = cia402.HEARTBEAT_BASE + master_id
        self.syncs = 0                                 # SYNCs sent (counted before each goes out)
        self.answered = {n: 0 for n in node_ids}       # per drive: SYNCs its TPDO1s stand for
        self.counts = dict.fromkeys(KINDS, 0)
        self.last: tuple[str, int] | None = None

    def sync_sent(self) -> None:
        """The master is about to send a SYNC."""
        self.syncs += 1

    def frame(self, cob_id: int) -> str | None:
        """The kind of foreign frame ``cob_id`` is (counted), or None: one the master may receive."""
        if cob_id == cia402.SYNC_COB_ID:
            kind = "foreign_sync"
            self.syncs += 1    # the drives answer it too: their TPDOs are not what is foreign
        elif cob_id == 0x000:
            kind = "foreign_nmt"
        elif cob_id in self.rpdo_ids:
            kind = "foreign_rpdo"
        elif cob_id == self.master_heartbeat:
            kind = "master_id"
        else:
            return None
        self._count(kind, cob_id)
        return kind

    def tpdo(self, node_id: int) -> bool:
        """A TPDO1 of ``node_id`` arrived: True (counted as ``extra_tpdo``) when no SYNC of the
        window is left for it to answer."""
        syncs, answered = self.syncs, self.answered[node_id]
        if answered >= syncs:
            self._count("extra_tpdo", cia402.TPDO1_BASE + node_id)
            return True
        self.answered[node_id] = max(answered + 1, syncs - self.window + 1)
        return False

    def _count(self, kind: str, cob_id: int) -> None:
        self.counts[kind] += 1
        self.last = (kind, cob_id)


#: How a foreign frame is named in a fault's log line.
FOREIGN_TEXT = {"foreign_sync": "a SYNC the master did not send",
                "foreign_nmt": "an NMT command the master did not send",
                "foreign_rpdo": "an RPDO to its drive the master did not send",
                "master_id": "a heartbeat with the master's own node id",
                "extra_tpdo": "a TPDO1 with no SYNC left to answer (two for one SYNC)"}


def drive_seen(drive, oldest_sync_s: float) -> dict:
    """The states ``drive`` (a :class:`robot_bridge.canopen402.master.Drive`) was last seen in:
    ``nmt`` and ``nmt_seen`` (latest heartbeat), ``cia402`` and ``cia402_seen`` (latest
    statusword), bus times in s since the epoch (None: never), ``current`` and ``text``.

    The CiA 402 state is current while the drive's NMT state lets it send PDOs (operational, or
    no heartbeat since the statusword) and its statusword is newer than ``oldest_sync_s`` (the
    oldest SYNC the TPDO supervision remembers, 0: none); ``text`` is then that state, else
    ``unknown since <time of the statusword> (NMT <state>, last seen <state>)``."""
    nmt = cia402.NMT_NAMES.get(drive.nmt, f"0x{drive.nmt:02X}") if drive.nmt is not None else None
    state = drive.state.value if drive.state else None
    no_pdos = drive.nmt is not None and drive.nmt != cia402.NMT_OPERATIONAL and drive.nmt_rx_s >= drive.status_rx_s
    current = state is not None and not no_pdos and drive.status_rx_s > oldest_sync_s
    if current:
        text = state
    elif drive.status_rx_s > 0:
        text = (f"unknown since {_utc(drive.status_rx_s)} (NMT {nmt or 'not heard'}, "
                f"last seen {state or 'in an undefined state'})")
    else:
        text = f"unknown (no statusword yet, NMT {nmt or 'not heard'})"
    return {"nmt": nmt, "nmt_seen": round(drive.nmt_rx_s, 3) or None, "cia402": state,
            "cia402_seen": round(drive.status_rx_s, 3) or None, "current": current, "text": text}


def _utc(t: float) -> str:
    """``HH:MM:SS.mmmZ`` of the epoch time ``t``."""
    return time.strftime("%H:%M:%S", time.gmtime(t)) + f".{int(t % 1 * 1000):03d}Z"
