"""Type and range checks for configuration values, with messages that name the value.

Used where values arrive from outside (constructor arguments, a model's JSON description), so
that ``n_basis: null`` or ``n_steps: 1e12`` is one clear error instead of a traceback or a
7 TiB allocation.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from dkmp.errors import InputError


def check_int(name: str, value: object, low: int, high: int) -> int:
    """``value`` as an int in ``[low, high]`` (bools and floats are refused)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise InputError(f"{name}: expected an integer in [{low}, {high}], got {value!r}")
    if not low <= int(value) <= high:
        raise InputError(f"{name}: expected an integer in [{low}, {high}], got {value}")
    return int(value)


def check_real(
    name: str, value: object, low: float, high: float, *, low_inclusive: bool = True
) -> float:
    """``value`` as a finite float in ``[low, high]`` (or ``(low, high]``)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InputError(f"{name}: expected a number in [{low:g}, {high:g}], got {value!r}")
    v = float(value)
    above = v >= low if low_inclusive else v > low
    if not (math.isfinite(v) and above and v <= high):
        bracket = "[" if low_inclusive else "("
        raise InputError(f"{name}: expected a number in {bracket}{low:g}, {high:g}], got {value}")
    return v


def check_bool(name: str, value: object) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise InputError(f"{name}: expected true or false, got {value!r}")
    return bool(value)


def path_type(text: str) -> Path:
    """An argparse type: a non-empty path."""
    if not text or "\0" in text:
        raise argparse.ArgumentTypeError(f"expected a path, got {text!r}")
    return Path(text)
