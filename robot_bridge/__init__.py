"""The robot bridge: Clarke coordinates decoded into joint targets on a bus (the project's own E2E-protected CAN protocol, CANopen CiA 402), with limits, watchdog and node health; also the simulated actuator bus and CiA 402 drives.

The bridge is documented in docs/bridge.md, its CAN protocol in docs/can-protocol.md, CANopen
in docs/canopen.md.
"""
