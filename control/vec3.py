"""Small-vector helpers for the 1 kHz loop (numpy's cross and norm carry ~10-50 us of overhead each)."""

from __future__ import annotations

import math

import numpy as np


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def norm(v: np.ndarray) -> float:
    """Euclidean norm of a short vector."""
    return math.sqrt(float(v @ v))


def all_finite(v: np.ndarray) -> bool:
    """No NaN or infinity in a short 1-D vector (~0.6 us; np.isfinite(np.sum(v)) is ~6 us a call here, most
    of it numpy's dispatch, and flags a sum that overflows as well)."""
    return all(map(math.isfinite, v.tolist()))


def all_within(v: np.ndarray, bound: float) -> bool:
    """Every element of a short 1-D vector a number no larger than ``bound`` in magnitude (a NaN or an
    infinity is not: ``bound >= nan`` is False), at all_finite's cost. The bound as a float: an int's
    ``__ge__`` of a float is NotImplemented, which ``all`` would take as true (review of session 26)."""
    return all(map(float(bound).__ge__, map(abs, v.tolist())))


def any_nonzero(v: np.ndarray) -> bool:
    """bool(np.any(v)) for a short 1-D vector (a NaN counts as nonzero, as there), without numpy's
    ~5 us dispatch."""
    return any(v.tolist())
