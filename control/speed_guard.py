"""Hand-speed guard: the QP's target and command, slowed so that the *measured* hand speed stays under the limit.

The QP bounds the commanded twist ``J dq`` (0.235 m/s, 0.94 rad/s), but the joint servos are compliant: a
person pulling the cup adds a velocity the command does not contain (measured: a 42 N pull at the
admittance's speed cap moved the lip at 0.256 m/s on a 0.20 m/s command; at 0.3.4, 41 of 1000 fuzz runs
passed 0.25 m/s on the MuJoCo states). The guard reads that give each tick, ``d = J (dq_measured -
dq_commanded_last)``, extrapolates it one tick ahead, and

1. shapes the QP's target: its linear and angular parts each scaled down so that part + d stays within
   its limit (else the QP keeps asking for the full twist, and slowing only its answer takes one
   acceleration step off per tick that the QP puts back the next);
2. slows the QP's answer: ``s dq`` with the largest ``s`` in [0, 1] that keeps the predicted twist
   ``s J dq + d`` within both limits and ``s dq`` inside the acceleration box about the last command (one
   scale stays inside every QP limit set containing zero). Where the box forbids every such scale (a
   joint the QP already brakes at its limit), joints are slowed unevenly, each between zero and its QP
   value, and only commands that satisfy every QP row and make neither part of the hand's twist faster
   nor turn it against the QP's are kept; where nothing is within the limits, the least excess is sent.

It only slows the robot and never pushes back against the person: give beyond the limit by itself is the
overload reflex's. A non-finite measurement leaves target and command as they were.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control.vec3 import norm

GRID = np.linspace(0.0, 1.0, 401)      # candidate scales: 0.25 % steps, only on ticks that need slowing
ROW_TOL = 1e-9                         # a candidate may sit on a QP row's bound, not beyond it
SAME_WAY_TOL = 1e-3                    # share of a limit an uneven candidate's part may exceed the QP's by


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
    uneven_ticks: int = 0          # of them, slowed joint by joint (one scale would have left the box)
    min_scale: float = 1.0         # smallest ratio of a sent to an asked part's speed (linear or angular)


class SpeedGuard:
    """Slows a joint-velocity command so the hand's predicted linear and angular speeds stay in limits."""

    def __init__(self, v_max: float, w_max: float, ddq_max: np.ndarray, dt: float) -> None:
        self.v_max, self.w_max = v_max, w_max
        self.step = np.asarray(ddq_max, float) * dt
        self.stats = SpeedGuardStats()
        self._last_give: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the last give (a new pour, or the brakes were on: the next give is not its continuation)."""
        self._last_give = None

    @property
    def last_give(self) -> np.ndarray | None:
        """The last finite give reading (``predicted_give`` extrapolates from it); None after a reset."""
        return self._last_give

    def keep_give(self, reading: np.ndarray | None) -> None:
        """Remember this tick's reading as ``predicted_give`` does (the compiled joint command extrapolates
        itself, control.compiled.command_pre); None: it was not finite."""
        self._last_give = reading

    def predicted_give(self, give: np.ndarray) -> np.ndarray:
        """Next tick's give, extrapolated linearly from the last two: a pull that is still building adds
        more each tick (fuzz 0.3.4: a 70 N shove's give rose 0.004 m/s per tick). Extrapolating further
        ahead was worse on the fuzz study's 41 fastest runs (8 ticks ahead: 8 of them above 0.25 m/s, one
        tick: 1)."""
        last, self._last_give = self._last_give, (give if math.isfinite(give.sum()) else None)
        return give if last is None else 2.0 * give - last

    def box_interval(self, dq: np.ndarray, dq_last: np.ndarray) -> tuple[float, float]:
        """The s in [0, 1] with |s dq - dq_last| <= step joint by joint (contains 1: the QP kept its answer
        in the box; where a post-check's rescale left it a rounding outside, (1, 1): never a scale above 1)."""
        lo, hi = 0.0, 1.0
        for x, last, step in zip(dq, dq_last, self.step):
            if abs(x) < 1e-15:
                continue
            a, b = (last - step) / x, (last + step) / x
            lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
        if lo > hi:            # dq itself sits a rounding outside the box: no scale is better than none
            return 1.0, 1.0
        return lo, hi

    def give(self, jacobian: np.ndarray, dq_measured: np.ndarray, dq_last: np.ndarray) -> np.ndarray:
        """This tick's reading of the servos' give, J (dq_measured - dq_last), extrapolated to the next tick
        (call once per tick: it remembers the last reading)."""
        return self.predicted_give(jacobian @ (dq_measured - dq_last))

    def target(self, twist: np.ndarray, give: np.ndarray) -> np.ndarray:
        """The twist the QP should track: ``twist`` with its linear and angular parts each scaled down
        (never up, never reversed) so that part plus the give stays within its limit. Without this the QP
        keeps asking for the full twist and the guard after it can only slow one acceleration step per
        tick, which the QP takes back the next tick (measured: a 42 N sideways pull on a 5 Hz shake held
        the lip at 0.25-0.26 m/s for 15 ticks)."""
        if not math.isfinite(give.sum()):
            return twist
        out = twist
        for part, limit in ((slice(0, 3), self.v_max), (slice(3, 6), self.w_max)):
            t, g = twist[part], give[part]
            if norm(t + g) <= limit:
                continue
            iv = scale_interval(t, g, limit)
            tt = float(t @ t)
            # No s reaches the limit: the least excess, |s t + g| smallest (a part against the give is kept).
            s = iv[1] if iv is not None else (min(1.0, max(0.0, -float(t @ g) / tt)) if tt > 1e-18 else 1.0)
            if out is twist:
                out = twist.copy()
            out[part] = s * t
        return out

    def limit(self, dq: np.ndarray, jacobian: np.ndarray, dq_measured: np.ndarray,
              dq_last: np.ndarray, rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
              give: np.ndarray | None = None) -> np.ndarray:
        """The command to send: ``dq`` itself, or a slower one when the measured extra velocity would carry
        the hand past a speed limit. ``rows``: the QP's constraint rows (A, l, u) of this tick; with them the
        guard may also slow joints unevenly (each joint between its own zero and ``dq``), keeping only
        candidates that satisfy every row, where one scale for all joints would leave the acceleration box
        (a joint the QP already brakes as hard as it may cannot be slowed further)."""
        extra = self.give(jacobian, dq_measured, dq_last) if give is None else give
        c = jacobian @ dq
        ahead = c + extra                            # the hand's twist next tick if nothing is slowed
        if not math.isfinite(ahead.sum()):           # a non-finite measurement (or command): left alone
            return dq
        if norm(ahead[:3]) <= self.v_max and norm(ahead[3:]) <= self.w_max:
            return dq                                # the common case: three scalar norms, no arrays
        box_lo, box_hi = self.box_interval(dq, dq_last)
        both = [scale_interval(c[:3], extra[:3], self.v_max), scale_interval(c[3:], extra[3:], self.w_max)]
        s = None
        if both[0] is not None and both[1] is not None:
            lo, hi = max(both[0][0], both[1][0], box_lo), min(both[0][1], both[1][1], box_hi)
            s = hi if lo <= hi else None
        if s is not None:
            out = dq if s >= 1.0 else s * dq
        else:
            out = self._least_excess(dq, c, jacobian, extra, dq_last, box_lo, box_hi, rows)
        if out is dq:
            return dq
        self.stats.scaled_ticks += 1
        sent = jacobian @ out
        for part in (slice(0, 3), slice(3, 6)):
            asked = norm(c[part])
            if asked > 1e-9:
                self.stats.min_scale = min(self.stats.min_scale, float(norm(sent[part]) / asked))
        if s is None and not np.allclose(out, (float(out @ dq) / float(dq @ dq)) * dq, rtol=0.0, atol=1e-12):
            self.stats.uneven_ticks += 1
        return out

    def _least_excess(self, dq: np.ndarray, c: np.ndarray, jacobian: np.ndarray, extra: np.ndarray,
                      dq_last: np.ndarray, box_lo: float, box_hi: float, rows) -> np.ndarray:
        """No single scale keeps the hand within both limits inside the box: among the scaled copies and
        (with the QP's rows) the joint-by-joint slowed ones, the command within the limits that changes the
        hand's twist least, else the one with the least excess."""
        cands = (box_lo + (box_hi - box_lo) * GRID)[:, None] * dq[None, :]
        if rows is not None:
            uneven = np.clip(GRID[:, None] * dq[None, :], dq_last - self.step, dq_last + self.step)
            A, l, u = rows
            ax = uneven @ A.T
            ok = np.all((ax >= l - ROW_TOL) & (ax <= u + ROW_TOL), axis=1)
            ok &= self._slower_same_way(uneven @ jacobian.T, c)
            cands = np.vstack([cands, uneven[ok]])
        twists = cands @ jacobian.T
        ex = self.excess_of(twists + extra[None, :])
        within = ex <= 0.0
        if within.any():
            change = np.linalg.norm((twists - c[None, :])[:, :3], axis=1)
            i = int(np.argmin(np.where(within, change, np.inf)))
        else:
            i = int(np.argmin(ex))
        best = cands[i]
        return dq if np.array_equal(best, dq) else best.copy()

    def _slower_same_way(self, twists: np.ndarray, asked: np.ndarray) -> np.ndarray:
        """Per candidate twist: neither part faster than the QP's, nor turned against it (a part the QP
        barely moves may change within SAME_WAY_TOL of its limit): the guard slows the hand, it never
        pushes back against the person."""
        ok = np.ones(len(twists), bool)
        for part, limit in ((slice(0, 3), self.v_max), (slice(3, 6), self.w_max)):
            tol = SAME_WAY_TOL * limit
            a = asked[part]
            speed = np.linalg.norm(twists[:, part], axis=1)
            ok &= speed <= norm(a) + tol
            if norm(a) > tol:
                ok &= twists[:, part] @ a >= 0.0
        return ok

    def excess_of(self, twist: np.ndarray) -> np.ndarray:
        """Largest relative excess over the two limits, per row of predicted twists."""
        lin = np.linalg.norm(twist[:, :3], axis=1) / self.v_max
        ang = np.linalg.norm(twist[:, 3:], axis=1) / self.w_max
        return np.maximum(lin, ang) - 1.0
