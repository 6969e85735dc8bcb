"""The 1 kHz tick's small stages as compiled code (numba); the QP's is control/compiled.py.

The compiled twins of readable definitions that are kept and used as the reference:
- ``estimate_wrench``: ``WrenchEstimator.estimate`` (control/admittance.py), F/T reading to the wrench at the lip;
- ``shift_to_grip``, ``admittance_step``, ``twist_at``: the push read about the grip (scenarios/learn.py
  ``read_push``) through ``Admittance.step``;
- ``shared_step``: ``SharedControl.step`` (scenarios/command.py) without the pour-tilt hold, after its hold
  twist's rotation error (``hold_rotation``, then ``rotation_log``: Pinocchio's log3 step by step, used where
  ``log3_agrees_with_pinocchio``).
- ``sense_tail`` and ``push_at_grip``: the sense stage after its observer (hand motion, payload, wrench) and
  the push read about the grip, each several of the twins above called in one call (a numba call from
  Python is ~1-3 us of argument conversion in the loop, most of what those small functions cost).
Tested equal to them bit for bit (tests/test_compiled_stages.py): the same operations in the same
order, and every dot and matrix-vector product through ``np.dot``, which numba hands to BLAS as numpy does
(a hand-written sum would round differently from OpenBLAS's fused multiply-adds and change every run in its
last bits). One file, no calls into other files' compiled functions: numba's disk cache checks only the
timestamp of the file a function is defined in (the same rule as control/compiled.py).

Why: in Python they were ~100 us of a ~310 us robot tick (`pour bench tick`, 0.4.6), almost all of it the
interpreter's overhead on 3- and 6-vectors.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# counts[] slots of the wrench estimator's integer state
BIAS_N, REJECTED = 0, 1


@njit(cache=True, error_model="numpy")
def _cross(a, b, out):
    """out = a x b (3-vectors), in the order of control.vec3.cross."""
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True, error_model="numpy")
def _norm(v) -> float:
    return math.sqrt(np.dot(v, v))


@njit(cache=True, error_model="numpy")
def estimate_wrench(raw, cup_rot, sensor_pos, lip_pos, mass, com, accel, gravity, spike_force, spike_torque,
                    bias_samples, bias, bias_sum, counts, last_good, out) -> None:
    """``WrenchEstimator.estimate`` into ``out`` (6,), its state (bias, bias_sum, counts, last_good) in place."""
    finite = True
    for i in range(6):
        if not np.isfinite(raw[i]):
            finite = False
    r = np.empty(6)
    if not finite or _norm(raw[:3]) > spike_force or _norm(raw[3:]) > spike_torque:
        counts[REJECTED] += 1
        r[:] = last_good
    else:
        r[:] = raw
        last_good[:] = raw
    # static load (WrenchEstimator.static_load): the sensor reads minus the load's wrench about it
    f_world = mass * gravity
    r_world = np.dot(cup_rot, com)
    moment = np.empty(3)
    _cross(r_world, f_world, moment)
    rot_t = cup_rot.T
    f_sensor = np.dot(rot_t, f_world)
    m_sensor = np.dot(rot_t, moment)
    corrected = np.empty(6)
    for i in range(3):
        corrected[i] = r[i] - (-f_sensor[i])
        corrected[3 + i] = r[3 + i] - (-m_sensor[i])
    if counts[BIAS_N] < bias_samples:
        for i in range(6):
            bias_sum[i] += corrected[i]
        counts[BIAS_N] += 1
        for i in range(6):
            bias[i] = bias_sum[i] / counts[BIAS_N]
        out[:] = 0.0
        return
    for i in range(6):
        corrected[i] = corrected[i] - bias[i]
    rot_f = np.dot(cup_rot, corrected[:3])
    rot_m = np.dot(cup_rot, corrected[3:])
    f_ext = np.empty(3)
    for i in range(3):
        f_ext[i] = mass * accel[i] - rot_f[i]
    arm = np.empty(3)
    for i in range(3):
        arm[i] = sensor_pos[i] - lip_pos[i]
    shift = np.empty(3)
    _cross(arm, f_ext, shift)
    for i in range(3):
        out[i] = f_ext[i]
        out[3 + i] = -rot_m[i] + shift[i]


@njit(cache=True, error_model="numpy")
def _deadband(v, width, out) -> None:
    n = _norm(v)
    if n > width:
        k = max(n - width, 0.0) / n
        for i in range(3):
            out[i] = v[i] * k
    else:
        out[:] = 0.0


@njit(cache=True, error_model="numpy")
def _saturate(v, limit) -> None:
    n = _norm(v)
    if n > limit:
        k = limit / n
        for i in range(3):
            v[i] = v[i] * k


@njit(cache=True, error_model="numpy")
def admittance_step(wrench, alpha, mass, damping, stiffness, springy, force_db, torque_db, max_lin, max_ang,
                    dt, filtered, twist, offset) -> float:
    """``Admittance.step`` (state: filtered, twist, offset, in place; the new twist in ``twist``). Returns the
    filtered force's norm (what the bump flag reads, in Python)."""
    for i in range(6):
        filtered[i] += alpha * (wrench[i] - filtered[i])
    w = np.empty(6)
    _deadband(filtered[:3], force_db, w[:3])
    _deadband(filtered[3:], torque_db, w[3:])
    force = _norm(filtered[:3])
    if springy:
        for i in range(6):
            w[i] = w[i] - stiffness[i] * offset[i]
    for i in range(6):
        twist[i] += dt / mass[i] * (w[i] - damping[i] * twist[i])
    _saturate(twist[:3], max_lin)
    _saturate(twist[3:], max_ang)
    if springy:
        for i in range(6):
            offset[i] += twist[i] * dt
    else:
        rest = True
        for i in range(6):
            if w[i] != 0.0 or not abs(twist[i]) < 1e-5:
                rest = False
        if rest:
            twist[:] = 0.0
    return force


@njit(cache=True, error_model="numpy")
def shift_to_grip(wrench_at_lip, sensor_pos, cup_rot, cup_com, lip_pos, wrench_out, grip_out) -> None:
    """The grip (sensor + R com) into ``grip_out`` and the lip's wrench about it (``shift_wrench``)."""
    rc = np.dot(cup_rot, cup_com)
    for i in range(3):
        grip_out[i] = sensor_pos[i] + rc[i]
    arm = np.empty(3)
    for i in range(3):
        arm[i] = lip_pos[i] - grip_out[i]
    shift = np.empty(3)
    _cross(arm, wrench_at_lip[:3], shift)
    for i in range(3):
        wrench_out[i] = wrench_at_lip[i]
        wrench_out[3 + i] = wrench_at_lip[3 + i] + shift[i]


@njit(cache=True, error_model="numpy")
def twist_at(twist, from_point, to_point, out) -> None:
    """``shift_twist``: the rigid-body twist seen at another point, v' = v + w x (p_to - p_from)."""
    arm = np.empty(3)
    for i in range(3):
        arm[i] = to_point[i] - from_point[i]
    turn = np.empty(3)
    _cross(twist[3:], arm, turn)
    for i in range(3):
        out[i] = twist[i] + turn[i]
        out[3 + i] = twist[3 + i]


@njit(cache=True, error_model="numpy")
def push_at_grip(wrench_at_lip, sensor_pos, cup_rot, cup_com, lip_pos, alpha, mass, damping, stiffness, springy,
                 force_db, torque_db, max_lin, max_ang, dt, filtered, twist, offset, about_lip, uh, uh_grip) -> float:
    """``LearnStage.read_push`` as one call: ``shift_to_grip``, ``admittance_step``, then (unless the push
    turns the cup about its lip) ``twist_at`` back to the lip, the same calls in the same order. The grip's
    twist into ``uh_grip``, the lip's into ``uh``; returns the filtered force's norm (the bump flag's)."""
    grip = np.empty(3)
    at_grip = np.empty(6)
    shift_to_grip(wrench_at_lip, sensor_pos, cup_rot, cup_com, lip_pos, at_grip, grip)
    force = admittance_step(at_grip, alpha, mass, damping, stiffness, springy, force_db, torque_db, max_lin,
                            max_ang, dt, filtered, twist, offset)
    uh_grip[:] = twist
    if about_lip:
        uh[:] = twist
    else:
        twist_at(uh_grip, grip, lip_pos, uh)
    return force


@njit(cache=True, error_model="numpy")
def _clip(x, lo, hi) -> float:
    """np.clip of one array element, special values included (checked against numpy 2.4 on every
    combination of +-inf, +-1, +-0 and NaN): a NaN anywhere gives NaN, and a tie keeps the bound
    (np.clip(-0.0, 0.0, 1.0) on an array is +0.0)."""
    if x != x or lo != lo or hi != hi:
        return math.nan
    m = x if x > lo else lo
    return m if m < hi else hi


@njit(cache=True, error_model="numpy")
def hold_rotation(tilt, home_rot, cup_rot, out) -> None:
    """``SharedControl``'s R_des R^T into ``out`` (3, 3), what log3 turns into the hold's rotation error:
    R_des = rpyToMatrix(tilt, 0, 0) home_rot. Pinocchio builds that rotation from its unit quaternion
    (cos(tilt/2), sin(tilt/2), 0, 0), 1 - 2 sin^2(tilt/2) on the diagonal, and so does this (the signs of
    its exact zeros aside, which add nothing to the products; and for a NaN tilt its first row stays
    (1, 0, 0) where Pinocchio's is NaN: log3 makes both a NaN error); both products through np.dot, as
    numpy's matmul hands them to BLAS (``agrees_with_numpy`` checks the two agree)."""
    w, x = math.cos(0.5 * tilt), math.sin(0.5 * tilt)
    tx = 2.0 * x
    txx, twx = tx * x, tx * w
    rx = np.zeros((3, 3))
    rx[0, 0] = 1.0
    rx[1, 1] = 1.0 - txx
    rx[2, 2] = 1.0 - txx
    rx[1, 2] = 0.0 - twx
    rx[2, 1] = 0.0 + twx
    out[:, :] = np.dot(np.dot(rx, home_rot), cup_rot.T)


@njit(cache=True, error_model="numpy")
def shared_step(plan_twist, uh, lip_pos, home_lip, rot_err, lin_gain, rot_gain, speed_max, firm_twist, hold_lip,
                lip_free, lip_band, step, ur) -> None:
    """``SharedControl.step`` with no pour-tilt hold, ``ur`` in place: yield_to_push(plan, u_h) + the hold twist
    (``rot_err`` = log3(R_des R^T), the two Pinocchio calls made before) [+ hold_lip_near], slew-limited."""
    target = np.empty(6)
    oppose = False
    for i in range(6):
        if plan_twist[i] * uh[i] < 0.0:
            oppose = True
    for i in range(6):                      # yield_to_push
        if oppose and plan_twist[i] * uh[i] < 0.0:
            r = abs(uh[i]) / firm_twist[i]
            firm = r if (r < 1.0 or r != r) else 1.0       # np.minimum(1, r): a NaN stays NaN
            target[i] = plan_twist[i] * (1.0 - firm)
        else:
            target[i] = plan_twist[i]
    v = np.empty(3)                          # hold_twist
    for i in range(3):
        v[i] = lin_gain * (home_lip[i] - lip_pos[i])
    n = _norm(v)
    if n > speed_max:
        k = speed_max / n
        for i in range(3):
            v[i] *= k
    for i in range(3):
        target[i] = target[i] + v[i]
    target[3] = target[3] + rot_gain * 0.0
    target[4] = target[4] + rot_gain * rot_err[1]
    target[5] = target[5] + rot_gain * rot_err[2]
    cancel_x = cancel_y = 0.0                # hold_lip_near's twist: only its x and y are ever non-zero
    if hold_lip:
        dx, dy = lip_pos[0] - home_lip[0], lip_pos[1] - home_lip[1]
        dist = math.hypot(dx, dy)
        if dist > lip_free:
            nx, ny = dx / dist, dy / dist
            outward = uh[0] * nx + uh[1] * ny
            if outward > 0.0:
                cancel = min(1.0, (dist - lip_free) / lip_band) * outward
                cancel_x, cancel_y = -cancel * nx, -cancel * ny
        # added as numpy adds the whole twist: + 0.0 too (it turns a -0.0 into +0.0)
        target[0] += cancel_x
        target[1] += cancel_y
        for i in range(2, 6):
            target[i] += 0.0
    for i in range(6):
        ur[i] = ur[i] + _clip(target[i] - ur[i], -step[i], step[i])


# Pinocchio's log3 constants: the machine epsilon and TaylorSeriesExpansion<double>::precision<2>() (eps^(1/3))
_EPS = float(np.finfo(np.float64).eps)
_LOG3_PREC = _EPS ** (1.0 / 3.0)


@njit(cache=True, error_model="numpy")
def _log3_near_pi(i0, val, r) -> tuple:
    """Pinocchio's internal::compute_theta_axis<i0> (log.hxx): the angle and unit axis read off column ``i0``
    of a rotation within ~3.5e-3 rad of a half turn."""
    i1, i2 = (i0 + 1) % 3, (i0 + 2) % 3
    axis = np.empty(3)
    s = math.sqrt(val + _EPS + _EPS * _EPS) * (1.0 if r[i2, i1] >= r[i1, i2] else -1.0)
    axis[i0] = s / 2.0
    axis[i1] = 1.0 / (2.0 * s) * (r[i1, i0] + r[i0, i1])
    axis[i2] = 1.0 / (2.0 * s) * (r[i2, i0] + r[i0, i2])
    w = 1.0 / (2.0 * s) * (r[i2, i1] - r[i1, i2])
    n = math.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
    angle = 2.0 * math.atan2(n, w)
    for k in range(3):
        axis[k] /= n
    return angle, axis


@njit(cache=True, error_model="numpy")
def rotation_log(rot, out) -> None:
    """``pin.log3(rot)`` into ``out`` (3,): Pinocchio 3's log3_impl step by step (log.hxx): the rotation
    renormalised (columns 0 and 1 scaled to unit length, column 2 = c0 x c1, then c0 = c1 x c2), its trace
    (summed as Eigen's unrolled reduction splits three terms, d0 + (d1 + d2): found by experiment, and what
    its redux_novec_unroller does), the angle by acos, by the
    expansion near 0 and pi, the axis from the antisymmetric part, or near a half turn from the largest
    diagonal's column. Only the branch Pinocchio selects is computed (it computes all and selects). Equal to
    it bit for bit where ``log3_agrees_with_pinocchio`` (tests/test_compiled_reference.py)."""
    r = np.empty((3, 3))
    for c in range(2):
        n = math.sqrt(rot[0, c] * rot[0, c] + rot[1, c] * rot[1, c] + rot[2, c] * rot[2, c])
        for i in range(3):
            r[i, c] = rot[i, c] / n
    r[0, 2] = r[1, 0] * r[2, 1] - r[2, 0] * r[1, 1]
    r[1, 2] = r[2, 0] * r[0, 1] - r[0, 0] * r[2, 1]
    r[2, 2] = r[0, 0] * r[1, 1] - r[1, 0] * r[0, 1]
    c0, c1, c2 = (r[1, 1] * r[2, 2] - r[2, 1] * r[1, 2], r[2, 1] * r[0, 2] - r[0, 1] * r[2, 2],
                  r[0, 1] * r[1, 2] - r[1, 1] * r[0, 2])
    r[0, 0], r[1, 0], r[2, 0] = c0, c1, c2
    tr = r[0, 0] + (r[1, 1] + r[2, 2])
    cos_value = (tr - 1.0) / 2.0
    if cos_value >= -1.0 + _LOG3_PREC:
        expansion = math.sqrt(2.0 * (1.0 - cos_value) + _EPS * _EPS)
        if tr <= 3.0 - _LOG3_PREC:
            theta = math.acos(cos_value) if tr >= -1.0 + _LOG3_PREC else math.pi - expansion
        else:
            theta = expansion
        a0, a1, a2 = 0.5 * (r[2, 1] - r[1, 2]), 0.5 * (r[0, 2] - r[2, 0]), 0.5 * (r[1, 0] - r[0, 1])
        if theta >= _LOG3_PREC:
            t = theta / math.sin(theta)
        else:
            n2 = a0 * a0 + a1 * a1 + a2 * a2
            t = 1.0 + n2 / 6.0 + n2 * n2 * 3.0 / 40.0
        out[0], out[1], out[2] = t * a0, t * a1, t * a2
        return
    v0, v1, v2 = 2.0 * r[0, 0] - tr + 1.0, 2.0 * r[1, 1] - tr + 1.0, 2.0 * r[2, 2] - tr + 1.0
    if v0 >= v1:
        k, val = (0, v0) if v0 >= v2 else (2, v2)
    else:
        k, val = (1, v1) if v1 >= v2 else (2, v2)
    angle, axis = _log3_near_pi(k, val, r)
    for i in range(3):
        out[i] = angle * axis[i]


# OverloadReflex's state arrays: state (float) and counts (int)
REFLEX_PEAK, REFLEX_CALM, REFLEX_STEADY = 0, 1, 2
REFLEX_ENGAGED, REFLEX_YIELDING, REFLEX_TRIGGERS, REFLEX_STEADY_RELEASES, REFLEX_BRAKED = 0, 1, 2, 3, 4


@njit(cache=True, error_model="numpy")
def reflex_update(share, trigger_share, release_share, steady_share, release_s, dt, state, counts) -> bool:
    """``OverloadReflex.update_reference`` on its arrays: the same comparisons in the same order (a NaN load
    leaves the peak, zeroes both timers and triggers nothing, as Python's max and comparisons do; an engaged
    reflex stays engaged through it)."""
    if share > state[REFLEX_PEAK]:
        state[REFLEX_PEAK] = share
    calm = state[REFLEX_CALM] + dt if share < release_share else 0.0
    steady = state[REFLEX_STEADY] + dt if share < steady_share else 0.0
    engaged, yielding = counts[REFLEX_ENGAGED] != 0, counts[REFLEX_YIELDING] != 0
    if not engaged:
        if share > (steady_share if yielding else trigger_share):
            engaged = True
            counts[REFLEX_TRIGGERS] += 1
            steady = 0.0
        elif yielding and calm >= release_s:
            yielding = False
    elif calm >= release_s:
        engaged = yielding = False
    elif steady >= release_s:
        engaged, yielding = False, True
        counts[REFLEX_STEADY_RELEASES] += 1
    state[REFLEX_CALM], state[REFLEX_STEADY] = calm, steady
    counts[REFLEX_ENGAGED], counts[REFLEX_YIELDING] = engaged, yielding
    counts[REFLEX_BRAKED] += engaged
    return engaged


@njit(cache=True, error_model="numpy")
def joint_load(jacobian, wrench, tau_max) -> float:
    """``OverloadReflex.load``: max_j |J^T w|_j / tau_max_j (a NaN propagates, as np.max's does)."""
    tau = np.dot(jacobian.T, wrench)
    out = abs(tau[0]) / tau_max[0]
    for j in range(1, tau.shape[0]):
        x = abs(tau[j]) / tau_max[j]
        if x > out or x != x:
            out = x
        if out != out:
            return out
    return out


@njit(cache=True, error_model="numpy")
def hand_motion(jacobian, dq, prev_twist, accel, dt, twist) -> None:
    """``SenseStage.step``'s measured twist J dq into ``twist`` and the hand's low-passed acceleration
    (``accel``, in place) from the last tick's twist."""
    twist[:] = np.dot(jacobian, dq)
    for i in range(3):
        a_raw = (twist[i] - prev_twist[i]) / dt
        accel[i] += 0.2 * (a_raw - accel[i])


@njit(cache=True, error_model="numpy")
def payload_com(cup_kg, cup_com, contents_kg, contents_com_z, com) -> float:
    """``SenseStage.payload``'s joint centre of mass of cup and contents into ``com``; returns the total mass."""
    total = cup_kg + contents_kg
    for i in range(3):
        c = contents_com_z if i == 2 else 0.0
        com[i] = (cup_kg * cup_com[i] + contents_kg * c) / total
    return total


@njit(cache=True, error_model="numpy")
def sense_tail(jacobian, dq, prev_twist, accel, dt, twist, raw, cup_rot, sensor_pos, lip_pos, cup_kg, cup_com,
               contents_kg, contents_com_z, gravity, spike_force, spike_torque, bias_samples, bias, bias_sum, counts,
               last_good, com, wrench) -> float:
    """``SenseStage.step`` after the observer as one call: ``hand_motion``, ``payload_com``, ``estimate_wrench``,
    the same calls in the same order (one argument conversion instead of three, no Payload in between).
    Returns the payload's mass; its centre of mass is left in ``com``, the wrench in ``wrench``."""
    hand_motion(jacobian, dq, prev_twist, accel, dt, twist)
    total = payload_com(cup_kg, cup_com, contents_kg, contents_com_z, com)
    estimate_wrench(raw, cup_rot, sensor_pos, lip_pos, total, com, accel, gravity, spike_force, spike_torque,
                    bias_samples, bias, bias_sum, counts, last_good, wrench)
    return total


@njit(cache=True, error_model="numpy")
def _blas_probe(rot, rot_f, v3, jac, v7, v6, mass, out, out_mm) -> None:
    """The products the twins take from BLAS, on one draw (see ``agrees_with_numpy``)."""
    out_mm[0] = np.dot(rot, rot)                       # hold_rotation's products: C @ C, then C @ (C)^T
    out_mm[1] = np.dot(np.dot(rot, rot), rot.T)
    out[0:3] = np.dot(rot, v3)
    out[3:6] = np.dot(rot.T, v3)
    out[6:12] = np.dot(jac, v7)
    out[12:19] = np.dot(jac.T, v6)
    out[19:26] = np.dot(mass, v7)
    out[26] = np.dot(v3, v3)
    out[27] = np.dot(v6[:3], v6[:3])
    out[28:31] = np.dot(rot_f, v3)


def blas_layout(a: np.ndarray) -> np.ndarray:
    """``a`` as float64 in the memory order numpy's matmul would hand BLAS for it: itself if it is C- or
    F-contiguous, else a copy in the order its strides follow (a row-ordered view of a 4x4 pose -> C, a
    transposed one -> F). np.dot in numba then takes the same BLAS routine as numpy (a column-ordered
    rotation copied to C order rounds differently: review of 0.4.7)."""
    a = np.asarray(a, dtype=np.float64)
    if a.flags.c_contiguous or a.flags.f_contiguous:
        return a
    return np.asfortranarray(a) if a.strides[0] < a.strides[1] else np.ascontiguousarray(a)


_AGREES: bool | None = None


def use_twins(compiled: bool | None) -> bool:
    """A stage's ``compiled`` setting: as given, or (None) on where the twins are exact (``agrees_with_numpy``)."""
    return agrees_with_numpy() if compiled is None else compiled


_LOG3_AGREES: bool | None = None


def log3_agrees_with_pinocchio(draws: int = 400) -> bool:
    """Whether ``rotation_log`` is this process's ``pin.log3`` bit for bit (its Eigen's summation order and the
    libm it calls), on fixed random rotations: arbitrary ones, ones within 1e-9-1e-1 rad of the identity and
    of a half turn, the identity, and rotations off orthonormal by 1e-9 (a product of rotations drifts by
    ~1e-16; this is far past it, so the renormalisation's rounding is exercised).
    Checked once per process; where it does not hold, the hold's error keeps Pinocchio's call."""
    global _LOG3_AGREES
    if _LOG3_AGREES is None:
        import pinocchio as pin
        rng = np.random.default_rng(20261224)
        out = np.empty(3)
        ok = True
        for k in range(draws):
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            angle = [rng.uniform(0.0, math.pi), 10.0 ** rng.uniform(-9, -1), math.pi - 10.0 ** rng.uniform(-9, -1),
                     0.0][k % 4]
            rot = pin.exp3(axis * angle) + (rng.normal(size=(3, 3)) * 1e-9 if k % 3 == 0 else 0.0)
            rotation_log(rot, out)
            ok &= pin.log3(rot).tobytes() == out.tobytes()
        _LOG3_AGREES = bool(ok)
    return _LOG3_AGREES


def agrees_with_numpy(draws: int = 50) -> bool:
    """Whether numba's np.dot (SciPy's OpenBLAS) rounds as numpy's matmul (numpy's OpenBLAS) on this machine:
    the twins are equal to their Python bit for bit only then. Two OpenBLAS builds pick their kernels for the
    CPU at run time and agree on this VM (an Intel Xeon, 2026-12-22), but nothing promises it elsewhere; where
    they do not, every stage keeps its readable Python (the default ``compiled`` is this). Checked once per
    process on fixed random draws laid out as the tick's are (a rotation viewed in a 4x4 pose)."""
    global _AGREES
    if _AGREES is None:
        rng = np.random.default_rng(20261222)
        out, out_mm = np.empty(31), np.empty((2, 3, 3))
        ok = True
        for _ in range(draws):
            pose = rng.normal(size=(4, 4))
            rot = pose[:3, :3]                         # strided, as Pinocchio's pose hands it over
            v3, v7, v6 = rng.normal(size=3), rng.normal(size=7), rng.normal(size=6)
            jac, mass = rng.normal(size=(6, 7)), rng.normal(size=(7, 7))
            rot_f = np.asfortranarray(pose[:3, :3])    # column-ordered, as Pinocchio's SE3.rotation
            _blas_probe(blas_layout(rot), blas_layout(rot_f), v3, jac, v7, v6, mass, out, out_mm)
            ref = np.concatenate([rot @ v3, rot.T @ v3, jac @ v7, jac.T @ v6, mass @ v7, [v3 @ v3, v6[:3] @ v6[:3]],
                                  rot_f @ v3])
            rot_c = np.ascontiguousarray(rot)
            ok &= bool(np.array_equal(out, ref) and np.array_equal(out_mm[0], rot_c @ rot_c)
                       and np.array_equal(out_mm[1], (rot_c @ rot_c) @ rot_c.T))
        _AGREES = ok
    return _AGREES
