"""Tasks of the whole-body QP, one small class each (pink-style).

Each task is a weighted least-squares term ``|A dq - b|_W^2`` on the joint
velocity and returns its contribution ``(H, g)`` to the QP cost
``1/2 dq^T H dq + g^T dq`` (H = 2 A^T W A, g = -2 A^T W b, halved here since
only the sum matters). ``jacobian`` is A: for the twist task it is the lip
frame Jacobian (checked against finite differences in the tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class TwistTask:
    """Track a desired lip twist [v; w] (LOCAL_WORLD_ALIGNED) with per-axis weights."""

    weights: np.ndarray

    def cost(self, jacobian: np.ndarray, twist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        wj = jacobian.T * self.weights
        return wj @ jacobian, -(wj @ twist)


@dataclass
class PostureTask:
    """Pull the joints towards a home posture at ``gain`` (1/s): dq ~ gain (q_home - q)."""

    q_home: np.ndarray
    weight: float
    gain: float

    def cost(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.weight * np.eye(len(q)), self.gradient(q)

    def gradient(self, q: np.ndarray) -> np.ndarray:
        """g of the cost alone (H = weight I does not depend on q)."""
        return (self.weight * self.gain) * (q - self.q_home)


@dataclass
class DampingTask:
    """Prefer small joint velocities (regularises singular configurations)."""

    weight: float

    def cost(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        return self.weight * np.eye(n), np.zeros(n)
