"""Finding and checking components by name (issue 21): controllers, trajectory generators, planners.

A component is named in the robot file or by a flag as ``"module:Class"`` (any importable
module) or as an installed name, an entry point of its kind's group:

==============  ========================  ============================  ==============
kind            entry-point group         built-ins                     methods
==============  ========================  ============================  ==============
controller      ``clarke.controllers``    ``p`` (default), ``pd``       reset, step
trajectory      ``clarke.trajectories``   ``paper``, ``exact``          plan
planner         ``clarke.planners``       ``goto``, ``sampler``         plan
==============  ========================  ============================  ==============

The built-ins are registered as entry points by the project's pyproject.toml and resolve from
:data:`BUILTINS` too when the project runs from a plain checkout. Everything here is checked
before a host starts: the name resolves, the class has its kind's methods, the parameters are
known and fit the constructor's annotations. Every failure is one :class:`ConfigError` line
naming the component (and the segment, through ``where``).
"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
import inspect
import math
import types
import typing
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError


@dataclass(frozen=True)
class ComponentKind:
    """One kind of component: how it is named in messages, its entry-point group, built-ins, methods."""

    key: str                   # "controller", "trajectory", "planner"
    label: str                 # in messages: "controller", "trajectory generator", "planner"
    group: str
    builtins: dict[str, str]   # installed name -> "module:Class"
    methods: tuple[str, ...]


KINDS = {
    "controller": ComponentKind("controller", "controller", "clarke.controllers",
                                {"p": "common.components:PController", "pd": "common.components:PDController"},
                                ("reset", "step")),
    "trajectory": ComponentKind("trajectory", "trajectory generator", "clarke.trajectories",
                                {"paper": "common.trajectory_components:PaperTrajectory",
                                 "exact": "common.trajectory_components:ExactTrajectory"},
                                ("plan",)),
    "planner": ComponentKind("planner", "planner", "clarke.planners",
                             {"goto": "common.planner_components:GotoPlanner",
                              "sampler": "common.planner_components:SamplerPlanner"},
                             ("plan",)),
}
#: Every kind's built-ins: ``{kind: {name: "module:Class"}}``.
BUILTINS = {key: kind.builtins for key, kind in KINDS.items()}


@functools.lru_cache(maxsize=None)
def _installed(group: str) -> dict[str, str]:
    """Entry points of ``group``: name -> ``module:attr`` (empty when the project is not installed)."""
    try:
        return {ep.name: ep.value for ep in importlib.metadata.entry_points(group=group)}
    except Exception:  # noqa: BLE001 -- a broken distribution's metadata: only the built-ins then
        return {}


def installed(kind: str) -> dict[str, str]:
    """Every component of ``kind`` resolvable by name: installed name -> ``module:Class`` (built-ins included)."""
    k = KINDS[kind]
    return {**k.builtins, **_installed(k.group)}


def load_class(kind: str, name: str) -> type:
    """The class named ``name`` for ``kind``: ``"module:Class"`` or an installed name.

    Raises ConfigError naming it: unknown name, a module that does not import, no such class,
    or a class without the kind's methods.
    """
    k = KINDS[kind]
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(f"{k.label} component must be a name or 'module:Class', got {name!r}")
    ref = name if ":" in name else installed(kind).get(name)
    if ref is None:
        raise ConfigError(f"{k.label} {name!r} is not installed (installed: {', '.join(sorted(installed(kind)))}); "
                          f"give 'module:Class' for a class of your own")
    module_name, _, attr = ref.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001 -- whatever a lab's module raises on import is its error
        raise ConfigError(f"{k.label} {name!r}: module {module_name!r} does not import: "
                          f"{type(exc).__name__}: {one_line(exc)}") from None
    cls = module
    for part in attr.split("."):
        cls = getattr(cls, part, None)
        if cls is None:
            raise ConfigError(f"{k.label} {name!r}: module {module_name!r} has no {attr!r}")
    missing = [m for m in k.methods if not callable(getattr(cls, m, None))]
    if not callable(cls) or missing:
        raise ConfigError(f"{k.label} {name!r}: {attr} is not a {k.label} class: it lacks "
                          f"{' and '.join(f'{m}()' for m in missing) or 'a constructor'}")
    return cls


def parameters(cls) -> dict[str, inspect.Parameter]:
    """The parameters of a component class after ``context`` (name -> :class:`inspect.Parameter`)."""
    try:
        sig = inspect.signature(cls)
    except (TypeError, ValueError):
        return {}
    params = list(sig.parameters.values())
    return {p.name: p for p in params[1:]}


def parameter_defaults(cls) -> dict[str, Any]:
    """The named parameters of ``cls`` with their defaults (None for a required one): ``clarke components``."""
    return {p.name: (None if p.default is inspect.Parameter.empty else p.default) for p in parameters(cls).values()
            if p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)}


def _hints(cls) -> dict[str, Any]:
    try:
        return typing.get_type_hints(cls.__init__)
    except Exception:  # noqa: BLE001 -- unresolvable annotations: the constructor checks itself
        return {}


def _accepts(hint, value) -> bool:
    """Whether a TOML value fits an annotation (float, int, bool, str, list, tuple, their unions); others pass."""
    if hint is Any or hint is inspect.Parameter.empty:
        return True
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_accepts(h, value) for h in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if origin in (list, tuple) or hint in (list, tuple):
        return isinstance(value, (list, tuple))
    if hint is bool:
        return isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint in (int, str):
        return isinstance(value, hint) and not isinstance(value, bool)
    return True


def _type_name(hint) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def check_parameters(cls, name: str, params: dict, where: str = "", kind: str = "controller") -> None:
    """Unknown parameters and values of the wrong type for ``cls``'s annotations raise ConfigError naming them."""
    label = KINDS[kind].label
    known = parameters(cls)
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in known.values())
    named = {k: p for k, p in known.items()
             if p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)}
    unknown = sorted(set(params) - set(named))
    if unknown and not takes_any:
        raise ConfigError(f"{where}{label} {name!r}: unknown parameter(s) {', '.join(unknown)}; "
                          f"known: {', '.join(named) or 'none'}")
    hints = _hints(cls)
    for key, value in params.items():
        if key in hints and not _accepts(hints[key], value):
            raise ConfigError(f"{where}{label} {name!r}: {key} must be {_type_name(hints[key])}, "
                              f"got {value!r:.80} ({type(value).__name__})")


def construct(kind: str, cls, name: str, context, params: dict, where: str = ""):
    """``cls(context, **params)`` after :func:`check_parameters`; a constructor's refusal is a ConfigError."""
    check_parameters(cls, name, params, where, kind)
    try:
        return cls(context, **params)
    except Exception as exc:  # noqa: BLE001 -- a constructor's refusal is a configuration error
        raise ConfigError(f"{where}{KINDS[kind].label} {name!r}: {type(exc).__name__}: {one_line(exc)}") from None


@dataclass(frozen=True)
class ComponentSpec:
    """A component as named for one segment (or the robot): its name (as written) and its parameters."""

    name: str
    params: dict


def specs(wide_table: dict | None, own_tables: list, override: str | None, default: str) -> list[ComponentSpec]:
    """The component of each segment: name and parameters, before loading.

    Precedence per segment: ``override`` (a flag; the segments' own tables then do not apply) >
    the segment's own table (``own_tables[s]``, or None) > the robot-wide table > ``default``.
    A segment naming the robot-wide component gets the robot-wide parameters under its own.
    """
    wide = dict(wide_table or {})
    wide_name = wide.pop("component", None)
    if override:
        wide_name, wide = (override, wide) if override == wide_name else (override, {})
    name_default = wide_name or default
    out = []
    for table in own_tables:
        own = dict(table or {}) if not override else {}
        name = own.pop("component", name_default)
        out.append(ComponentSpec(name, {**(wide if name == name_default else {}), **own}))
    return out


def number_pair(value) -> tuple[tuple[float, float] | None, str]:
    """A component's ``(re, im)``, checked: ``((re, im), "")`` as floats, or ``(None, kind)`` with
    ``kind`` ``"shape"`` (not two numbers; booleans and strings are none) or ``"non_finite"``
    (NaN or Inf). The hosts turn ``kind`` into a :class:`~common.errors.ComponentError`."""
    try:
        re, im = value
        if isinstance(re, (bool, str, bytes)) or isinstance(im, (bool, str, bytes)):
            return None, "shape"
        re, im = float(re), float(im)
    except (TypeError, ValueError):
        return None, "shape"
    if not (math.isfinite(re) and math.isfinite(im)):
        return None, "non_finite"
    return (re, im), ""


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (its type's name when it has none)."""
    return " ".join(str(exc).split()) or type(exc).__name__
