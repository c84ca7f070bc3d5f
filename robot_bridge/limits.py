"""The bridge's last line of defence: joint displacement and rate limits, applied in Clarke space.

Rule, per segment and command (documented in docs/bridge.md):

1. A malformed or non-finite command never gets here (the schema rejects it, counted).
2. **Displacement.** The workspace is :math:`|\\bar\\rho| \\le d\\,\\phi_\\max` (eq. (12)), which
   bounds every joint by :math:`|\\rho_i| \\le d_i\\phi_\\max`. A command outside is projected
   radially onto the boundary, :math:`\\bar\\rho \\leftarrow \\bar\\rho\\, d\\phi_\\max/|\\bar\\rho|`:
   the bending plane is kept and the joints stay consistent (eq. (2)); counted ``displacement``.
3. **Rate, over time.** A joint target put on the bus may differ from the last one put on the
   bus by at most :math:`r\\,(t - t_\\mathrm{last})`, both times taken on the bridge's monotonic
   clock when the frames are sent, with :math:`r = c_r v_\\max` (``rate_limit_factor``
   :math:`c_r`, default 100; why: docs/bridge.md). The bridge's send gate spaces the frame sets of a segment
   (``Bridge._due_s``), so the allowance per set is at least :math:`r` times that spacing.
   By the triangle inequality the rule then holds over every window, however commands arrive:
   no joint target on the bus moves faster than :math:`r`. A larger step is shortened along its
   own direction until the busiest joint is at the limit; counted ``rate``. The guard is
   against jumps (a faulty or restarted controller, a stale command after a pause, a stream of
   commands much faster than the sample time), not a trajectory limit: the P term of the
   controller passes sensor noise into the commands (k_p x 0.1 mm per sample), so in the
   paper's demo commanded joint targets legitimately change at up to about 0.23 m/s while the
   desired path stays within v_max = 0.01 m/s.

Clamping is done in Clarke coordinates and decoded once, by the segment's
:class:`robot_bridge.transmission.Transmission`, so the frames always carry joint values that
obey the segment's layout (and eq. (3) for symmetric layouts).
"""

from __future__ import annotations

import math

import numpy as np

from common.errors import ValidationError
from common.layout import float_decoder
from common.robot import RobotConfig, SegmentDesign

from .transmission import Transmission

DEFAULT_RATE_LIMIT_FACTOR = 100.0


class SegmentLimiter:
    """Limits for one segment; keeps the last target sent to the bus."""

    def __init__(self, segment: SegmentDesign, robot: RobotConfig, rate_limit_factor: float = DEFAULT_RATE_LIMIT_FACTOR,
                 transmission: Transmission | None = None):
        fw = robot.framework
        self.transmission = transmission or Transmission.for_segment(segment)
        self.layout = self.transmission.layout
        self.max_modulus_m = segment.reference_distance_m * fw.phi_max_rad
        self.joint_limit_m = np.asarray(segment.distance_m) * fw.phi_max_rad
        self.rate_limit_m_s = rate_limit_factor * fw.v_max_m_s
        # eq. (6) in plain floats: numpy's per-call cost on 2-vectors was most of a call here (issue 12)
        self._joints = float_decoder(self.layout)
        self.last_clarke: np.ndarray | None = None
        self.last_time_s: float | None = None

    def reset(self, clarke_m: np.ndarray | None, time_s: float | None) -> None:
        """Start from a known target (e.g. the measured position), or forget the last one."""
        self.last_clarke = None if clarke_m is None else np.asarray(clarke_m, dtype=float).copy()
        self.last_time_s = time_s

    def apply(self, clarke_m, time_s: float) -> tuple[np.ndarray, np.ndarray, set[str]]:
        """Limit one command; returns (Clarke target, joint targets, {"displacement", "rate"} hits)."""
        re, im = float(clarke_m[0]), float(clarke_m[1])
        if not (math.isfinite(re) and math.isfinite(im)):
            raise ValidationError(f"clarke_m must be finite, got [{re}, {im}]")
        hits: set[str] = set()
        modulus = math.hypot(re, im)
        if modulus > self.max_modulus_m:
            scale = self.max_modulus_m / modulus
            re, im = re * scale, im * scale
            hits.add("displacement")
        last = self.last_clarke
        if last is not None and self.last_time_s is not None:
            dt = max(time_s - self.last_time_s, 0.0)
            last_re, last_im = float(last[0]), float(last[1])
            d_re, d_im = re - last_re, im - last_im
            joint_step = max(abs(x) for x in self._joints((d_re, d_im)))
            allowed = self.rate_limit_m_s * dt
            if joint_step > allowed:
                scale = allowed / joint_step
                re, im = last_re + d_re * scale, last_im + d_im * scale
                hits.add("rate")
        self.last_clarke, self.last_time_s = np.array((re, im)), time_s
        return self.last_clarke, np.array(self._joints((re, im))), hits
