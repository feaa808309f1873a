"""Checks of the constructor arguments of :class:`~torchpromp.InteractionProMP`: strict
types (a float with a fraction, a bool or a string is an error, never coerced)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["check_auto_or_number", "check_integer"]


def check_integer(name: str, value, lower: int) -> int:
    """An int parameter: a float with a fraction, a bool or a string is an error."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, (float, np.floating)) and float(value).is_integer():
            value = int(value)
        else:
            raise TypeError(f"{name} must be an integer, got {value!r}")
    if int(value) < lower:
        raise ValueError(f"{name} must be >= {lower}, got {value}")
    return int(value)


def check_auto_or_number(name: str, value, upper: float = math.inf):
    """``"auto"`` or a finite number in [0, upper]."""
    if isinstance(value, str):
        if value != "auto":
            raise ValueError(f"{name} must be 'auto' or a number, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating,
                                                         np.integer)):
        raise TypeError(f"{name} must be 'auto' or a number, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and 0 <= v <= upper):
        raise ValueError(f"{name} must be a finite number in [0, {upper}], got {value!r}")
    return v
