"""Hand-speed guard: the QP's command, slowed so that the *measured* hand speed stays under the limit.

The QP bounds the commanded twist ``J dq`` (0.235 m/s, 0.94 rad/s), but the joint servos are compliant: a
person pulling the cup adds a velocity the command does not contain (measured: a 42 N pull at the
admittance's speed cap moved the lip at 0.256 m/s on a 0.20 m/s command; 16 of 240 fuzz runs and 5-10 % of
the population's runs passed 0.25 m/s on the MuJoCo states). The guard reads that extra velocity from the
last tick, ``d = J (dq_measured - dq_commanded_last)``, predicts the next hand twist as ``s J dq + d`` and
sends ``s dq`` with the largest ``s`` in [0, 1] that keeps both its linear and angular norms within the
command limits and ``s dq`` inside the joint acceleration box about the last command. One scale for the
whole command: ``s dq`` stays inside every limit set of the QP that contains zero (joint position and
velocity, speed polytope, pour-plane band), which a joint-by-joint clip would not. Where no ``s`` keeps
both norms within limits, the ``s`` with the smallest excess is sent. The guard only slows the robot: it
never pushes back against the person, so extra velocity beyond the limit by itself is the overload
reflex's. A non-finite measurement leaves the command as the QP made it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control.vec3 import norm

GRID = np.linspace(0.0, 1.0, 401)      # candidate scales: 0.25 % steps, only on ticks that need slowing


def scale_interval(c: np.ndarray, d: np.ndarray, limit: float) -> tuple[float, float] | None:
    """The s in [0, 1] with |s c + d| <= limit, as an interval (lo, hi), or None if there is none."""
    cc, cd, dd = float(c @ c), float(c @ d), float(d @ d)
    if cc <= 1e-18:
        return (0.0, 1.0) if dd <= limit * limit else None
    disc = cd * cd - cc * (dd - limit * limit)
    if disc < 0.0:
        return None
    root = math.sqrt(disc)
    lo, hi = max(0.0, (-cd - root) / cc), min(1.0, (-cd + root) / cc)
    return (lo, hi) if lo <= hi else None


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

    def box_interval(self, dq: np.ndarray, dq_last: np.ndarray) -> tuple[float, float]:
        """The s in [0, 1] with |s dq - dq_last| <= step joint by joint (contains 1: the QP kept its answer
        in the box)."""
        lo, hi = 0.0, 1.0
        for x, last, step in zip(dq, dq_last, self.step):
            if abs(x) < 1e-15:
                continue
            a, b = (last - step) / x, (last + step) / x
            lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
        return lo, max(lo, hi)

    def excess(self, s: np.ndarray, c: np.ndarray, extra: np.ndarray) -> np.ndarray:
        """Largest relative excess over the two limits of the predicted twist s c + extra, per s."""
        twist = s[:, None] * c[None, :] + extra[None, :]
        lin = np.linalg.norm(twist[:, :3], axis=1) / self.v_max
        ang = np.linalg.norm(twist[:, 3:], axis=1) / self.w_max
        return np.maximum(lin, ang) - 1.0

    def limit(self, dq: np.ndarray, jacobian: np.ndarray, dq_measured: np.ndarray,
              dq_last: np.ndarray) -> np.ndarray:
        """The command to send: ``dq`` itself, or ``s dq`` when the measured extra velocity would carry the
        hand past a speed limit."""
        extra = jacobian @ (dq_measured - dq_last)
        c = jacobian @ dq
        ahead = c + extra                            # the hand's twist next tick if nothing is slowed
        if not math.isfinite(ahead.sum()):           # a non-finite measurement (or command): left alone
            return dq
        if norm(ahead[:3]) <= self.v_max and norm(ahead[3:]) <= self.w_max:
            return dq                                # the common case: three scalar norms, no arrays
        box_lo, box_hi = self.box_interval(dq, dq_last)
        both = [scale_interval(c[:3], extra[:3], self.v_max), scale_interval(c[3:], extra[3:], self.w_max)]
        if both[0] is not None and both[1] is not None:
            lo, hi = max(both[0][0], both[1][0], box_lo), min(both[0][1], both[1][1], box_hi)
            s = hi if lo <= hi else None
        else:
            s = None
        if s is None:                               # no s within both limits and the box: least excess
            grid = box_lo + (box_hi - box_lo) * GRID
            s = float(grid[np.argmin(self.excess(grid, c, extra))])
        if s >= 1.0:
            return dq
        self.stats.scaled_ticks += 1
        self.stats.min_scale = min(self.stats.min_scale, s)
        return s * dq
