"""The bus protocols of the bridge, by the ``bus_protocol`` setting, and the hook that puts a simulator in its process.

Each protocol is a subpackage of :mod:`robot_bridge` whose ``bridge`` module has
``main(robot, settings, embed=None) -> int``: it opens the bus, builds its subclass of
:class:`robot_bridge.bridge.Bridge` (the hardware side: :meth:`~robot_bridge.bridge.Bridge.write_targets`,
:meth:`~robot_bridge.bridge.Bridge.on_frame`) and runs it until stopped. Adding a protocol
(Dynamixel next) is a new folder plus one line in :data:`PROTOCOLS` (and its name among the
choices of ``bus_protocol`` in :mod:`common.config`; a unit test keeps the two equal).

A protocol's module is imported only when chosen (the CANopen stack loads the ``canopen``
package), so the registry names modules, not objects.

The bridge never builds a simulator. With ``can_interface = "virtual"`` the bus is in-process
only, so whoever starts the bridge (``clarke run bridge``: :mod:`orchestration.embedded`) passes
``embed``: called with the service once the bridge's bus is open, it starts the simulated nodes
on the same virtual channel and returns an :class:`Embedded` (or None for none).
"""

from __future__ import annotations

import importlib
import threading
from dataclasses import dataclass, field
from typing import Callable

from common.config import Settings
from common.errors import ConfigError
from common.robot import RobotConfig
from services.runtime import Service

#: ``bus_protocol`` -> the module of its bridge (``main``), one line per protocol.
PROTOCOLS = {
    "clarke": "robot_bridge.clarke_can.bridge",      # the project's own frames with E2E (docs/can-protocol.md)
    "canopen": "robot_bridge.canopen402.bridge",     # CiA 402 drives: PDOs and SYNC (docs/canopen.md)
}


@dataclass
class Embedded:
    """A simulator in the bridge's process: its threads (started with the bridge's, joined on stop)
    and what to close after the bridge's bus is closed; ``what`` names it in the start-up log line."""

    what: str
    threads: list[threading.Thread] = field(default_factory=list)
    close: Callable[[], None] = lambda: None


#: The hook of :func:`main`: the bridge's service in, the simulator it runs beside the bridge out.
Embed = Callable[[Service], "Embedded | None"]


def protocol_module(name: str):
    """The module of the protocol ``name`` (a key of :data:`PROTOCOLS`), imported now."""
    try:
        return importlib.import_module(PROTOCOLS[name])
    except KeyError:
        raise ConfigError(f"bus_protocol must be one of {sorted(PROTOCOLS)}, got {name!r}") from None


def main(robot: RobotConfig, settings: Settings, embed: Embed | None = None) -> int:
    """Run the bridge of ``settings.bus_protocol`` until stopped; ``embed``: see the module docstring."""
    return protocol_module(settings.bus_protocol).main(robot, settings, embed)
