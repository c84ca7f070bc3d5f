"""The transmission of one segment: Clarke coordinates <-> joint displacements (pure, no state).

In ros2_control terms this is the *transmission* between the controller's space (Clarke
coordinates :math:`\\bar\\rho`) and the actuators' space (the joint displacements
:math:`\\rho_i` of the segment's :class:`common.layout.JointLayout`):

- :meth:`Transmission.joints` is the decoder, eq. (6) (eq. (2) for symmetric layouts);
- :meth:`Transmission.clarke` is the encoder, eq. (5).

The limiter (:mod:`robot_bridge.limits`) works in Clarke space and asks a Transmission for the
joint values it needs; the bridge decodes command targets and encodes feedback with it.
"""

from __future__ import annotations

import numpy as np

from common.layout import JointLayout
from common.robot import SegmentDesign


class Transmission:
    """Clarke <-> joints for one segment's layout."""

    def __init__(self, layout: JointLayout):
        self.layout = layout

    @classmethod
    def for_segment(cls, segment: SegmentDesign) -> "Transmission":
        """The transmission of one segment of a robot configuration."""
        return cls(segment.layout)

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.layout.n

    def joints(self, clarke_m) -> np.ndarray:
        """Decoder, eq. (6): joint displacements [m] from Clarke coordinates [m]."""
        return self.layout.joints_from_clarke(clarke_m)

    def clarke(self, joints_m) -> np.ndarray:
        """Encoder, eq. (5): Clarke coordinates [m] from joint displacements [m]."""
        return self.layout.clarke_from_joints(joints_m)
