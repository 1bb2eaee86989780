"""Argument checks shared by drivers and simulators: a number, named in the error message.

Each returns the value as a float or raises TypeError (not a number) / ValueError (out of
range) naming the argument, so bad input never surfaces as a traceback from deep inside.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def _in(unit: str | None) -> str:
    return f" (in {unit})" if unit else ""


def finite(name: str, value: Any, unit: str | None = None) -> float:
    """A finite real number (bools are refused: ``True`` is not an angle); ``unit``, if
    given, is named in the error message."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a number{_in(unit)}, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite{_in(unit)}, got {value!r}")
    return float(value)


def positive(name: str, value: Any, unit: str | None = None) -> float:
    """A finite number > 0."""
    v = finite(name, value, unit)
    if v <= 0:
        raise ValueError(f"{name} must be positive{_in(unit)}, got {value!r}")
    return v


def nonnegative(name: str, value: Any) -> float:
    """A finite number >= 0."""
    v = finite(name, value)
    if v < 0:
        raise ValueError(f"{name} must be zero or positive, got {value!r}")
    return v
