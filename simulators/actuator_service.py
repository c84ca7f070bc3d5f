"""``clarke run actuator-sim``: the simulated PT1 actuator bus as its own process (on SocketCAN).

With ``can_interface = "virtual"`` the bus is in-process only, so a separate actuator-sim
process would see no bridge: run the bridge alone then (it embeds the simulated bus).

The stats' ``detail["actuator_sim"]`` is :meth:`SimulatedActuators.snapshot`, renewed after every
heartbeat round: counts of missed feedback and heartbeat periods, late steps, dropped delayed
frames, rejected command frames, and the faults in force.
"""

from __future__ import annotations

from common.config import Settings
from common.errors import ConfigError
from common.robot import RobotConfig
from robot_bridge.bridge import serve_faults
from robot_bridge.bus import open_bus
from robot_bridge.clarke_can.can_ids import Kind, acceptance_filter
from services.runtime import Service

from .actuator_sim import SimulatedActuators


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the simulated actuator bus on SocketCAN (its own process) until stopped."""
    if settings.can_interface == "virtual":
        raise ConfigError("actuator-sim on the virtual interface would be alone in its process: "
                          "use can_interface=socketcan, or run the bridge, which embeds the simulated bus")
    segments = settings.segment_indices(len(robot.segments))
    with Service("actuator-sim", robot, settings, segments) as svc, \
            open_bus(settings.can_interface, settings.can_channel, fd=settings.can_fd,
                     filters=acceptance_filter((Kind.COMMAND,), settings.robot_id)) as bus:
        sim = SimulatedActuators(robot, settings, bus, segments)
        serve_faults(svc, robot, sim)
        svc.declare_alive()
        svc.make_realtime()
        sim.run(svc.stop, on_heartbeat=lambda snapshot: svc.stats.detail.update(actuator_sim=snapshot))
        svc.log.info("actuator-sim: %s", dict(sim.counts))
    return 0
