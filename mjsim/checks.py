"""Argument checks shared by the simulator, the environment and the CLIs.

Each raises ``ValueError`` with one line that names the parameter and the
valid range, and returns the value in its canonical type.
"""

from __future__ import annotations

import math
import numbers

import numpy as np


def _is_real(value) -> bool:
    return not isinstance(value, bool) and isinstance(value, numbers.Real)


def finite(name: str, value) -> float:
    """A finite real number."""
    if not _is_real(value) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def positive(name: str, value) -> float:
    """A finite number > 0."""
    v = finite(name, value)
    if v <= 0:
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return v


def non_negative(name: str, value) -> float:
    """A finite number >= 0."""
    v = finite(name, value)
    if v < 0:
        raise ValueError(f"{name} must be >= 0 and finite, got {value!r}")
    return v


def in_range(name: str, value, low: float, high: float, low_open: bool = False, high_open: bool = False) -> float:
    """A finite number in the interval [low, high] (ends open as asked)."""
    v = finite(name, value)
    if (v < low or v > high) or (low_open and v == low) or (high_open and v == high):
        lb, rb = "(" if low_open else "[", ")" if high_open else "]"
        raise ValueError(f"{name} must lie in {lb}{low:g}, {high:g}{rb}, got {value!r}")
    return v


def integer(name: str, value, minimum: int | None = None, maximum: int | None = None) -> int:
    """An integer (Python or numpy, not bool) within [minimum, maximum]."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Integral, np.integer)):
        if not (_is_real(value) and math.isfinite(value) and float(value).is_integer()):
            raise ValueError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if minimum is not None and v < minimum or maximum is not None and v > maximum:
        lo = "-inf" if minimum is None else minimum
        hi = "inf" if maximum is None else maximum
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return v


def choice(name: str, value, valid) -> str:
    """One of ``valid``; the error lists them."""
    if value not in valid:
        raise ValueError(f"unknown {name} {value!r}; valid: {', '.join(map(str, valid))}")
    return value
