"""The arm's forward kinematics as one compiled call, rounding as Pinocchio's does.

The tick needs the cup and lip frames' poses and the lip's LOCAL_WORLD_ALIGNED Jacobian. From Python that is
four Pinocchio calls (computeJointJacobians, two updateFramePlacement, getFrameJacobian), each paying its
binding and the copy of what it returns; here it is one numba call that computes the same numbers the same
way: for a serial chain of revolute-z joints (the Panda's seven) Pinocchio's steps are

- the joint's transform: the placement P times Rz(q): column 0 = cos(q) P_0 + sin(q) P_1, column 2 = P_2,
  column 1 = column 2 x column 0 (Pinocchio's ``TransformRevoluteTpl::se3action``), translation P's;
- the chain: oM_i = oM_{i-1} liM_i, the frames: oM_f = oM_7 fM; each 3x3 product and matrix-vector product
  as Eigen rounds it in this build: rows 0 and 1 of a column as one SSE pair, summed left to right
  ((a0 b0 + a1 b1) + a2 b2), row 2 by Eigen's scalar reduction (a0 b0 + (a1 b1 + a2 b2));
- a joint's world Jacobian column: angular = oM_i's z column, linear = its translation x that column;
- LOCAL_WORLD_ALIGNED at the lip: linear - lip position x angular.

That rounding is this Pinocchio build's, found by experiment, so ``agrees_with_pinocchio`` checks it on
random configurations before ``RobotModel`` uses the call (else Pinocchio's four calls, as before)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _dot3(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float, row: int) -> float:
    """One coefficient of a 3x3 product as this build of Eigen sums it (see the module's docstring)."""
    p0, p1, p2 = a0 * b0, a1 * b1, a2 * b2
    return (p0 + p1) + p2 if row < 2 else p0 + (p1 + p2)


@njit(cache=True)
def _compose(r1: np.ndarray, t1: np.ndarray, r2: np.ndarray, t2: np.ndarray, r: np.ndarray, t: np.ndarray) -> None:
    """(r, t) = (r1, t1) * (r2, t2): r = r1 r2, t = t1 + r1 t2 (outputs distinct from the inputs)."""
    for i in range(3):
        for j in range(3):
            r[i, j] = _dot3(r1[i, 0], r1[i, 1], r1[i, 2], r2[0, j], r2[1, j], r2[2, j], i)
        t[i] = t1[i] + _dot3(r1[i, 0], r1[i, 1], r1[i, 2], t2[0], t2[1], t2[2], i)


@njit(cache=True)
def serial_rz_kinematics(q: np.ndarray, joints: np.ndarray, frames: np.ndarray, cup_pose: np.ndarray,
                         lip_pose: np.ndarray, cup_rot: np.ndarray, jacobian: np.ndarray) -> None:
    """Fill ``cup_pose`` and ``lip_pose`` (4x4 homogeneous, world), ``cup_rot`` (the cup's rotation, C order)
    and ``jacobian`` (6x7, the lip's, LOCAL_WORLD_ALIGNED: [linear; angular]) at ``q``. ``joints``: (n, 3, 4)
    each joint's placement in its parent ([rotation | translation]); ``frames``: (2, 3, 4) the cup's and the
    lip's placements in the last joint's frame."""
    n = q.shape[0]
    rot, pos = np.empty((3, 3)), np.empty(3)
    local, nxt_rot, nxt_pos = np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    world = np.empty((6, n))
    for i in range(n):
        s, c = math.sin(q[i]), math.cos(q[i])
        p = joints[i]
        for k in range(3):
            local[k, 0] = c * p[k, 0] + s * p[k, 1]
            local[k, 2] = p[k, 2]
        local[0, 1] = local[1, 2] * local[2, 0] - local[2, 2] * local[1, 0]
        local[1, 1] = local[2, 2] * local[0, 0] - local[0, 2] * local[2, 0]
        local[2, 1] = local[0, 2] * local[1, 0] - local[1, 2] * local[0, 0]
        if i == 0:
            rot[:, :] = local
            for k in range(3):
                pos[k] = p[k, 3]
        else:
            _compose(rot, pos, local, p[:, 3], nxt_rot, nxt_pos)
            rot[:, :] = nxt_rot
            pos[:] = nxt_pos
        for k in range(3):
            world[3 + k, i] = rot[k, 2]
        world[0, i] = pos[1] * rot[2, 2] - pos[2] * rot[1, 2]
        world[1, i] = pos[2] * rot[0, 2] - pos[0] * rot[2, 2]
        world[2, i] = pos[0] * rot[1, 2] - pos[1] * rot[0, 2]
    for f, pose in ((0, cup_pose), (1, lip_pose)):
        _compose(rot, pos, frames[f, :, :3], frames[f, :, 3], nxt_rot, nxt_pos)
        for k in range(3):
            for j in range(3):
                pose[k, j] = nxt_rot[k, j]
            pose[k, 3] = nxt_pos[k]
            pose[3, k] = 0.0
        pose[3, 3] = 1.0
    for k in range(3):
        for j in range(3):
            cup_rot[k, j] = cup_pose[k, j]
    lx, ly, lz = lip_pose[0, 3], lip_pose[1, 3], lip_pose[2, 3]
    for i in range(n):
        wx, wy, wz = world[3, i], world[4, i], world[5, i]
        jacobian[0, i] = world[0, i] - (ly * wz - lz * wy)
        jacobian[1, i] = world[1, i] - (lz * wx - lx * wz)
        jacobian[2, i] = world[2, i] - (lx * wy - ly * wx)
        jacobian[3, i], jacobian[4, i], jacobian[5, i] = wx, wy, wz


@njit(cache=True)
def plausible_readings(q: np.ndarray, dq: np.ndarray, dq_bound: float) -> bool:
    """Every joint position finite and every joint speed a number no larger than ``dq_bound`` in magnitude
    (control.vec3's ``all_finite(q) and all_within(dq, dq_bound)``: a NaN speed is not)."""
    for i in range(q.shape[0]):
        if not math.isfinite(q[i]):
            return False
    for i in range(dq.shape[0]):
        if not dq_bound >= abs(dq[i]):
            return False
    return True


@njit(cache=True)
def checked_serial_rz_kinematics(q: np.ndarray, dq: np.ndarray, dq_bound: float, joints: np.ndarray,
                                 frames: np.ndarray, cup_pose: np.ndarray, lip_pose: np.ndarray,
                                 cup_rot: np.ndarray, jacobian: np.ndarray) -> bool:
    """``serial_rz_kinematics`` for readings that are ``plausible_readings``; False, with nothing written,
    for any other (the two checks and the kinematics in one call: ~2 us of the tick's Python)."""
    if not plausible_readings(q, dq, dq_bound):
        return False
    serial_rz_kinematics(q, joints, frames, cup_pose, lip_pose, cup_rot, jacobian)
    return True
