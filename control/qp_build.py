"""The whole-body QP's per-tick assembly, compiled with numba (the 1 kHz hot path).

``WholeBodyQP.build`` (tasks and limits as small classes, ``control/tasks.py``, ``control/limits.py``)
is the readable definition; this module computes the same numbers in one compiled call and writes the
OSQP data vectors directly (upper triangle of P and the fixed sparsity of A, both in CSC order), which
removes ~20 us of numpy call overhead per tick. ``tests/test_wbqp.py`` checks it against ``build`` to
1e-12 on random configurations, with and without the pour-plane band.
"""

from __future__ import annotations

import numpy as np

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is a dependency; without it WholeBodyQP uses build()
    njit = None

INACTIVE = 1e30


def _assemble(J, twist, w_task, p_const, posture_k, q_home, q, dq_prev, dt, v_max, q_lo, q_hi, ddq,
              speed_rows, cup_rot, has_band, tilt_axis, spout, minus_skew_x, band_sin, band_gain,
              Px, c, Ax, A, l, u) -> None:
    """Fill Px (upper triangle of P, CSC), c, Ax (A's data, CSC), A (dense, for the post-checks), l, u."""
    n = J.shape[1]
    m = A.shape[0]
    # Twist task H = J^T W J, g = -J^T W twist; posture and damping: constant H, g = k (q - q_home).
    k = 0
    for j in range(n):
        for i in range(j + 1):
            s = p_const[i, j]
            for r in range(6):
                s += J[r, i] * w_task[r] * J[r, j]
            Px[k] = s
            k += 1
        g = posture_k * (q[j] - q_home[j])
        for r in range(6):
            g -= J[r, j] * w_task[r] * twist[r]
        c[j] = g
    # Joint box: velocity limit, braking-distance position damper, acceleration box (wins on a clash).
    for j in range(n):
        adt = ddq[j] * dt
        up = max(q_hi[j] - q[j], 0.0)
        down = max(q[j] - q_lo[j], 0.0)
        hi = min(v_max[j], np.sqrt(adt * adt + 2.0 * ddq[j] * up) - adt)
        lo = max(-v_max[j], adt - np.sqrt(adt * adt + 2.0 * ddq[j] * down))
        alo, ahi = dq_prev[j] - adt, dq_prev[j] + adt
        lo2, hi2 = max(lo, alo), min(hi, ahi)
        if lo2 > hi2:
            pick = min(max(min(max(dq_prev[j], lo), hi), alo), ahi)
            lo2 = pick
            hi2 = pick
        l[j], u[j] = lo2, hi2
    # Task-space rows: the speed polytopes (constant rows on the twist), then the pour-plane band.
    n_speed = speed_rows.shape[0]
    for i in range(n_speed):
        for j in range(n):
            s = 0.0
            for r in range(6):
                s += speed_rows[i, r] * J[r, j]
            A[n + i, j] = s
    for b in range(2):
        row = n + n_speed + b
        if has_band:
            # Column b of cup_rot @ [e_z, spout]: the cup axis (b = 0) or the spout (b = 1) in the world.
            d = np.zeros(3)
            for a in range(3):
                d[a] = cup_rot[a, 2] if b == 0 else (cup_rot[a, 0] * spout[0] + cup_rot[a, 1] * spout[1]
                                                     + cup_rot[a, 2] * spout[2])
            lean = tilt_axis[0] * d[0] + tilt_axis[1] * d[1] + tilt_axis[2] * d[2]
            mrow = np.zeros(3)
            for a in range(3):
                mrow[a] = minus_skew_x[a, 0] * d[0] + minus_skew_x[a, 1] * d[1] + minus_skew_x[a, 2] * d[2]
            for j in range(n):
                A[row, j] = mrow[0] * J[3, j] + mrow[1] * J[4, j] + mrow[2] * J[5, j]
            l[row] = min(-band_gain * (band_sin + lean), 0.0)
            u[row] = max(band_gain * (band_sin - lean), 0.0)
        else:
            for j in range(n):
                A[row, j] = 0.0
            l[row], u[row] = -INACTIVE, INACTIVE
    # A's data in CSC order: column j holds its identity entry, then the dense task-space rows.
    k = 0
    for j in range(n):
        Ax[k] = 1.0
        k += 1
        for i in range(n, m):
            Ax[k] = A[i, j]
            k += 1


def _check(A, l, u, dq, tol) -> bool:
    """Every row of l <= A dq <= u holds to ``tol``."""
    for i in range(A.shape[0]):
        s = 0.0
        for j in range(A.shape[1]):
            s += A[i, j] * dq[j]
        if s < l[i] - tol or s > u[i] + tol:
            return False
    return True


assemble = njit(cache=True)(_assemble) if njit is not None else None
rows_hold = njit(cache=True)(_check) if njit is not None else None
