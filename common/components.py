"""Exchangeable controllers (issue 21): the interface a lab implements, its context, the built-ins, the loader.

The paper's framework is defined on the 2-dof manifold of Clarke coordinates, so a controller
of one segment is any map from the desired state and the measured position on the manifold to
a command on it (Fig. 5; the decoder eq. (6) turns that into joint displacements afterwards,
the encoder eq. (5) gives the measured Clarke coordinates). This module fixes the names
external code calls:

- a controller is a class constructed as ``Class(context, **params)``, with
  ``reset()`` (forget the past: the loop restarts) and
  ``step(desired, measured, t) -> (re, im)``, the command :math:`\\bar u` [m];
- ``desired`` is a :class:`Desired` with ``.position`` [m], ``.velocity`` [m/s] and
  ``.acceleration`` [m/s^2], each ``(re, im)``: the trajectory of eq. (18) at the step;
- ``measured`` is ``(re, im)`` [m]: the measured Clarke coordinates, or, with the controller
  service's ``controller_delay_compensation = "predict"``, their prediction to the step time;
- ``t`` [s] is the step time on the host's clock: offline from 0, live Unix time; only its
  differences are meaningful;
- ``context`` is a :class:`ControllerContext`: the segment and its joints, the sample time,
  the limits and the plant's time constant.

A component knows nothing of Zenoh, threads or clocks; the host (``clarke simulate``,
:mod:`common.simulation`, or the controller service) owns admission, freshness, timing and the
containment of a failing step (docs/components.md). :func:`step_command` is the one call both
hosts make.

Names resolve as ``"module:Class"`` (any importable module) or as an installed name, an entry
point of the group ``clarke.controllers`` (:data:`CONTROLLER_GROUP`); the built-ins (``p``, the
default, and ``pd``) are registered there by the project's pyproject.toml and also resolve from
:data:`BUILTIN_CONTROLLERS` when the project runs from a plain checkout.
"""

from __future__ import annotations

import importlib  # noqa: F401 -- the tests patch importlib.metadata through this module
from dataclasses import dataclass
from typing import Any, NamedTuple

from .component_loader import (KINDS, ComponentSpec, _installed, check_parameters, construct, installed,  # noqa: F401
                               load_class, number_pair, one_line, parameters, specs)
from .control import ClarkeController
from .errors import ComponentError, ConfigError
from .layout import JointLayout

CONTROLLER_GROUP = KINDS["controller"].group
#: The built-in controllers: installed name -> ``module:Class`` (the same as their entry points).
BUILTIN_CONTROLLERS = KINDS["controller"].builtins
DEFAULT_CONTROLLER = "p"


class Desired(NamedTuple):
    """The desired state of one segment at a step, each ``(re, im)``: position [m], velocity [m/s], acceleration [m/s^2]."""

    position: tuple[float, float]
    velocity: tuple[float, float]
    acceleration: tuple[float, float]


_new_tuple = tuple.__new__


def desired(position, velocity, acceleration) -> Desired:
    """:class:`Desired` of the three ``(re, im)``, without the named tuple's Python-level ``__new__`` (the hosts' hot path)."""
    return _new_tuple(Desired, (position, velocity, acceleration))


@dataclass(frozen=True, eq=False)
class ControllerContext:
    """What a controller of one segment may know, fixed at construction. Units in the names.

    Attributes
    ----------
    segment : int
        Segment index, base first.
    n : int
        Joints of the segment.
    layout : JointLayout
        Its joint angles and distances with decoder eq. (6) and encoder eq. (5).
    sample_time_s : float
        Control period :math:`T_s` [s].
    v_max_m_s, a_max_m_s2 : float
        Joint velocity [m/s] and acceleration [m/s^2] limits (Table I).
    phi_max_rad, theta_max_rad : float
        Largest bending angle and bending-plane angle [rad] (Table I).
    distance_m : float
        Reference distance :math:`d` of eq. (9) [m]: the workspace is
        :math:`\\lVert\\bar\\rho\\rVert \\le d\\,\\varphi_\\mathrm{max}`.
    plant_time_constant_s : float
        PT1 time constant :math:`T_1` of the actuators [s] (Sec. VI: 200 ms).
    robot : str
        The robot's name.
    """

    segment: int
    n: int
    layout: JointLayout
    sample_time_s: float
    v_max_m_s: float
    a_max_m_s2: float
    phi_max_rad: float
    theta_max_rad: float
    distance_m: float
    plant_time_constant_s: float
    robot: str = "demo"


def controller_context(robot, segment: int, sample_time_s: float | None = None) -> ControllerContext:
    """The :class:`ControllerContext` of ``segment`` of ``robot`` (a :class:`common.robot.RobotConfig`).

    ``sample_time_s`` [s]: the host's control period (default the robot file's).
    """
    fw, seg = robot.framework, robot.segments[segment]
    return ControllerContext(segment, seg.n, seg.layout, float(sample_time_s or fw.sample_time_s), fw.v_max_m_s,
                             fw.a_max_m_s2, fw.phi_max_rad, fw.theta_max_rad, seg.reference_distance_m,
                             robot.plant.time_constant_s, robot.name)


# ------------------------------------------------------------------------------------------ built-ins

class PController:
    """The paper's controller (Sec. V-VI): P with pre-compensation of the PT1 plant, one segment.

    .. math:: \\bar u_k = \\bar\\rho_d + c_1\\dot{\\bar\\rho}_d + c_2\\ddot{\\bar\\rho}_d + K_p(\\bar\\rho_d - \\bar\\rho_k)

    with the sampled plant inverse :math:`c_1 = T_s/(1-a)`, :math:`c_2 = T_s^2/(2(1-a))`,
    :math:`a = e^{-T_s/T_1}` (derived in :mod:`common.control`).

    Parameters
    ----------
    k_p : float or 2x2 list
        :math:`K_p` [-] (Table I: 10; default the robot file's ``framework.k_p``).
    precompensation : {"sampled", "continuous", "none"}
        Feed-forward law (:class:`common.control.ClarkeController`).
    """

    def __init__(self, context: ControllerContext, k_p: float | list = 10.0, precompensation: str = "sampled"):
        self._law = ClarkeController(k_p, context.plant_time_constant_s, context.sample_time_s,
                                     precompensation=precompensation)
        self._one = self._law.step_one

    def reset(self) -> None:
        """Forget the previous error."""
        self._law.reset()

    def step(self, desired: Desired, measured, t: float) -> tuple[float, float]:
        """The command ``(re, im)`` [m] (``t`` is not used)."""
        return self._one(*desired, measured)


class PDController(PController):
    """:class:`PController` plus :math:`K_d(e_k - e_{k-1})/T_s` (Sec. V, the PD controllers of [8]).

    Parameters
    ----------
    k_p : float or 2x2 list
        :math:`K_p` [-] (default the robot file's ``framework.k_p``).
    k_d_s : float or 2x2 list
        :math:`K_d` [s] (default the robot file's ``framework.k_d_s``); 0 is the P controller.
    precompensation : {"sampled", "continuous", "none"}
        Feed-forward law.
    """

    def __init__(self, context: ControllerContext, k_p: float | list = 10.0, k_d_s: float | list = 0.0,
                 precompensation: str = "sampled"):
        self._law = ClarkeController(k_p, context.plant_time_constant_s, context.sample_time_s, k_d=k_d_s,
                                     precompensation=precompensation)
        self._one = self._law.step_one


#: The robot file's ``framework`` keys that are the defaults of a built-in's parameters.
_LEGACY_DEFAULTS = {PController: ("k_p",), PDController: ("k_p", "k_d_s")}


# ------------------------------------------------------------------------------------------ the loader

def installed_controllers() -> dict[str, str]:
    """Every controller resolvable by name: installed name -> ``module:Class`` (built-ins included)."""
    return installed("controller")


def load_controller_class(name: str) -> type:
    """The controller class named ``name``: ``"module:Class"`` or an installed name (``"p"``, ``"pd"``, ...).

    Raises ConfigError naming it: unknown name, a module that does not import, no such class,
    or a class without callable ``reset`` and ``step`` (:func:`common.component_loader.load_class`).
    """
    return load_class("controller", name)


def controller_specs(robot, override: str | None = None) -> list[ComponentSpec]:
    """The controller of every segment of ``robot``: name and parameters, before loading.

    Precedence per segment: ``override`` (``--controller``; the segments' own tables then do not
    apply) > the segment's ``controller`` table > ``[framework.controller]`` > the default,
    ``pd`` when ``framework.k_d_s > 0`` and ``p`` otherwise (as before components). A segment
    naming the robot-wide component gets the robot-wide parameters under its own.
    """
    wide_name = (robot.controller or {}).get("component")
    if override:
        wide_name = override
    if wide_name in ("p", BUILTIN_CONTROLLERS["p"]) and robot.framework.k_d_s > 0:
        raise ConfigError(f"framework.k_d_s = {robot.framework.k_d_s!r} is a parameter of pd, but the controller "
                          f"is {wide_name!r}; name pd, or set k_d_s = 0")
    default = "pd" if robot.framework.k_d_s > 0 else DEFAULT_CONTROLLER
    return specs(robot.controller, [seg.controller for seg in robot.segments], override, default)


@dataclass(frozen=True, eq=False)
class HostedController:
    """A built controller of one segment: its name (as written), the object, its context."""

    name: str
    component: Any
    context: ControllerContext

    def __post_init__(self):
        object.__setattr__(self, "step", self.component.step)   # bound once: the hot path's lookup


def build_controllers(robot, segments=None, sample_time_s: float | None = None,
                      override: str | None = None) -> dict[int, HostedController]:
    """Load, check and construct the controller of each of ``segments`` (default all): ``{segment: hosted}``.

    Every check happens here, before a host starts: the name resolves, the class has ``reset``
    and ``step``, the parameters are known and of the annotated types, and the constructor
    accepts them (e.g. a gain that makes the sampled loop unstable). Raises ConfigError, one
    line naming the segment, the component and the parameter.
    """
    specs = controller_specs(robot, override)
    segments = range(len(robot.segments)) if segments is None else segments
    out = {}
    for s in segments:
        spec, where = specs[s], f"segment {s}: "
        cls = load_controller_class(spec.name)
        params = {key: getattr(robot.framework, key) for key in _LEGACY_DEFAULTS.get(cls, ())}
        params.update(spec.params)
        context = controller_context(robot, s, sample_time_s)
        out[s] = HostedController(spec.name, construct("controller", cls, spec.name, context, params, where), context)
    return out


# ------------------------------------------------------------------------------------------ one step

def step_command(hosted: HostedController, desired: Desired, measured, t: float) -> tuple[float, float]:
    """One step of ``hosted``'s component, its result checked: the command ``(re, im)`` [m] as floats.

    Raises :class:`~common.errors.ComponentError` with ``kind`` ``raised`` (the component raised),
    ``shape`` (not two numbers) or ``non_finite`` (NaN or Inf); the message names the segment and
    the component. Both hosts call this: the offline loop lets the error end the run, the
    controller service contains it (no command, the segment holds).
    """
    try:
        result = hosted.step(desired, measured, t)
    except Exception as exc:  # noqa: BLE001 -- whatever a component raises is contained by its host
        raise ComponentError("raised", _where(hosted) + f"raised {type(exc).__name__}: {_one_line(exc)}") from exc
    if type(result) is tuple and len(result) == 2:     # the common case, checked with the least work
        re, im = result
        if isinstance(re, float) and isinstance(im, float) and re - re == 0.0 and im - im == 0.0:   # finite
            return result
    pair, kind = number_pair(result)
    if kind == "shape":
        raise ComponentError("shape", _where(hosted) + f"returned {result!r:.80}, not (re, im)")
    if kind:
        re, im = (float(x) for x in result)
        raise ComponentError("non_finite", _where(hosted) + f"returned ({re!r}, {im!r})")
    return pair


def _where(hosted: HostedController) -> str:
    return f"segment {hosted.context.segment}: controller {hosted.name!r} "


_one_line = one_line
