"""Offline tools over the CAN protocol of the robot bridge, pure like it (no python-can, no bus).

- :mod:`robot_bridge.tools.dbc`: the DBC database of a robot's frames (the shipped one is
  ``robot_bridge/data/demo.dbc``, regenerated with ``python -m robot_bridge.tools.dbc``);
- :mod:`robot_bridge.tools.busload`: the worst-case bus load of a robot's traffic.
"""
