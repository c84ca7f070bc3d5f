"""Stand-in robot: PT1 actuators that follow ``command`` and publish ``measured``, per segment.

Until the robot bridge drives a (simulated) actuator bus, this service closes the loop over
Zenoh: every sample it decodes the latest command of each segment into joint targets (eq. (6)),
steps the exactly discretized PT1 actuators (:mod:`common.actuator`), and publishes the noisy
joint values and their Clarke coordinates (eq. (5)). It starts straight (all joints at 0) and
holds the last joint targets when commands stop. Only the newest command of a segment is acted
on in a sample; older ones are counted as superseded.

Per sample and segment it works in plain floats (:class:`common.actuator.PT1Joints`,
:func:`common.layout.float_encoder`, :func:`common.layout.float_decoder`): the same values as the
numpy bank, at a fraction of the per-call cost, which is what 1 kHz with several segments needs
(issue 12).
"""

from __future__ import annotations

import numpy as np

from common import keys
from common.actuator import PT1Joints
from common.config import Settings
from common.layout import float_decoder, float_encoder
from common.robot import RobotConfig
from services.runtime import Service
from services.schedule import PeriodicSchedule


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the simulated PT1 plant in place of the bridge: commands in, measurements out."""
    segments = settings.segment_indices(len(robot.segments))
    ts = settings.sample_time_for(robot)
    plant = robot.plant
    with Service("sim-plant", robot, settings, segments) as svc:
        seeds = np.random.SeedSequence(settings.plant_seed).spawn(len(robot.segments))
        act, out, target, encode, decode = {}, {}, {}, {}, {}
        for s in segments:
            seg = robot.segments[s]
            act[s] = PT1Joints(seg.n, plant.time_constant_s, ts, plant.noise_amplitude_m,
                               np.random.default_rng(seeds[s]))
            target[s] = [0.0] * seg.n
            encode[s], decode[s] = float_encoder(seg.layout), float_decoder(seg.layout)
            out[s] = svc.publisher(keys.segment_key(robot.name, s, "measured"), "measured")
        cmd_in = svc.subscribe_segments("command", segments, poll=True, latest_only=True)
        svc.declare_alive()
        svc.make_realtime()
        schedule = PeriodicSchedule(ts, svc.stop)
        for _, stamp in schedule:
            svc.poll()
            for s in segments:
                m = act[s].measure()
                out[s].put(stamp, position=encode[s](m), joints=m)
                c = cmd_in[s].latest
                if c is not None:
                    target[s] = decode[s](c["position"])
                act[s].step(target[s])
            svc.stats.detail.update(cycles=schedule.cycles, late_cycles=schedule.late)
    return 0
