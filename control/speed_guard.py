"""Hand-speed guard: the QP's command, slowed so that the *measured* hand speed stays under the limit.

The QP bounds the commanded twist ``J dq`` (0.235 m/s, 0.94 rad/s), but the joint servos are compliant: a
person pulling the cup adds a velocity the command does not contain (measured: a 42 N pull at the
admittance's speed cap moved the lip at 0.256 m/s on a 0.20 m/s command; 16 of 240 fuzz runs and 5-10 % of
the population's runs passed 0.25 m/s on the MuJoCo states). The guard reads that extra velocity from the
last tick, ``d = J (dq_measured - dq_commanded_last)``, predicts the next hand twist as ``s J dq + d`` and
picks the largest ``s`` in [0, 1] that keeps both its linear and angular norms within the command limits.
Scaling a QP answer towards zero stays inside every limit set that contains zero (joint position and
velocity, speed polytope, pour-plane band); the joint acceleration limit is kept by clipping the change
from the last command into its box. The guard only slows the robot: it never pushes back against the
person, so an extra velocity beyond the limit by itself is left to the overload reflex.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def largest_scale(c: np.ndarray, d: np.ndarray, limit: float) -> float:
    """Largest s in [0, 1] with |s c + d| <= limit; where none exists, the s in [0, 1] that minimises it."""
    cc = float(c @ c)
    cd = float(c @ d)
    dd = float(d @ d)
    if cc + 2.0 * cd + dd <= limit * limit:          # s = 1 already within the limit
        return 1.0
    if cc <= 1e-18:
        return 1.0                                   # no command to slow: nothing the guard can do
    disc = cd * cd - cc * (dd - limit * limit)
    if disc < 0.0:                                   # no s reaches the limit: come as close as allowed
        return min(1.0, max(0.0, -cd / cc))
    return min(1.0, max(0.0, (-cd + math.sqrt(disc)) / cc))


@dataclass
class SpeedGuardStats:
    scaled_ticks: int = 0          # ticks the QP's command was slowed
    min_scale: float = 1.0


class SpeedGuard:
    """Slows a joint-velocity command so the hand's predicted linear and angular speeds stay in limits."""

    def __init__(self, v_max: float, w_max: float, ddq_max: np.ndarray, dt: float) -> None:
        self.v_max, self.w_max = v_max, w_max
        self.step = np.asarray(ddq_max, float) * dt
        self.stats = SpeedGuardStats()

    def limit(self, dq: np.ndarray, jacobian: np.ndarray, dq_measured: np.ndarray,
              dq_last: np.ndarray) -> np.ndarray:
        """The command to send: ``dq`` itself, or ``dq`` slowed (within the acceleration box about
        ``dq_last``) when the measured extra velocity would carry the hand past a speed limit."""
        extra = jacobian @ (dq_measured - dq_last)
        c = jacobian @ dq
        s = min(largest_scale(c[:3], extra[:3], self.v_max), largest_scale(c[3:], extra[3:], self.w_max))
        if s >= 1.0 or not math.isfinite(s):
            return dq
        self.stats.scaled_ticks += 1
        self.stats.min_scale = min(self.stats.min_scale, s)
        return dq_last + np.clip(s * dq - dq_last, -self.step, self.step)
