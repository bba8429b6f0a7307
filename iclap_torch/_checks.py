"""Argument checks shared by every layer (no dependency on the rest of the package).

Each takes ``(name, value, ...)`` and raises an error whose message starts with ``name``: TypeError for a
value of the wrong kind (a bool, a string, None), ValueError for a number out of its range.
"""

from __future__ import annotations

import math
import numbers
import operator
from typing import Any

import numpy as np

__all__ = ["finite_number", "integer", "is_integer", "seed32", "short_repr"]


def short_repr(value: Any, n: int = 60) -> str:
    """``repr(value)``, cut to ``n`` characters (for error messages)."""
    text = repr(value)
    return text if len(text) <= n else text[:n] + "..."


def is_integer(value: Any) -> bool:
    """An integer (Python or NumPy), not a bool (no conversion: ``2.0`` is not one)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def integer(name: str, value: Any, minimum: int | None = None) -> int:
    """``value`` as an int: Python / NumPy integers and integral-valued finite floats (``2.0``), >= ``minimum``.

    Raises:
        TypeError: a bool, or no number (``"3"``, None).
        ValueError: NaN, an infinity, a fraction (``1.7``) or a value below ``minimum``.
    """
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name}: expected an integer, got the bool {value!r}")
    if isinstance(value, numbers.Integral):
        out = int(value)
    elif isinstance(value, (float, np.floating)):
        if not (math.isfinite(value) and float(value).is_integer()):
            raise ValueError(f"{name}: expected an integer, got {value!r}")
        out = int(value)
    else:
        try:
            out = operator.index(value)
        except TypeError:
            raise TypeError(f"{name}: expected an integer, got {type(value).__name__} {short_repr(value)}") from None
    if minimum is not None and out < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return out


def seed32(name: str, value: Any) -> int:
    """A random seed as an int in 0..2**32 - 1 (the simulators key their generators with 32-bit words, so
    a larger or negative seed would alias another: ``2**32`` the data of ``0``).

    Raises:
        TypeError / ValueError: as :func:`integer`; a seed outside 0..2**32 - 1.
    """
    out = integer(name, value)
    if not 0 <= out <= 0xFFFFFFFF:
        raise ValueError(f"{name}: expected a seed in 0..2**32 - 1, got {value!r}")
    return out


def finite_number(name: str, value: Any, minimum: float = 0.0, strict: bool = False, unit: str = "") -> float:
    """``float(value)`` for a finite real number >= ``minimum`` (> with ``strict``); ``unit`` only words errors.

    Raises:
        TypeError: a bool, or no number.
        ValueError: NaN, an infinity or a value out of range.
    """
    bound = f"{'>' if strict else '>='} {minimum:g}{' ' + unit if unit else ''}"
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name}: expected a finite number {bound}, got the bool {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a finite number {bound}, got {short_repr(value)}") from None
    if not math.isfinite(v) or v < minimum or (strict and v == minimum):
        raise ValueError(f"{name}: must be a finite number {bound}, got {value!r}")
    return v
