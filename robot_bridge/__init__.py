"""The robot bridge: Clarke coordinates decoded into joint targets on a bus, with limits, watchdog and node health; one subpackage per bus protocol (`clarke_can/`: the project's own E2E-protected CAN protocol, `canopen402/`: CANopen CiA 402).

The bridge is documented in docs/bridge.md, its CAN protocol in docs/can-protocol.md, CANopen
in docs/canopen.md. The simulated actuators and drives are in ``simulators/``.
"""
