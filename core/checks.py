"""Checks of scalar parameters at the public boundary: one InputError wording."""

import math

import numpy as np

from .errors import InputError

__all__ = ["whole_number", "number", "frame_rate", "MAX_FPS"]

# frames per second: above a high-speed camera's; more is a mistyped rate
MAX_FPS = 10000.0


def whole_number(name, value, minimum):
    """An integer >= minimum (bools and non-whole floats rejected)."""
    if isinstance(value, (bool, np.bool_)):
        raise InputError(f"{name} must be a whole number, got {value!r}")
    try:
        as_int = int(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name} must be a whole number, got {value!r}") from None
    if as_int != value:
        raise InputError(f"{name} must be a whole number, got {value!r}")
    if as_int < minimum:
        raise InputError(f"{name} must be at least {minimum}, got {value!r}")
    return as_int


def number(name, value, *, minimum=None, above=None, maximum=None, below=None):
    """A finite float, optionally bounded (``above`` and ``below`` are strict)."""
    if isinstance(value, (bool, np.bool_, str, bytes)):   # float() would take "30"
        raise InputError(f"{name} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise InputError(f"{name} must be finite, got {value!r}")
    if minimum is not None and x < minimum:
        raise InputError(f"{name} must be >= {minimum}, got {value!r}")
    if above is not None and x <= above:
        raise InputError(f"{name} must be > {above}, got {value!r}")
    if maximum is not None and x > maximum:
        raise InputError(f"{name} must be <= {maximum}, got {value!r}")
    if below is not None and x >= below:
        raise InputError(f"{name} must be < {below}, got {value!r}")
    return x


def frame_rate(name, value):
    """A frame rate in frames per second: a finite float > 0 and <= MAX_FPS."""
    return number(name, value, above=0, maximum=MAX_FPS)
