"""Argument shape checks for the public functions of articap.geometry.

A function converts its array arguments and checks their shapes at its entry (cheap; never inside a
compiled kernel), and a wrong shape is refused with a ValueError that names the argument, the shape
expected and the shape received: "Expected `points` to have shape (N, 3), got (3, 2)". A wrong shape is
a bug of the caller, not bad data, hence ValueError rather than an ArticapError.

A shape is written as a tuple of sizes: an int must match exactly, a name ("N") matches any size, and
"..." as the first entry matches any number of leading axes (none included).
"""
from __future__ import annotations

import numpy as np


def checked(x, name: str, *shapes: tuple, dtype=np.float64) -> np.ndarray:
    """np.asarray(x, dtype) (dtype=None: x's own) if its shape is one of `shapes`, else ValueError naming `name`."""
    a = np.asarray(x) if dtype is None else np.asarray(x, dtype=dtype)
    check_shape(a.shape, name, *shapes)
    return a


def check_shape(shape: tuple, name: str, *shapes: tuple) -> None:
    """ValueError naming `name` unless `shape` is one of `shapes`."""
    if not any(_matches(tuple(shape), s) for s in shapes):
        want = " or ".join(_written(s) for s in shapes)
        raise ValueError(f"Expected `{name}` to have shape {want}, got {tuple(shape)}")


def _matches(shape: tuple, pattern: tuple) -> bool:
    if pattern[:1] == ("...",):
        tail = pattern[1:]
        return len(shape) >= len(tail) and _matches(shape[len(shape) - len(tail):], tail)
    return len(shape) == len(pattern) and all(isinstance(p, str) or n == p for n, p in zip(shape, pattern))


def _written(pattern: tuple) -> str:
    return "(" + ", ".join(str(p) for p in pattern) + ("," if len(pattern) == 1 else "") + ")"
