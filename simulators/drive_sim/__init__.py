"""Simulated CiA 402 servo drives: every joint drive of a robot as a CANopen slave on one bus.

By concept: :mod:`~simulators.drive_sim.objects` (the object dictionary and SDO callbacks),
:mod:`~simulators.drive_sim.state` (NMT, the CiA 402 state machine, the heartbeat consumer),
:mod:`~simulators.drive_sim.pdo` (PDO mapping and SYNC timing), :mod:`~simulators.drive_sim.faults`
(fault requests), :mod:`~simulators.drive_sim.drives` (:class:`SimulatedDrives`: the plant, the
bus, the threads).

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

from .drives import COUNTS, NOTIFIER_CYCLE_S, SimulatedDrives
from .faults import FAULT_FIELDS
from .objects import EDS_NAME, eds_path, error_register

__all__ = ["COUNTS", "EDS_NAME", "FAULT_FIELDS", "NOTIFIER_CYCLE_S", "SimulatedDrives", "eds_path", "error_register"]
