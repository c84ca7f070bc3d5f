"""The client's goals: keyword arguments checked and converted to Clarke coordinates.

:meth:`clarke.Robot.goto` takes one mapping per form of goal, ``{segment: values}``:

=========  =========================  ==========================================
form       values                     meaning
=========  =========================  ==========================================
``clarke`` ``(re, im)`` [m]           Clarke coordinates ``(rho_Re, rho_Im)``
``bend``   ``(phi, theta)`` [rad]     arc parameters: bending angle and bending-plane angle (eq. (12))
``arc``    ``(kappa, theta)``         curvature [1/m] and bending-plane angle [rad] (eq. (9))
``joints`` ``(j1, ..., jn)`` [m]      the segment's n joint displacements, summing to zero (eq. (5))
=========  =========================  ==========================================

The shape of each argument is checked here, with messages in the client's terms; the
conversion itself is the one ``clarke goto`` uses (:func:`services.goto.goals_from_args`).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping

from common.errors import ClarkeError
from common.robot import RobotConfig
from services.goto import GoalNames, goals_from_args

#: What messages call the forms of a goal when they come from Python.
CLIENT_NAMES = GoalNames(clarke="clarke", arc="arc", bend="bend", joints="joints", project="project=True",
                         goals="clarke=, bend=, arc= or joints= (each a mapping segment -> values)")

#: The names of each form's values, in order (joints: as many as the segment has).
VALUE_NAMES = {"clarke": ("re [m]", "im [m]"), "bend": ("phi [rad]", "theta [rad]"),
               "arc": ("kappa [1/m]", "theta [rad]")}


def check_segment(robot: RobotConfig, segment, what: str) -> int:
    """``segment`` as an index of ``robot`` (an int, not a bool); a ClarkeError naming ``what`` otherwise."""
    if isinstance(segment, bool) or not isinstance(segment, numbers.Integral):
        raise ClarkeError(f"{what}: segment must be an integer index, got {segment!r}")
    s = int(segment)
    if not 0 <= s < len(robot.segments):
        raise ClarkeError(f"{what}: segment {s} does not exist: robot {robot.name!r} has segments "
                          f"0..{len(robot.segments) - 1}")
    return s


def _values(form: str, s: int, values, count: int, names: tuple[str, ...] | None) -> list[float]:
    """The ``count`` finite numbers of one goal; a ClarkeError naming the form, segment and value otherwise."""
    where = f"{form} goal of segment {s}"
    if isinstance(values, (str, bytes)) or not hasattr(values, "__len__"):
        raise ClarkeError(f"{where} must be a sequence of {count} numbers, got {values!r:.80}")
    if len(values) != count:
        if names is None:
            raise ClarkeError(f"{where} has {len(values)} values, but segment {s} has {count} joints")
        raise ClarkeError(f"{where} needs {count} values ({', '.join(names)}), got {len(values)}")
    out = []
    for i, v in enumerate(values):
        label = names[i].split(" ")[0] if names else f"joint {i + 1}"
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            raise ClarkeError(f"{where}: {label} must be a number, got {v!r:.80}")
        if not math.isfinite(float(v)):
            raise ClarkeError(f"{where}: {label} is {float(v)}, must be finite")
        out.append(float(v))
    return out


def client_goals(robot: RobotConfig, clarke=None, bend=None, arc=None, joints=None, project: bool = False,
                 say=None) -> dict[int, list[float]]:
    """Every goal of :meth:`clarke.Robot.goto` in Clarke coordinates [m], by segment.

    Each argument is None or a mapping ``{segment: values}`` (see the module's table). Raises
    ClarkeError naming the form, the segment and what is wrong: not a mapping, a segment that
    is no index of the robot, the wrong number of values, a value that is not a finite
    number, two goals for one segment, joint values that do not sum to zero (unless
    ``project``; then ``say`` gets a line naming what the goal became), or no goal at all.
    """
    items: dict[str, list] = {"clarke": [], "bend": [], "arc": [], "joints": []}
    for form, given in (("clarke", clarke), ("bend", bend), ("arc", arc), ("joints", joints)):
        if given is None:
            continue
        if not isinstance(given, Mapping):
            raise ClarkeError(f"{form} must be a mapping segment -> values, e.g. {{0: (...)}}, "
                              f"got {type(given).__name__}")
        for segment, values in given.items():
            s = check_segment(robot, segment, f"{form} goal")
            count = robot.segments[s].n if form == "joints" else 2
            items[form].append((s, *_values(form, s, values, count, VALUE_NAMES.get(form))))
    return goals_from_args(robot, items["clarke"], items["arc"], items["bend"], items["joints"], project=project,
                           say=say, names=CLIENT_NAMES)
