"""Input checks shared by the math modules; each error names the parameter and the value."""

from __future__ import annotations

import numpy as np

from .errors import ValidationError


def _show(value) -> str:
    arr = np.asarray(value)
    if arr.size <= 6:
        return repr(value if np.ndim(value) == 0 else arr.tolist())
    return f"array of shape {arr.shape}"


def real_array(name: str, value, where: str = "") -> np.ndarray:
    """Return ``value`` as a float64 array, refusing what numpy would take silently or with its own words.

    Refused, naming the parameter: strings and other non-numbers, ragged nested lists, booleans,
    and complex values (a cast to float would drop the imaginary part). A float64 array passes
    without a copy, so the check costs nothing on the hot paths.
    """
    if isinstance(value, np.ndarray) and value.dtype == np.float64:
        return value
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:   # ragged: "inhomogeneous shape"
        raise ValidationError(f"{where}{name} must be a regular array of numbers (not ragged), "
                              f"got {value!r:.80}") from exc
    kind = arr.dtype.kind
    if kind == "c":
        raise ValidationError(f"{where}{name} must be real, got complex values {_show(value)}")
    if kind == "b":
        raise ValidationError(f"{where}{name} must be numbers, got booleans {_show(value)}")
    if kind not in "iuf":
        raise ValidationError(f"{where}{name} must be numeric, got {value!r:.80}")
    return arr.astype(np.float64, copy=False)


def finite_array(name: str, value, *, last_dim: int | None = None, min_last: int | None = None,
                 where: str = "") -> np.ndarray:
    """Return ``value`` as a float64 array after checking type (:func:`real_array`), shape and finiteness.

    ``last_dim`` requires the trailing axis to have exactly that length; ``min_last``
    a minimum length. ``where`` prefixes the message (e.g. ``"segment 2: "``).
    """
    arr = real_array(name, value, where)
    if last_dim is not None and (arr.ndim == 0 or arr.shape[-1] != last_dim):
        raise ValidationError(f"{where}{name} must have shape (..., {last_dim}), got {arr.shape}")
    if min_last is not None and (arr.ndim == 0 or arr.shape[-1] < min_last):
        raise ValidationError(
            f"{where}{name} must have at least {min_last} entries on its last axis, got shape {arr.shape}")
    check_finite(name, arr, where=where)
    return arr


def check_finite(name: str, arr: np.ndarray, where: str = "") -> None:
    """Raise if ``arr`` holds NaN or Inf, naming the first bad index and value."""
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        index = tuple(int(i) for i in bad)
        raise ValidationError(
            f"{where}{name} must be finite, got {arr[index] if arr.ndim else arr.item()} at index {index}")


def positive(name: str, value, where: str = "") -> float:
    """Return ``value`` as float after checking it is finite and > 0."""
    v = _scalar(name, value, where)
    if not v > 0.0:
        raise ValidationError(f"{where}{name} must be > 0, got {_show(value)}")
    return v


def non_negative(name: str, value, where: str = "") -> float:
    """Return ``value`` as float after checking it is finite and >= 0."""
    v = _scalar(name, value, where)
    if not v >= 0.0:
        raise ValidationError(f"{where}{name} must be >= 0, got {_show(value)}")
    return v


def _scalar(name: str, value, where: str) -> float:
    if isinstance(value, bool):
        raise ValidationError(f"{where}{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"{where}{name} must be a number, got {value!r:.80}") from exc
    if not np.isfinite(v):
        raise ValidationError(f"{where}{name} must be finite, got {value!r}")
    return v


def joint_count(n, where: str = "") -> int:
    """Return ``n`` as int after checking it is an integer >= 3."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise ValidationError(f"{where}n must be an integer number of joints, got {n!r}")
    if n < 3:
        raise ValidationError(f"{where}n must be >= 3 joints, got {n}")
    return int(n)
