"""The tick's last stages: shared control, then the joint command.

Shared control (``SharedControl``): the plan's twist yields to the person's push (control.shared_control),
the hold twist keeps the lip at its pour point and the cup in its pour plane, and the sum is slew-rate
limited: u_r. The joint command (``JointCommand``): u = u_r + u_h, shaped by the speed guard so the hand
stays under the collaborative speed limit even with the servos' give under a pull, then the whole-body QP
within every joint limit, the position reference q_ref and the feed-forward torque.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from control import compiled, compiled_stages
from control.robot_model import Kinematics, RobotModel
from control.shared_control import (FIRM_TWIST, LIP_BAND_M, LIP_FREE_M, hold_against_more, hold_lip_near,
                                    yield_to_push)
from control.speed_guard import SpeedGuard
from control.tracking import TrackingLog
from control.vec3 import all_finite, norm
from control.wbqp import WholeBodyQP
from planner.compiled_primitives import onset_knots, pack_plan
from scenarios.compiled_reference import reference_tick


@dataclass(frozen=True)
class HoldGains:
    """How the lip is pulled back to its pour point and the cup's roll/yaw to the pour plane, and the
    reference twist's slew limits (from RobotConfig)."""

    lin: float               # 1/s
    rot: float               # 1/s
    speed_max: float         # m/s
    slew_lin: float          # m/s^2
    slew_rot: float          # rad/s^2


class SharedControl:
    """u_r = slew(yield(plan twist, u_h) + hold twist [+ hold against a push past the pour tilt or carrying
    the lip off its pour point]). ``compiled`` (default where the twins are exact): without a pour-tilt hold,
    ``step`` runs control.compiled_stages's twin (equal bit for bit, tests/test_compiled_stages.py), and
    ``step_plan`` the plan's twist and all of that in one call where Pinocchio's log3 has its exact twin
    (scenarios/compiled_reference.py; tests/test_compiled_reference.py)."""

    def __init__(self, gains: HoldGains, home_lip: np.ndarray, home_rot: np.ndarray, dt: float,
                 compiled: bool | None = None) -> None:
        self._dt = dt
        self.gains = gains                     # (sets the slew's per-tick step too)
        # off: the readable Python below (the reference); None: on where the twins are exact (compiled_stages)
        self.compiled = compiled_stages.use_twins(compiled)
        self.home_lip = home_lip
        self.home_rot = np.ascontiguousarray(home_rot, dtype=float)    # (compiled_stages.hold_rotation's layout)
        self._rot = np.empty((3, 3))           # R_des R^T, filled by the compiled hold_rotation each tick
        self.ur = np.zeros(6)
        self._packed: tuple = (None, None, None, None)      # the last plan, packed (None: not covered), its knots

    @property
    def gains(self) -> HoldGains:
        return self._gains

    @gains.setter
    def gains(self, gains: HoldGains) -> None:
        """New gains, with the slew limits' per-tick step they give (both paths read it each tick)."""
        self._gains = gains
        self._step = np.array([gains.slew_lin] * 3 + [gains.slew_rot] * 3) * self._dt

    @property
    def fused(self) -> bool:
        """Whether ``step_plan`` may make its one call: the twins on and the log3 twin Pinocchio's bit for bit
        (checked once per process)."""
        return self.compiled and compiled_stages.log3_agrees_with_pinocchio()

    def step_plan(self, plan, t: float, cup_kg: float, uh: np.ndarray, kin: Kinematics, tilt: float,
                  pour_tilt: float | None = None, hold_lip: bool = False) -> np.ndarray:
        """``step(plan.twist(t, tilt, cup_kg), uh, kin, tilt, pour_tilt, hold_lip)``, in one compiled call
        where it can (``fused``, no pour-tilt hold, a plan planner.compiled_primitives covers: a Plan of one of
        the five primitives, not a subclass with its own twist). The three numbers go in as floats (the same
        values)."""
        if self.fused and pour_tilt is None:
            last, packed, fill, onset = self._packed
            if plan is not last:
                packed, (fill, onset) = pack_plan(plan), onset_knots(plan)
                self._packed = (plan, packed, fill, onset)
            if packed is not None:
                g = self.gains
                ur = self.ur.copy()
                reference_tick(packed, fill, onset, float(t), float(tilt), float(cup_kg), uh, kin.lip_pos,
                               kin.cup_rot, self.home_lip, self.home_rot, g.lin, g.rot, g.speed_max, FIRM_TWIST,
                               hold_lip, LIP_FREE_M, LIP_BAND_M, self._step, ur)
                self.ur = ur
                return ur
        return self.step(plan.twist(t, tilt, cup_kg), uh, kin, tilt, pour_tilt, hold_lip)

    def hold_twist(self, lip_pos: np.ndarray, cup_rot: np.ndarray, tilt: float) -> np.ndarray:
        """Pull the lip back to its pour point and the cup's roll/yaw back to the pour plane (tilt left free).
        The soft side of the QP's hard pour-plane band."""
        g = self.gains
        v = g.lin * (self.home_lip - lip_pos)
        n = norm(v)
        if n > g.speed_max:
            v *= g.speed_max / n
        r_des = pin.utils.rpyToMatrix(tilt, 0.0, 0.0) @ self.home_rot
        err = pin.log3(r_des @ cup_rot.T)
        err[0] = 0.0
        return np.concatenate([v, g.rot * err])

    def step(self, plan_twist: np.ndarray, uh: np.ndarray, kin: Kinematics, tilt: float,
             pour_tilt: float | None = None, hold_lip: bool = False) -> np.ndarray:
        """``pour_tilt``: the plan's pour tilt when a push to tilt further is held past it
        (control.shared_control.hold_against_more); None: every push is yielded to. ``hold_lip``: a push
        that carries the lip away from its pour point is held a few cm out (hold_lip_near)."""
        if self.compiled and pour_tilt is None:          # control.compiled_stages: the same numbers
            g = self.gains
            rot = self._rot
            compiled_stages.hold_rotation(float(tilt), self.home_rot, kin.cup_rot, rot)
            ur = self.ur.copy()
            compiled_stages.shared_step(np.asarray(plan_twist, float), uh, kin.lip_pos, self.home_lip,
                                        pin.log3(rot), g.lin, g.rot, g.speed_max, FIRM_TWIST,
                                        hold_lip, LIP_FREE_M, LIP_BAND_M, self._step, ur)
            self.ur = ur
            return self.ur
        target = yield_to_push(plan_twist, uh) + self.hold_twist(kin.lip_pos, kin.cup_rot, tilt)
        if pour_tilt is not None:
            target += hold_against_more(uh, tilt, pour_tilt)
        if hold_lip:
            target += hold_lip_near(uh, kin.lip_pos, self.home_lip)
        self.ur = self.ur + np.clip(target - self.ur, -self._step, self._step)
        return self.ur

    def reset(self) -> None:
        self.ur = np.zeros(6)          # a new array: the tick hands each u_r out as it is (never written again)


_NO_GIVE = np.zeros(6)          # the compiled guard's stand-in for "no last give" (has_last is False)


@dataclass(slots=True)
class JointCommandOut:
    dq_cmd: np.ndarray
    tau_ff: np.ndarray
    fallback: bool           # the QP failed and its safe fallback was sent


class JointCommand:
    """The speed guard and the whole-body QP: joint velocities within every limit, q_ref, feed-forward.
    ``compiled`` (default where the twins are exact): the steps around the QP run compiled_stages's twins,
    the guard's rare cases (a part over its limit) in Python; equal bit for bit (tests/test_compiled_stages.py)."""

    def __init__(self, model: RobotModel, qp: WholeBodyQP, speed_guard: SpeedGuard, tracking: TrackingLog,
                 home_q: np.ndarray, tracking_band_rad: float, dt: float, compiled: bool | None = None) -> None:
        self.model = model
        self.qp = qp
        self.speed_guard = speed_guard
        self.tracking = tracking
        self.band = tracking_band_rad
        self.dt = dt
        pos = qp.joint_limits[1]
        self._q_ref_lo, self._q_ref_hi = pos.lo_q, pos.hi_q     # the position limit's inner line (same arrays)
        self.q_ref = np.asarray(home_q, float).copy()
        self.dq_last = np.zeros(7)
        # off: step_reference, the readable Python (the reference); None: on where the twins are exact
        self.compiled = compiled_stages.use_twins(compiled)
        self._fused: compiled.FusedCommand | None = None    # command_tick's constants, once the QP's are bound

    def step(self, q: np.ndarray, dq: np.ndarray, kin: Kinematics, ur: np.ndarray, uh: np.ndarray,
             pushed: bool) -> JointCommandOut:
        q, dq = np.asarray(q, float), np.asarray(dq, float)
        fused = self._fused_command(kin) if self.compiled else None
        if fused is None:
            return self._step_by_step(q, dq, kin, ur, uh, pushed)
        guard, qp = self.speed_guard, self.qp
        last = guard.last_give
        reading, give, asked, realised = np.empty(6), np.empty(6), np.empty(6), np.empty(6)
        dq_cmd, q_ref, tau_ff = np.empty(7), self.q_ref.copy(), np.empty(7)
        t0 = time.perf_counter()
        # the Jacobian and the rotation as they are: the QP's loops read any layout, and np.dot hands BLAS
        # the same layout as the readable path's matmul
        stage, flags, code, clamps = compiled.command_tick(
            kin.jacobian, dq, q, ur, uh, self.dq_last, _NO_GIVE if last is None else last, last is not None,
            qp.dq_prev, kin.cup_rot, True, kin.mass, fused, reading, give, asked, dq_cmd, realised, q_ref, tau_ff)
        if stage == compiled.BLIND:
            return self.blind()
        guard.keep_give(reading if flags & 1 else None)
        if stage == compiled.GUARD_TARGET:                # the guard shapes u first (nothing else ran)
            res = qp.solve(q, kin.jacobian, guard.target(asked, give), self.dt, cup_rot=kin.cup_rot)
            return self._after_qp(q, dq, kin, res, give, asked, pushed)
        if stage != compiled.SENT:        # GUARD_LIMIT: the answer slowed by the guard; QP_FAILED: the brake
            return self._after_qp(q, dq, kin, qp.conclude_fused(code, clamps, dq_cmd, t0, self.dt), give, asked,
                                  pushed)
        qp.accept_fused(dq_cmd, clamps, t0)
        if not pushed:
            self.tracking.commanded(asked, realised)
        self.q_ref = q_ref
        self.dq_last = dq_cmd
        return JointCommandOut(dq_cmd, tau_ff, False)

    def _step_by_step(self, q: np.ndarray, dq: np.ndarray, kin: Kinematics, ur: np.ndarray, uh: np.ndarray,
                      pushed: bool) -> JointCommandOut:
        """``step`` one compiled piece at a time (before the QP's first clean solve has fused it, or without
        M(q) in ``kin``), or the readable reference (``compiled`` off)."""
        if not all_finite(q):
            return self.blind()
        if not self.compiled:
            return self.step_reference(q, dq, kin, ur, uh, pushed)
        jac, guard = kin.jacobian, self.speed_guard
        reading, give, asked = np.empty(6), np.empty(6), np.empty(6)
        last = guard.last_give
        flags = compiled.command_pre(jac, dq, self.dq_last, _NO_GIVE if last is None else last, last is not None,
                                     ur, uh, guard.v_max, guard.w_max, reading, give, asked)
        guard.keep_give(reading if flags & 1 else None)
        u = asked if flags & 2 else guard.target(asked, give)
        out = self._after_qp(q, dq, kin, self.qp.solve(q, jac, u, self.dt, cup_rot=kin.cup_rot), give, asked,
                             pushed)
        # bound in the tick the QP fused in (a paced run's start-up tick): the struct's constructor is compiled
        # on its first call (~0.2 s, numba caches no structref constructor) and command_tick is loaded from
        # numba's cache, neither of which the next tick may wait for
        self._fused_command(kin)
        return out

    def _fused_command(self, kin: Kinematics) -> "compiled.FusedCommand | None":
        """The joint command's constants for ``compiled.command_tick``, bound once the QP's fused tick is
        (``WholeBodyQP.fused``); None before that, for a ``kin`` without M(q), and while the QP's problems are
        read back. Binding also loads command_tick from numba's cache for this tick's array layouts (~35-80 ms,
        the QP's ``_fuse`` does the same): a NaN q returns BLIND before it writes anything."""
        if kin.mass is None:
            return None
        if self._fused is None:
            qp_struct = self.qp.fused()
            if qp_struct is None:
                return None
            pos, guard = self.qp.joint_limits[1], self.speed_guard
            self._fused = compiled.FusedCommand(qp_struct, guard.v_max, guard.w_max, self.qp.v_cmd_max,
                                                self.qp.w_cmd_max, self.dt, self.band, pos.lo_q, pos.hi_q,
                                                np.asarray(self.model.tau_max, float))
            v6, v7 = np.zeros(6), np.zeros(7)
            stage = compiled.command_tick(kin.jacobian, v7, np.full(7, np.nan), v6, v6, v7, _NO_GIVE, False, v7,
                                          kin.cup_rot, True, kin.mass, self._fused, v6.copy(), v6.copy(), v6.copy(),
                                          v7.copy(), v6.copy(), v7.copy(), v7.copy())[0]
            assert stage == compiled.BLIND
        elif self.qp.keep_problem:             # a test reads back the QP's problems: the step-by-step path
            return None
        return self._fused

    def _after_qp(self, q: np.ndarray, dq: np.ndarray, kin: Kinematics, res, give: np.ndarray, asked: np.ndarray,
                  pushed: bool) -> JointCommandOut:
        """The joint command from the QP's result on: the guard's limit on the answer, the tracking log,
        q_ref and the feed-forward (JointCommand.step_reference's lines, compiled where they are common)."""
        jac, guard = kin.jacobian, self.speed_guard
        dq_cmd = res.dq
        realised = np.empty(6)
        if not res.fallback:               # the give must not carry the hand too fast
            if not compiled.command_within(jac, dq_cmd, give, guard.v_max, guard.w_max, realised):
                dq_cmd = guard.limit(res.dq, jac, dq, self.dq_last, self.qp.rows(), give)
                if dq_cmd is not res.dq:
                    self.qp.reset(dq_cmd)
                    realised = jac @ dq_cmd
        if not res.fallback and not pushed:
            self.tracking.commanded(asked, realised)
        q_ref, tau_ff = self.q_ref.copy(), np.empty(7)
        mass = kin.mass if kin.mass is not None else compiled_stages.blas_layout(self.model.mass_matrix(q))
        compiled.command_post(q, dq_cmd, self.dq_last, self.dt, self.band, self._q_ref_lo, self._q_ref_hi, mass,
                              self.model.tau_max, q_ref, tau_ff)
        self.q_ref = q_ref
        self.dq_last = dq_cmd
        return JointCommandOut(dq_cmd, tau_ff, res.fallback)

    def step_reference(self, q: np.ndarray, dq: np.ndarray, kin: Kinematics, ur: np.ndarray, uh: np.ndarray,
                       pushed: bool) -> JointCommandOut:
        """The readable definition of ``step`` (same state, same numbers)."""
        give = self.speed_guard.give(kin.jacobian, dq, self.dq_last)     # the servos' give under a pull
        asked = ur + uh
        u = self.speed_guard.target(asked, give)
        res = self.qp.solve(q, kin.jacobian, u, self.dt, cup_rot=kin.cup_rot)
        dq_cmd = res.dq
        if not res.fallback:               # the give must not carry the hand too fast
            dq_cmd = self.speed_guard.limit(res.dq, kin.jacobian, dq, self.dq_last, self.qp.rows(), give)
            if dq_cmd is not res.dq:
                self.qp.reset(dq_cmd)      # the next tick's acceleration box is about what was sent
        if not res.fallback and not pushed:            # free motion: log how well the twist is realised
            self.tracking.commanded(asked, kin.jacobian @ dq_cmd)   # against the unshaped target
        # q_ref follows the measured q within a band (a push is yielded to, not fought) but never leaves the
        # position limit's inner line: otherwise a sustained push drags q_ref, and the joint with it, past
        # the limit a band at a time (measured: 25 N down for 6 s took joint 4 0.18 mrad past its URDF limit).
        self.q_ref = np.clip(np.clip(self.q_ref + dq_cmd * self.dt, q - self.band, q + self.band), self._q_ref_lo,
                             self._q_ref_hi)
        tau_ff = self.model.feedforward_torque(q, (dq_cmd - self.dq_last) / self.dt)
        self.dq_last = dq_cmd
        return JointCommandOut(dq_cmd, tau_ff, res.fallback)

    def blind(self) -> JointCommandOut:
        """A tick with no usable joint reading (a NaN or infinity in q or dq): the QP's counted brake at the
        acceleration limit, q_ref held, no feed-forward, the speed guard started afresh. Without it, np.clip
        carried a NaN q into q_ref for good and M(q) into the torque (review of 0.4.7)."""
        res = self.qp.brake(self.dt)
        self.speed_guard.reset()
        self.dq_last = res.dq
        return JointCommandOut(res.dq, np.zeros(7), True)

    def reset(self, q: np.ndarray | None = None) -> None:
        """Start the motion state afresh (at ``q``, if given): QP, speed guard, last command."""
        self.qp.reset()
        self.speed_guard.reset()
        self.dq_last = np.zeros(7)
        if q is not None:
            self.q_ref = np.asarray(q, float).copy()
