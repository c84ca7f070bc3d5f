"""Servo drives of a robot for the CANopen bus protocol: node ids and the counts <-> metres map.

A robot file may give each segment a ``[segments.drives]`` table (docs/canopen.md)::

    [[segments]]
    n = 5
    length_m = 0.1
    [segments.drives]
    node_ids = [1, 2, 3, 4, 5]         # one per joint, 1..127; default: consecutive from 1
    counts_per_m = 1e6                 # encoder counts per metre of joint displacement, or per joint
    polarity = [1, 1, -1, 1, 1]        # +1 / -1 per joint (or one value)
    offset_counts = 0                  # position in counts at zero displacement, or per joint
    following_error_window_m = 0.02    # the drive's following error window (0x6065)

Every key is optional; unknown keys are errors. Without node ids, joint j of segment s is node
``1 + j + (joints of the segments below s)``. A joint displacement rho [m] (eq. (6)'s output)
maps to the drive's position ``offset + polarity * counts_per_m * rho``, rounded to a count;
a target outside the drive's int32 range is an error naming the node, never a wrapped value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ConfigError, ValidationError

#: CANopen node ids a drive may have (CiA 301: 1..127; 0 is the NMT broadcast).
NODE_ID_RANGE = (1, 127)
INT32_MIN, INT32_MAX = -(2 ** 31), 2 ** 31 - 1
UINT32_MAX = 2 ** 32 - 1
#: The bridge's own node id on the bus (its heartbeat, consumed by every drive).
BRIDGE_NODE_ID = 127
DEFAULT_COUNTS_PER_M = 1e6           # 1 µm per count, the resolution of the project's own frames
DEFAULT_FOLLOWING_ERROR_WINDOW_M = 0.02
DRIVE_KEYS = ("node_ids", "counts_per_m", "polarity", "offset_counts", "following_error_window_m")


@dataclass(frozen=True)
class SegmentDrives:
    """A segment's ``[segments.drives]`` table, validated; per-joint tuples (node ids may be unset)."""

    node_ids: tuple[int, ...] | None = None
    counts_per_m: tuple[float, ...] = ()
    polarity: tuple[int, ...] = ()
    offset_counts: tuple[int, ...] = ()
    following_error_window_m: float = DEFAULT_FOLLOWING_ERROR_WINDOW_M

    def to_dict(self) -> dict:
        """The table as in a robot file (``drives_from_dict`` rebuilds it)."""
        out = {"counts_per_m": list(self.counts_per_m), "polarity": list(self.polarity),
               "offset_counts": list(self.offset_counts),
               "following_error_window_m": self.following_error_window_m}
        if self.node_ids is not None:
            out["node_ids"] = list(self.node_ids)
        return out


def _per_joint(where: str, name: str, value, n: int, check) -> tuple:
    values = list(value) if isinstance(value, (list, tuple)) else [value] * n
    if len(values) != n:
        raise ConfigError(f"{where}drives.{name} must be one value or n = {n} values, got {value!r}")
    for v in values:
        check(v)
    return tuple(values)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def drives_from_dict(raw, n: int, where: str = "") -> SegmentDrives:
    """Validate a segment's ``drives`` table (``where`` prefixes errors, e.g. ``"segment 2: "``)."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}drives must be a table ([segments.drives]), got {raw!r:.80}")
    unknown = set(raw) - set(DRIVE_KEYS)
    if unknown:
        raise ConfigError(f"{where}unknown key(s) in drives: {sorted(unknown)}; known: {list(DRIVE_KEYS)}")

    def fail(name, v, what):
        raise ConfigError(f"{where}drives.{name} must be {what}, got {v!r}")

    def node_id(v):
        if not _is_int(v) or not NODE_ID_RANGE[0] <= v <= NODE_ID_RANGE[1]:
            fail("node_ids", v, "integers in 1..127")

    def counts(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            fail("counts_per_m", v, "finite numbers > 0")

    def polarity(v):
        if v not in (1, -1) or isinstance(v, bool):
            fail("polarity", v, "+1 or -1")

    def offset(v):
        if not _is_int(v) or not INT32_MIN <= v <= INT32_MAX:
            fail("offset_counts", v, "integers within int32")

    node_ids = None
    if "node_ids" in raw:
        if not isinstance(raw["node_ids"], (list, tuple)):
            fail("node_ids", raw["node_ids"], f"a list of n = {n} node ids")
        node_ids = _per_joint(where, "node_ids", raw["node_ids"], n, node_id)
    window = raw.get("following_error_window_m", DEFAULT_FOLLOWING_ERROR_WINDOW_M)
    if isinstance(window, bool) or not isinstance(window, (int, float)) or not math.isfinite(window) or window <= 0:
        fail("following_error_window_m", window, "a finite number > 0")
    return SegmentDrives(
        node_ids=node_ids,
        counts_per_m=tuple(float(v) for v in _per_joint(where, "counts_per_m", raw.get("counts_per_m", DEFAULT_COUNTS_PER_M),
                                                        n, counts)),
        polarity=_per_joint(where, "polarity", raw.get("polarity", 1), n, polarity),
        offset_counts=_per_joint(where, "offset_counts", raw.get("offset_counts", 0), n, offset),
        following_error_window_m=float(window))


@dataclass(frozen=True)
class JointDrive:
    """One joint's drive: where it is on the bus and how its counts map to metres."""

    segment: int
    joint: int
    node_id: int
    counts_per_m: float
    polarity: int
    offset_counts: int
    following_error_window_m: float

    @property
    def name(self) -> str:
        """``S<segment>J<joint>``, as in statuses and logs."""
        return f"S{self.segment}J{self.joint}"

    def counts(self, joint_m: float) -> int:
        """The drive position of a joint displacement: ``offset + polarity * counts_per_m * rho``.

        Raises ValidationError naming the node when the position leaves the int32 range.
        """
        value = self.offset_counts + self.polarity * self.counts_per_m * joint_m
        if not math.isfinite(value) or not INT32_MIN <= value <= INT32_MAX:
            raise ValidationError(f"drive {self.name} (node {self.node_id}): {joint_m!r} m is {value:.6g} counts, "
                                  f"outside the int32 range of 0x607A; check counts_per_m and offset_counts")
        return int(round(value))

    def metres(self, counts: int) -> float:
        """The joint displacement [m] of a drive position in counts (inverse of :meth:`counts`)."""
        return (counts - self.offset_counts) / (self.polarity * self.counts_per_m)

    @property
    def following_error_window_counts(self) -> int:
        """The following error window in counts (0x6065, u32), at least one count."""
        return min(UINT32_MAX, max(1, int(round(self.following_error_window_m * self.counts_per_m))))


def robot_drives(robot) -> list[JointDrive]:
    """Every joint's drive, base segment first, joint order within a segment.

    Node ids come from each segment's table or, where it has none, consecutively from 1 by
    joint position on the robot. Duplicate node ids are a ConfigError naming both joints.
    """
    out: list[JointDrive] = []
    first = 0
    for seg in robot.segments:
        table = seg.drives if seg.drives is not None else drives_from_dict({}, seg.n)
        ids = table.node_ids or tuple(range(1 + first, 1 + first + seg.n))
        for j in range(seg.n):
            if ids[j] > NODE_ID_RANGE[1]:
                raise ConfigError(f"segment {seg.index}: joint {j} would be node {ids[j]}, beyond 127; "
                                  f"give node_ids in [segments.drives]")
            out.append(JointDrive(seg.index, j, ids[j], table.counts_per_m[j], table.polarity[j],
                                  table.offset_counts[j], table.following_error_window_m))
        first += seg.n
    seen: dict[int, JointDrive] = {}
    for d in out:
        if d.node_id in seen:
            raise ConfigError(f"node id {d.node_id} is given to both {seen[d.node_id].name} and {d.name}")
        seen[d.node_id] = d
    return out


def check_drives_fit(robot) -> list[JointDrive]:
    """The robot's drives, checked to represent its whole workspace: every joint's largest
    displacement ``d_j * phi_max`` (eq. (9)) in both directions within the int32 of 0x607A."""
    drives = robot_drives(robot)
    for d in drives:
        if d.node_id == BRIDGE_NODE_ID:
            raise ConfigError(f"drive {d.name}: node id {BRIDGE_NODE_ID} is the bridge's own (its heartbeat, "
                              f"docs/canopen.md); give the drive another id in [segments.drives] node_ids")
    phi_max = robot.framework.phi_max_rad
    for d in drives:
        reach = robot.segments[d.segment].distance_m[d.joint] * phi_max
        try:
            d.counts(reach), d.counts(-reach)
        except ValidationError as exc:
            raise ConfigError(f"{exc} (the joint reaches +-{reach:.4g} m at phi_max)") from None
    return drives
