"""Hard limits of the whole-body QP, one small class each.

Each joint-space limit returns a velocity box ``(lo, hi)`` for the next tick;
each task-space limit returns rows ``C dq <= d`` / ``>= -d``. The boxes are
intersected, and where they disagree the deceleration box wins (stopping is
always possible without breaking the acceleration limit).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class JointVelocityLimit:
    """|dq_i| <= dq_max_i (scaled by a safety factor)."""

    dq_max: np.ndarray

    def box(self, q: np.ndarray, dq_prev: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        return -self.dq_max, self.dq_max


@dataclass(frozen=True)
class JointAccelerationLimit:
    """|dq - dq_prev| <= ddq_max dt."""

    ddq_max: np.ndarray

    def box(self, q: np.ndarray, dq_prev: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        step = self.ddq_max * dt
        return dq_prev - step, dq_prev + step


class JointPositionLimit:
    """Braking-distance velocity damper: dq is at most what can still stop before the limit.

    With deceleration ``a`` and a margin ``m`` inside the URDF limits, the
    discrete-time bound ``v dt + v^2 / (2 a) <= distance`` gives
    ``v <= -a dt + sqrt((a dt)^2 + 2 a distance)``: the joint stays inside the
    limits whatever happens next, as long as the acceleration limit allows braking.
    """

    def __init__(self, q_min: np.ndarray, q_max: np.ndarray, ddq_brake: np.ndarray, margin: float = 0.03) -> None:
        self.q_min, self.q_max, self.ddq_brake, self.margin = q_min, q_max, ddq_brake, margin
        self.hi_q = q_max - margin
        self.lo_q = q_min + margin
        self._two_a = 2.0 * ddq_brake
        self._dt = None

    def box(self, q: np.ndarray, dq_prev: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        if dt != self._dt:
            self._dt, self._adt = dt, self.ddq_brake * dt
            self._adt2 = self._adt * self._adt
        up = np.maximum(self.hi_q - q, 0.0)
        down = np.maximum(q - self.lo_q, 0.0)
        hi = np.sqrt(self._adt2 + self._two_a * up) - self._adt
        lo = self._adt - np.sqrt(self._adt2 + self._two_a * down)
        return lo, hi


@lru_cache(maxsize=None)
def _directions() -> np.ndarray:
    """13 unit directions (axes, face and body diagonals) for a polytope speed bound."""
    dirs = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1), (0, 1, 1), (0, 1, -1),
            (1, 1, 1), (1, 1, -1), (1, -1, 1), (-1, 1, 1)]
    d = np.array(dirs, dtype=float)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@lru_cache(maxsize=None)
def polytope_inflation() -> float:
    """Largest |v| with all |d_k . v| <= 1: the polytope's circumradius (found on a dense sphere grid, +0.5 %)."""
    rng = np.random.default_rng(0)
    u = rng.standard_normal((200000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    worst = np.max(np.abs(u @ _directions().T), axis=1)
    return float(np.max(1.0 / worst)) * 1.005


class CartesianSpeedLimit:
    """|J_part dq| <= speed, as 13 two-sided linear rows inscribed in the ball of that radius."""

    def __init__(self, speed: float, rows: slice) -> None:
        self.speed = speed
        self.rows = rows                   # slice(0, 3) for linear, slice(3, 6) for angular
        self.directions = _directions()
        self.bound = speed / polytope_inflation()

    @property
    def count(self) -> int:
        return len(self.directions)

    def twist_rows(self) -> np.ndarray:
        """Rows M (13 x 6) on the twist, constant: M J dq within [-d, d]."""
        m = np.zeros((self.count, 6))
        m[:, self.rows] = self.directions
        return m

    def constraint(self, jacobian: np.ndarray) -> tuple[np.ndarray, float]:
        """(C, d): rows C dq within [-d, d] guarantee |J_part dq| <= speed."""
        return self.directions @ jacobian[self.rows], self.bound


class OrientationBandLimit:
    """Keep the cup in its pour plane: its axis and its spout direction may lean out of the plane
    (towards the tilt axis) by at most ``band`` rad, whatever the tilt.

    With the world tilt axis x, the cup axis a and the spout direction l (world), the sideways leans are
    ``c = (x.a, x.l)`` (sines of the lean angles), and ``dc/dt = (a x x, l x x) . w`` is exactly linear in
    the angular velocity w: velocity-damper rows ``-g (s + c) <= (a x x)^T J_w dq <= g (s - c)`` with
    s = sin(band). Outside the band (a shove put it there) the lean may not grow; the soft hold twist leads
    it back (forcing a return speed could clash with the acceleration limit). No rotation given: inactive.
    """

    INACTIVE = 1e30

    def __init__(self, band_rad: float, gain: float, tilt_axis=(1.0, 0.0, 0.0), spout_in_cup=(0.0, -1.0, 0.0)) -> None:
        self.band, self.gain = band_rad, gain
        self.s = float(np.sin(band_rad))
        self.x = np.asarray(tilt_axis, float)
        self.spout = np.asarray(spout_in_cup, float)
        self._dirs = np.column_stack([(0.0, 0.0, 1.0), self.spout])      # cup axis and spout, cup frame
        self._minus_skew_x = -np.array([[0.0, -self.x[2], self.x[1]], [self.x[2], 0.0, -self.x[0]],
                                        [-self.x[1], self.x[0], 0.0]])    # v -> v x x

    count = 2

    def leans(self, cup_rot: np.ndarray) -> np.ndarray:
        """(x . axis, x . spout): sines of the cup's sideways leans."""
        return self.x @ (cup_rot @ self._dirs)

    def twist_rows(self, cup_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M, lo, hi) on the angular part of the twist: lo <= M w <= hi (M is 2 x 3)."""
        g = cup_rot @ self._dirs                       # cup axis and spout in the world (columns)
        c = self.x @ g
        m = (self._minus_skew_x @ g).T                 # rows (a x x)^T and (l x x)^T
        return m, np.minimum(-self.gain * (self.s + c), 0.0), np.maximum(self.gain * (self.s - c), 0.0)

    def constraint(self, jacobian: np.ndarray, cup_rot: np.ndarray | None) -> tuple[np.ndarray, np.ndarray,
                                                                                    np.ndarray]:
        """(C, lo, hi) with lo <= C dq <= hi."""
        if cup_rot is None:
            inf = np.full(self.count, self.INACTIVE)
            return np.zeros((self.count, jacobian.shape[1])), -inf, inf
        m, lo, hi = self.twist_rows(cup_rot)
        return m @ jacobian[3:6], lo, hi
