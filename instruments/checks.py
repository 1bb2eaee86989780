"""Argument checks shared by drivers, simulators and the lab: a number, an integer or an object
of a type, named in the message.

Each returns the value (a real number as a float, an integer as an int) or raises
:class:`InvalidArgument` naming the argument (and its unit), so bad input never surfaces as a
traceback from deep inside. There is one error
type: :class:`InvalidArgument` is both a ``ValueError`` and a ``TypeError``, so callers that
catch either (a wrong type, a value out of range) keep working.
"""

from __future__ import annotations

import math
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")


class InvalidArgument(ValueError, TypeError):
    """An argument that is not a usable number: the wrong type, not finite, or out of range."""


def _in(unit: str | None) -> str:
    return f" (in {unit})" if unit else ""


def finite(name: str, value: Any, unit: str | None = None) -> float:
    """A finite real number (bools are refused: ``True`` is not an angle); ``unit``, if
    given, is named in the error message."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InvalidArgument(f"{name} must be a number{_in(unit)}, got {value!r}")
    if not math.isfinite(value):
        raise InvalidArgument(f"{name} must be finite{_in(unit)}, got {value!r}")
    return float(value)


def positive(name: str, value: Any, unit: str | None = None) -> float:
    """A finite number > 0."""
    v = finite(name, value, unit)
    if v <= 0:
        raise InvalidArgument(f"{name} must be positive{_in(unit)}, got {value!r}")
    return v


def nonnegative(name: str, value: Any, unit: str | None = None) -> float:
    """A finite number >= 0."""
    v = finite(name, value, unit)
    if v < 0:
        raise InvalidArgument(f"{name} must be zero or positive{_in(unit)}, got {value!r}")
    return v


def finite_array(name: str, value: Any, unit: str | None = None) -> np.ndarray:
    """An array of finite real numbers (integers or floats, never bools), as floats."""
    arr = np.asarray(value)
    if arr.dtype == np.bool_ or not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise InvalidArgument(f"{name} must be real numbers{_in(unit)}, got dtype {arr.dtype}")
    arr = arr.astype(float)
    if not np.all(np.isfinite(arr)):
        raise InvalidArgument(f"{name} must be finite{_in(unit)}, got {arr[~np.isfinite(arr)]}")
    return arr


def instance(name: str, value: Any, cls: type[T], expected: str) -> T:
    """``value`` itself if it is a ``cls``; else the error names it: ``<name> must be
    <expected>, got <its type>`` (``expected`` reads as the type wanted, "an RsrpMatrix")."""
    if not isinstance(value, cls):
        raise InvalidArgument(f"{name} must be {expected}, got {type(value).__name__}")
    return value


def integer(name: str, value: Any, low: int | None = None, high: int | None = None) -> int:
    """An integer (Python or NumPy, never a bool) in ``low..high`` (either bound optional), as
    an int."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise InvalidArgument(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if (low is not None and v < low) or (high is not None and v > high):
        if high is None:
            expected = f">= {low}"
        else:
            expected = f"<= {high}" if low is None else f"{low}..{high}"
        raise InvalidArgument(f"{name} must be {expected}, got {v}")
    return v
