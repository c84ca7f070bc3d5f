"""Stand-in robot: PT1 actuators that follow ``command`` and publish ``measured``, per segment.

Until the robot bridge drives a (simulated) actuator bus, this service closes the loop over
Zenoh: every sample it decodes the latest command of each segment into joint targets (eq. (6)),
steps the exactly discretized PT1 actuators (:mod:`common.actuator`), and publishes the noisy
joint values and their Clarke coordinates (eq. (5)). It starts straight (all joints at 0) and
holds the last joint targets when commands stop.
"""

from __future__ import annotations

import numpy as np

from common import keys
from common.actuator import PT1Actuators
from common.config import Settings
from common.robot import RobotConfig

from .runtime import Service
from .schedule import PeriodicSchedule


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the simulated PT1 plant in place of the bridge: commands in, measurements out."""
    segments = settings.segment_indices(len(robot.segments))
    ts = settings.sample_time_for(robot)
    plant = robot.plant
    with Service("sim-plant", robot, settings, segments) as svc:
        seeds = np.random.SeedSequence(settings.plant_seed).spawn(len(robot.segments))
        act, out, target = {}, {}, {}
        for s in segments:
            seg = robot.segments[s]
            act[s] = PT1Actuators(np.zeros(seg.n), plant.time_constant_s, ts, plant.noise_amplitude_m,
                                  np.random.default_rng(seeds[s]))
            target[s] = np.zeros(seg.n)
            out[s] = svc.publisher(keys.segment_key(robot.name, s, "measured"), "measured")
        cmd_in = svc.subscribe_segments("command", segments, poll=True)
        svc.declare_alive()
        svc.make_realtime()
        schedule = PeriodicSchedule(ts, svc.stop)
        for _, stamp in schedule:
            svc.poll()
            for s in segments:
                layout = robot.segments[s].layout
                m = act[s].measure()
                out[s].put(stamp, position=layout.clarke_from_joints(m), joints=m)
                c = cmd_in[s].latest
                if c is not None:
                    target[s] = layout.joints_from_clarke(np.array(c["position"]))
                act[s].step(target[s])
            svc.stats.detail.update(cycles=schedule.cycles, late_cycles=schedule.late)
    return 0
