"""Encoder/decoder service: robots of another joint design plug in over Zenoh (eqs. (5), (6), (14)).

Encoder: joint values of an external design (``encoder_n`` joints at ``encoder_psi_rad``,
default eq. (1), distance ``encoder_distance_m``), published as ``joints`` messages on
``clarke/<robot>/<segment>/external/<source>/joints``, are encoded into Clarke coordinates with
that design's encoder and fed to the framework:

- ``encoder_target = "goal"``: as a goal (the trajectory service plans the motion);
- ``encoder_target = "desired"``: as the desired stream (position, and velocity and
  acceleration when the message carries them, else zero); run no trajectory service for those
  segments then, since both would publish ``desired``.

Decoder: the framework's measured Clarke coordinates of each served segment are decoded into
the external design's joints (the encoder-decoder of eq. (14)) and published as ``joints``
messages on ``clarke/<robot>/<segment>/external/<source>/state``.

Clarke coordinates are shared as they are (eq. (14) with equal latent coordinates); the
reference distance of the external design should therefore match the robot's for the same
bending, or be chosen on purpose.
"""

from __future__ import annotations

import numpy as np

from common import keys
from common.config import Settings
from common.errors import ConfigError, ValidationError
from common.layout import JointLayout, symmetric_angles
from common.robot import RobotConfig

from .runtime import Service


def external_layout(settings: Settings) -> JointLayout:
    """The external robot's joint layout from the encoder settings (ConfigError when it cannot carry Clarke coordinates)."""
    try:
        psi = settings.encoder_psi_rad or symmetric_angles(settings.encoder_n)
        layout = JointLayout(psi, settings.encoder_distance_m, where="external design: ")
    except ValidationError as exc:
        raise ConfigError(str(exc)) from None
    if layout.n != settings.encoder_n:
        raise ConfigError(f"external design: encoder_psi_rad has {layout.n} angles but encoder_n = {settings.encoder_n}")
    return layout


def main(robot: RobotConfig, settings: Settings) -> int:
    """Run the encoder: an external design's joints in, Clarke goals or desired states out."""
    segments = settings.segment_indices(len(robot.segments))
    ext = external_layout(settings)
    source = settings.encoder_source
    with Service("encoder", robot, settings, segments) as svc:
        if settings.encoder_target == "goal":
            out = {s: svc.publisher(keys.segment_key(robot.name, s, "goal"), "goal") for s in segments}

            def on_joints(msg, now, s):
                """One external joint message as a goal: its Clarke coordinates in the external layout."""
                out[s].put(position=ext.clarke_from_joints(np.array(msg["joints"])))
        else:
            out = {s: svc.publisher(keys.segment_key(robot.name, s, "desired"), "desired") for s in segments}

            def on_joints(msg, now, s):
                """One external joint message (with its rates) as a desired state in Clarke coordinates."""
                zero = np.zeros(ext.n)
                out[s].put(msg["stamp"], position=ext.clarke_from_joints(np.array(msg["joints"])),
                           velocity=ext.clarke_from_joints(np.array(msg.get("velocity", zero))),
                           acceleration=ext.clarke_from_joints(np.array(msg.get("acceleration", zero))))
        state = {s: svc.publisher(keys.external_state_key(robot.name, s, source), "joints") for s in segments}
        for s in segments:
            svc.subscribe(keys.external_joints_key(robot.name, s, source), "joints", s,
                          on_message=lambda msg, now, s=s: on_joints(msg, now, s), joints=ext.n)

        def on_measured(s, msg, now):
            """Publish the external design's joint state of the measured Clarke coordinates."""
            state[s].put(msg["stamp"], joints=ext.joints_from_clarke(np.array(msg["position"])))
        svc.subscribe_segments("measured", segments, on_message=on_measured, joints=lambda s: robot.segments[s].n)
        svc.declare_alive()
        svc.log.info("encoder: external design n=%d (%s) on source %r -> %s", ext.n, ext, source,
                     settings.encoder_target)
        while not svc.stop.wait(0.5):
            pass
    return 0
