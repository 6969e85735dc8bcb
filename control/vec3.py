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
