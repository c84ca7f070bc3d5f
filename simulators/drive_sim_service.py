"""``clarke run drive-sim``: the simulated CiA 402 drives as their own process (on SocketCAN).

With ``can_interface = "virtual"`` the bus is in-process only, so a separate drive-sim process
would see no master: run the bridge alone then (it embeds the simulated drives).

The bus is a plain python-can bus (:func:`robot_bridge.bus.open_python_can_bus`), not the
project's :class:`~robot_bridge.bus.CanBus`: canopen needs the raw bus to run its notifier on.
Faults are served on the queryable ``clarke/<robot>/drive-sim/faults`` (msgpack request: the
fields of :meth:`SimulatedDrives.set_faults`; answer ``{"ok": True, **faults}`` or
``{"ok": False, "error": ...}``, and a bad request changes nothing); ``sim_drive_faults`` (JSON,
the same request) is in force from the start. The stats' ``detail["drive_sim"]`` is
:meth:`SimulatedDrives.snapshot`, renewed every second.
"""

from __future__ import annotations


from common import keys
from common.config import Settings
from common.errors import ConfigError
from common.robot import RobotConfig
from robot_bridge.bridge import serve_fault_requests
from robot_bridge.bus import open_python_can_bus
from services.runtime import Service

from .drive_sim import FAULT_FIELDS, SimulatedDrives


def serve_faults(svc: Service, robot: RobotConfig, sim: SimulatedDrives) -> None:
    """Queryable ``clarke/<robot>/drive-sim/faults``: a msgpack fault request in, the faults in force out."""
    serve_fault_requests(svc, keys.drive_faults_key(robot.name), FAULT_FIELDS, sim.set_faults)


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the simulated drives on SocketCAN (their own process) until stopped."""
    if settings.can_interface == "virtual":
        raise ConfigError("drive-sim on the virtual interface would be alone in its process: "
                          "use can_interface=socketcan, or run the bridge, which embeds the simulated drives")
    segments = settings.segment_indices(len(robot.segments))
    with Service("drive-sim", robot, settings, segments) as svc:
        bus = open_python_can_bus(settings.can_interface, settings.can_channel, fd=settings.can_fd)
        try:
            sim = SimulatedDrives(robot, settings, bus, segments)
            try:
                serve_faults(svc, robot, sim)
                svc.declare_alive()
                svc.make_realtime()
                sim.run(svc.stop, on_snapshot=lambda snapshot: svc.stats.detail.update(drive_sim=snapshot))
                svc.log.info("drive-sim: %s", sim.snapshot()["counts"])
            finally:
                sim.close()
        finally:
            bus.shutdown()
    return 0
