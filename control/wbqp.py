"""Whole-body velocity QP on one persistent OSQP workspace.

    min_dq  |J dq - v|_W^2 + w_post |dq - k_post (q_home - q)|^2 + w_damp |dq|^2   (control.tasks)
    s.t.    lo <= dq <= hi                      (joint position, velocity, acceleration)
            |d_k . J_lin dq| <= v_lin / c       (end-effector linear speed, 13 directions)
            |d_k . J_ang dq| <= w_ang / c       (end-effector angular speed)
            lo_b <= B J_ang dq <= hi_b          (pour-plane band damper, control.limits)

The sparsity pattern is fixed at construction (P dense upper triangle, A =
[I; C_lin; C_ang; C_band]); each tick only the numbers change. The OSQP path
(default) assembles the problem in compiled code (control/compiled.py) and
solves it on one persistent, hot-started OSQP workspace (control/osqp_path.py);
``backend`` = a qpsolvers name solves the same dense problem there instead
(the cross-check). Anything but a clean solve gives the safe command:
decelerate every joint to zero within the acceleration limit. A NaN is never
returned.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from control.limits import (CartesianSpeedLimit, JointAccelerationLimit, JointPositionLimit, JointVelocityLimit,
                            OrientationBandLimit)
from control import compiled
from control.osqp_path import SOLVED, OsqpPath, OsqpSettings
from control.tasks import DampingTask, PostureTask, TwistTask
from control.vec3 import all_finite


_EYE3 = np.eye(3)


@dataclass(frozen=True)
class QPParams:
    """Weights and limits of the whole-body QP (one place for all of them)."""

    task_weight: tuple[float, ...] = (1.0, 1.0, 1.0, 0.3, 0.3, 0.3)   # per twist axis [v; w]
    posture_weight: float = 1e-3
    posture_gain: float = 1.0            # 1/s, pull towards the home posture in the null space
    damping_weight: float = 1e-4
    max_linear_speed: float = 0.25       # m/s, collaborative limit (ISO/TS 15066 style)
    max_angular_speed: float = 1.0       # rad/s
    speed_margin: float = 0.06           # commands stay this fraction below the limits: servo tracking error
    velocity_scale: float = 0.9          # fraction of the URDF joint velocity limit used
    acceleration_scale: float = 0.75     # fraction of the datasheet acceleration limit used (servo overshoot)
    position_margin: float = 0.03        # rad inside the URDF limits
    orientation_band_rad: float = 0.2    # cup axis and spout lean out of the pour plane: hard band
    orientation_gain: float = 5.0        # 1/s, velocity damper towards the band edge
    osqp: OsqpSettings = field(default_factory=OsqpSettings)   # tolerances of the OSQP path
    backend: str = "osqp"                # "osqp" (persistent, compiled) or a qpsolvers name, e.g. "daqp"


@dataclass
class QPStats:
    solves: int = 0
    failures: int = 0
    fallbacks: int = 0
    speed_clamps: int = 0
    solve_us: list[float] = field(default_factory=list)   # the QP's call per tick; on the joint command's fused
    # ticks (scenarios.command) its one call, compiled.command_tick, which adds its steps around the QP (~1-2 us)


@dataclass(frozen=True)
class QPResult:
    dq: np.ndarray
    ok: bool
    fallback: bool


class WholeBodyQP:
    """Twist tracking under hard limits for a 7-joint arm."""

    def __init__(self, q_min: np.ndarray, q_max: np.ndarray, dq_max: np.ndarray, ddq_max: np.ndarray,
                 q_home: np.ndarray, params: QPParams | None = None) -> None:
        self.p = params or QPParams()
        self.n = len(q_min)
        self.q_home = np.asarray(q_home, float)
        self.ddq_max = np.asarray(ddq_max, float) * self.p.acceleration_scale
        self.joint_limits = (
            JointVelocityLimit(np.asarray(dq_max, float) * self.p.velocity_scale),
            JointPositionLimit(np.asarray(q_min, float), np.asarray(q_max, float), self.ddq_max,
                               self.p.position_margin),
        )
        self.accel_limit = JointAccelerationLimit(self.ddq_max)
        keep = 1.0 - self.p.speed_margin
        self.v_cmd_max, self.w_cmd_max = keep * self.p.max_linear_speed, keep * self.p.max_angular_speed
        self.speed_limits = (CartesianSpeedLimit(self.v_cmd_max, slice(0, 3)),
                             CartesianSpeedLimit(self.w_cmd_max, slice(3, 6)))
        self.band_limit = OrientationBandLimit(self.p.orientation_band_rad, self.p.orientation_gain)
        self.m = self.n + sum(lim.count for lim in self.speed_limits) + self.band_limit.count
        self.twist_task = TwistTask(np.asarray(self.p.task_weight, float))
        self.posture_task = PostureTask(self.q_home, self.p.posture_weight, self.p.posture_gain)
        self._p_const = self.posture_task.cost(self.q_home)[0] + DampingTask(self.p.damping_weight).cost(self.n)[0]
        self._A = np.zeros((self.m, self.n))
        self._A[: self.n] = np.eye(self.n)
        self._l = np.zeros(self.m)
        self._u = np.zeros(self.m)
        # Task-space rows act on the twist J dq: one (rows x 6) matrix, one product with J per tick. The
        # speed rows and their bounds are constant; only the band rows (last) change with the cup's pose.
        self._twist_rows = np.vstack([lim.twist_rows() for lim in self.speed_limits]
                                     + [np.zeros((self.band_limit.count, 6))])
        r = self.n
        for lim in self.speed_limits:
            self._l[r:r + lim.count], self._u[r:r + lim.count] = -lim.bound, lim.bound
            r += lim.count
        self._band = slice(r, self.m)
        self.stats = QPStats()
        self._dq_prev = np.zeros(self.n)
        self._p_rows, self._p_cols = np.triu_indices(self.n)
        order = np.lexsort((self._p_rows, self._p_cols))          # CSC: by column, then row
        self._p_rows, self._p_cols = self._p_rows[order], self._p_cols[order]
        mask = np.zeros((self.m, self.n), bool)
        mask[: self.n] = np.eye(self.n, dtype=bool)
        mask[self.n:] = True
        self._a_cols, self._a_rows = np.nonzero(mask.T)            # column-major = CSC order
        self._tick = None                    # the fused compiled tick, once the OSQP workspace exists
        self._fused = None
        self.osqp = OsqpPath(self.n, self.m, (self._p_rows, self._p_cols), (self._a_rows, self._a_cols), self.p.osqp)
        self.last_problem: tuple[np.ndarray, ...] | None = None
        self.keep_problem = False            # tests set it to read back the exact problem solved
        # The OSQP path assembles in compiled code (control/compiled.py): same numbers as build().
        self.fast = self.p.backend == "osqp"
        self._Px = np.zeros(len(self._p_rows))
        self._Ax = np.zeros(len(self._a_rows))
        self._c = np.zeros(self.n)
        pos = self.joint_limits[1]
        self._fast_consts = (np.asarray(self.twist_task.weights, float), self._p_const,
                             self.p.posture_weight * self.p.posture_gain, self.q_home)
        self._fast_limits = (self.joint_limits[0].dq_max, pos.lo_q, pos.hi_q, self.ddq_max,
                             np.ascontiguousarray(self._twist_rows[:-self.band_limit.count]))
        b = self.band_limit
        self._fast_band = (b.x, b.spout, b._minus_skew_x, b.s, b.gain)

    # ----------------------------------------------------------------- problem
    def bounds(self, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Joint velocity box for the next tick; the acceleration box wins where they clash."""
        (lo, hi), (plo, phi) = (lim.box(q, self._dq_prev, dt) for lim in self.joint_limits)
        lo, hi = np.maximum(lo, plo), np.minimum(hi, phi)
        alo, ahi = self.accel_limit.box(q, self._dq_prev, dt)
        lo2, hi2 = np.maximum(lo, alo), np.minimum(hi, ahi)
        empty = lo2 > hi2
        if empty.any():
            # Move as far towards the allowed box as the acceleration limit lets.
            pick = np.clip(np.clip(self._dq_prev, lo, hi), alo, ahi)
            lo2 = np.where(empty, pick, lo2)
            hi2 = np.where(empty, pick, hi2)
        return lo2, hi2

    def build(self, q: np.ndarray, jacobian: np.ndarray, twist: np.ndarray, dt: float,
              cup_rot: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """Dense (P, c, A, l, u) of this tick's QP (A, l, u are reused buffers: copy them to keep them).
        ``cup_rot``: the cup's rotation (world), for the pour-plane band limit (None: band inactive)."""
        h_twist, g_twist = self.twist_task.cost(jacobian, twist)
        P = h_twist + self._p_const            # posture and damping Hessians do not change
        c = g_twist + self.posture_task.gradient(q)
        lo, hi = self.bounds(q, dt)
        n, band = self.n, self._band
        if cup_rot is None:
            self._twist_rows[-self.band_limit.count:, 3:] = 0.0
            self._l[band], self._u[band] = -self.band_limit.INACTIVE, self.band_limit.INACTIVE
        else:
            self._twist_rows[-self.band_limit.count:, 3:], self._l[band], self._u[band] = \
                self.band_limit.twist_rows(cup_rot)
        np.matmul(self._twist_rows, jacobian, out=self._A[n:])
        self._l[:n], self._u[:n] = lo, hi
        return P, c, self._A, self._l, self._u

    # ------------------------------------------------------------------ solve
    def solve(self, q: np.ndarray, jacobian: np.ndarray, twist: np.ndarray, dt: float,
              force_failure: bool = False, cup_rot: np.ndarray | None = None) -> QPResult:
        """One tick: joint velocity command that tracks ``twist`` (6,) at the lip within all limits."""
        t0 = time.perf_counter()
        self.stats.solves += 1
        jacobian = np.ascontiguousarray(jacobian, dtype=float)
        if not self.fast:
            return self._solve_dense(q, jacobian, twist, dt, force_failure, cup_rot, t0)
        if self._tick is not None and not (self.keep_problem or force_failure):
            return self._solve_fused(q, jacobian, twist, dt, cup_rot, t0)
        if not self.assemble(q, jacobian, twist, dt, cup_rot):
            return self.brake(dt)           # a NaN or infinity in q, J or the twist
        Px, c, A, l, u = self._Px, self._c, self._A, self._l, self._u
        if self.keep_problem:
            P = np.zeros((self.n, self.n))
            P[self._p_rows, self._p_cols] = Px
            self.last_problem = (P + np.triu(P, 1).T, c.copy(), A.copy(), l.copy(), u.copy())
        status = -1
        if not force_failure:
            try:
                status = self.osqp.solve(Px, c, self._Ax, A, l, u)
            except Exception:      # a solver that raises is a failed solve: brake, count, carry on
                status = -1
        if status != SOLVED:
            return self._conclude(None, 0, t0, dt)
        if self._tick is None and self.osqp.compiled_state() is not None:
            self._fuse()          # from the next tick on, the whole tick is one compiled call
        return self._checked(self.osqp.x.copy(), jacobian, t0, dt)

    def _solve_dense(self, q, jacobian, twist, dt, force_failure, cup_rot, t0) -> QPResult:
        """The cross-check path: the readable build() and a qpsolvers backend, the same post-checks."""
        if not (np.isfinite(q.sum()) and np.isfinite(jacobian.sum()) and np.isfinite(twist.sum())):
            return self.brake(dt)
        P, c, A, l, u = self.build(q, jacobian, twist, dt, cup_rot)
        if self.keep_problem:
            self.last_problem = (P, c, A.copy(), l.copy(), u.copy())
        try:
            dq = None if force_failure else self._solve_backend(P, c, A, l, u)
        except Exception:          # a solver that raises is a failed solve: brake, count, carry on
            dq = None
        if dq is None:
            return self._conclude(None, 0, t0, dt)
        return self._checked(np.array(dq, dtype=float), jacobian, t0, dt)

    def _checked(self, dq: np.ndarray, jacobian: np.ndarray, t0: float, dt: float) -> QPResult:
        """Post-checks in place on a solver's answer (compiled.finish: every row to 1e-4, the joint box,
        the exact speed norms), then the common end of the tick."""
        code, clamps = compiled.finish(self._A, self._l, self._u, jacobian, dq, self.v_cmd_max, self.w_cmd_max,
                                       1e-4)
        return self._conclude(dq if code == 0 else None, clamps, t0, dt)

    def _conclude(self, dq: np.ndarray | None, clamps: int, t0: float, dt: float,
                  count_failure: bool = True) -> QPResult:
        """Common end of a tick: timing and counters, then the command, or (no answer, or not finite) the
        counted safe fallback."""
        self._record(clamps, t0)
        if dq is None or not all_finite(dq):
            self.stats.failures += count_failure
            return self.brake(dt)
        self._dq_prev = dq
        return QPResult(dq=dq, ok=True, fallback=False)

    def _record(self, clamps: int, t0: float) -> None:
        """A tick's solve time and the post-checks' speed clamps."""
        self.stats.solve_us.append((time.perf_counter() - t0) * 1e6)
        self.stats.speed_clamps += clamps

    def _fuse(self) -> None:
        """Bind the fused compiled tick (control/compiled.py) to this QP's constants and buffers."""
        self._tick = compiled.qp_tick
        self._fused = compiled.FusedQP(*self._fast_consts, *self._fast_limits, *self._fast_band, self._Px, self._c,
                                       self._Ax, self._A, self._l, self._u, *self.osqp.compiled_state())
        # Load the fused tick from numba's cache now (~35 ms), not in the next tick: a NaN twist makes it return
        # NOT_FINITE before it writes anything (the problem, OSQP's state and dq_prev are untouched; a finite
        # twist here moves OSQP's warm start: test_osqp_path's tick-by-tick comparison with DAQP fails).
        code, _ = self._tick(np.zeros((6, self.n)), np.full(6, np.nan), np.zeros(self.n), self._dq_prev.copy(), 1e-3,
                             _EYE3, False, self._fused, np.empty(self.n), self.v_cmd_max, self.w_cmd_max)
        assert code == compiled.NOT_FINITE

    def _solve_fused(self, q, jacobian, twist, dt, cup_rot, t0) -> QPResult:
        """The fused tick: the same steps and numbers as the step-by-step OSQP path, one compiled call."""
        rot = _EYE3 if cup_rot is None else np.ascontiguousarray(cup_rot, dtype=float)
        dq = np.empty(self.n)
        code, clamps = self._tick(jacobian, np.asarray(twist, float), np.asarray(q, float), self._dq_prev, dt, rot,
                                  cup_rot is not None, self._fused, dq, self.v_cmd_max, self.w_cmd_max)
        return self._conclude_code(code, clamps, dq, t0, dt)

    def _conclude_code(self, code: int, clamps: int, dq: np.ndarray, t0: float, dt: float) -> QPResult:
        """The end of a fused tick by its code: the command on OK, else the fallback, counted as a failure
        unless the inputs were not finite (a NaN reading is the caller's, not the solver's)."""
        return self._conclude(dq if code == compiled.OK else None, clamps, t0, dt,
                              count_failure=code != compiled.NOT_FINITE)

    @property
    def dq_prev(self) -> np.ndarray:
        """The last command sent (the acceleration box is about it): read, do not write."""
        return self._dq_prev

    def fused(self) -> "compiled.FusedQP | None":
        """The fused tick's struct for a caller that runs ``compiled.qp_tick`` inside its own compiled call
        (scenarios.command: the joint command in one call), then hands the outcome to ``conclude_fused``; None
        until the first clean solve has bound it, on the dense path, and while tests read back problems."""
        return self._fused if self._tick is not None and self.fast and not self.keep_problem else None

    def conclude_fused(self, code: int, clamps: int, dq: np.ndarray, t0: float, dt: float) -> QPResult:
        """The end of ``solve`` for a ``qp_tick`` run inside another compiled call (``fused``): the same
        counters, the command or the counted fallback. ``t0``: when that call began."""
        self.stats.solves += 1
        return self._conclude_code(code, clamps, dq, t0, dt)

    def accept_fused(self, dq: np.ndarray, clamps: int, t0: float) -> None:
        """``conclude_fused`` for a command the fused call has checked (qp_tick's OK: finite, within every
        row): the counters and the last command, no result built."""
        self.stats.solves += 1
        self._record(clamps, t0)
        self._dq_prev = dq

    def _solve_backend(self, P, c, A, l, u) -> np.ndarray | None:
        """The dense problem through qpsolvers (``backend`` names the solver): the cross-check path."""
        import qpsolvers

        return qpsolvers.solve_qp(P, c, G=np.vstack([A, -A]), h=np.concatenate([u, -l]), solver=self.p.backend)

    def assemble(self, q: np.ndarray, jacobian: np.ndarray, twist: np.ndarray, dt: float,
                 cup_rot: np.ndarray | None) -> bool:
        """The compiled twin of build(): fills the OSQP data vectors (Px, c, Ax) and A, l, u in place.
        False if q, the Jacobian or the twist is not finite (nothing is filled then)."""
        w, p_const, k, q_home = self._fast_consts
        v_max, q_lo, q_hi, ddq, speed_rows = self._fast_limits
        x, spout, skew, s, gain = self._fast_band
        rot = _EYE3 if cup_rot is None else np.ascontiguousarray(cup_rot, dtype=float)
        return compiled.assemble(np.ascontiguousarray(jacobian, dtype=float), np.asarray(twist, float), w, p_const,
                                 k, q_home, np.asarray(q, float), self._dq_prev, dt, v_max, q_lo, q_hi, ddq,
                                 speed_rows, rot, cup_rot is not None, x, spout, skew, s, gain, self._Px, self._c,
                                 self._Ax, self._A, self._l, self._u)

    def brake(self, dt: float) -> QPResult:
        """The counted safe fallback: brake every joint towards zero at the acceleration limit (a failed solve,
        or a tick whose readings cannot be trusted)."""
        self.stats.fallbacks += 1
        step = self.ddq_max * dt
        dq = self._dq_prev - np.clip(self._dq_prev, -step, step)
        dq = np.where(np.isfinite(dq), dq, 0.0)
        self._dq_prev = dq
        return QPResult(dq=dq, ok=False, fallback=True)

    def rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The constraint rows (A, l, u) of the last tick built or solved, l <= A dq <= u (live buffers: read,
        do not keep)."""
        return self._A, self._l, self._u

    def reset(self, dq: np.ndarray | None = None) -> None:
        self._dq_prev = np.zeros(self.n) if dq is None else np.asarray(dq, float).copy()
