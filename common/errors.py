"""The project's exception tree.

::

    ClarkeError                      root of every error raised on purpose by this project
     +-- ValidationError (ValueError) a parameter or input value is wrong (shape, NaN, range)
     |    +-- LayoutError             a joint layout cannot represent two Clarke coordinates
     +-- SchemaError (ValueError)     a wire message is malformed; ``reason`` is a short tag
     +-- ConfigError (ValueError)     a configuration file or setting is wrong
     +-- ComponentError               a component's step failed; ``kind`` says how (common.components)
     +-- BusError                     the CAN bus refused a frame or failed (robot_bridge.bus)

Messages name the offending parameter and value, and the segment where one is known,
e.g. ``segment 2: v_max must be > 0, got -0.01``.
"""

from __future__ import annotations


class ClarkeError(Exception):
    """Root of the project's exceptions."""


class ValidationError(ClarkeError, ValueError):
    """A parameter or input value is invalid."""


class LayoutError(ValidationError):
    """A joint layout has rank < 2 and cannot carry Clarke coordinates."""


class SchemaError(ClarkeError, ValueError):
    """A wire message is malformed.

    Parameters
    ----------
    reason : str
        Short machine-readable tag used as the key of rejection counters
        (``"decode"``, ``"type"``, ``"shape"``, ``"non_finite"``, ``"version"``, ...).
    detail : str
        Human-readable explanation naming the field and the value.
    """

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class ConfigError(ClarkeError, ValueError):
    """A configuration file or value is invalid."""


class ComponentError(ClarkeError):
    """A component's step failed (:func:`common.components.step_command`).

    Parameters
    ----------
    kind : str
        Short tag, the key of the host's counters: ``"raised"``, ``"shape"``, ``"non_finite"``,
        ``"too_slow"``.
    detail : str
        Human-readable explanation naming the segment and the component.
    """

    def __init__(self, kind: str, detail: str):
        super().__init__(detail)
        self.kind = kind
        self.detail = detail
