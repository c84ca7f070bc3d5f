"""CANopen CiA 402 drives behind the bridge (``bus_protocol = "canopen"``, docs/canopen.md).

- :mod:`robot_bridge.canopen402.bridge`: :class:`CanopenBridge`, the bridge with CiA 402 drives
  behind its hardware hooks, and the reset-faults queryable;
- :mod:`robot_bridge.canopen402.master`: the master (start-up, RPDO/SYNC cycle, supervision,
  fault reset, its own heartbeat);
- :mod:`robot_bridge.canopen402.watch`: what the master watches on the bus (EMCY, foreign
  frames, the TPDO window);
- :mod:`robot_bridge.canopen402.cia402`: the state machine, controlword, statusword and EMCY
  codes of CiA 402 (pure);
- ``data/clarke_drive.eds``: the drive's electronic data sheet.
"""
