"""Everything the 1 kHz QP tick runs as compiled code (numba), in one file.

Why one file: numba caches compiled code on disk and checks only the timestamp of the file a function
is defined in, while a compiled function inlines the compiled functions it calls. Spread over files,
an edit to a callee would leave its callers' stale machine code in the cache; here any edit recompiles
the lot.

- ``assemble``: the QP's numbers for this tick, the compiled twin of ``WholeBodyQP.build`` (tasks and
  limits as small classes, ``control/tasks.py``, ``control/limits.py``, the readable definition;
  tested equal to 1e-12), written straight into OSQP's data vectors (upper triangle of P and the fixed
  sparsity of A, both in CSC order).
- ``refine``: the exact solution on an active set, kept only if it passes the KKT check.
- ``finish``: post-checks of a solution (rows, joint box, exact end-effector speed norms).
- ``osqp_tick`` / ``osqp_resume``: OSQP's C API, called through the functions' addresses (``call_c``).
- ``hot_solve``: the hot-started OSQP solve of ``control/osqp_path.py``.
- ``qp_tick``: all of it fused, one call from Python per tick.
- ``command_pre`` / ``command_within`` / ``command_post``: the joint command's steps around the QP
  (scenarios/command.py), and ``command_tick``: those and ``qp_tick`` fused, the joint command's one call.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.experimental import structref
from numba.extending import intrinsic

INACTIVE = 1e30


@njit(cache=True)
def assemble(J, twist, w_task, p_const, posture_k, q_home, q, dq_prev, dt, v_max, q_lo, q_hi, ddq,
              speed_rows, cup_rot, has_band, tilt_axis, spout, minus_skew_x, band_sin, band_gain,
              Px, c, Ax, A, l, u) -> bool:
    """Fill Px (upper triangle of P, CSC), c, Ax (A's data, CSC), A (dense, for the post-checks), l, u.
    Returns False (and fills nothing) if q, J or the twist holds a NaN or an infinity."""
    n = J.shape[1]
    m = A.shape[0]
    total = 0.0
    for j in range(n):
        total += q[j]
        for r in range(6):
            total += J[r, j]
    for r in range(6):
        total += twist[r]
    if not np.isfinite(total):
        return False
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
    return True


@njit(cache=True)
def _dense_upper(Px, n, P) -> None:
    """P (n x n, symmetric) from its upper triangle in CSC order."""
    k = 0
    for j in range(n):
        for i in range(j + 1):
            P[i, j] = Px[k]
            P[j, i] = Px[k]
            k += 1


@njit(cache=True)
def _solve_dense(K, rhs, k) -> bool:
    """Solve the leading k x k block of K x = rhs in place (Gaussian elimination, partial pivoting).
    False if a pivot is below 1e-12 of the largest entry (singular: a degenerate active set)."""
    big = 0.0
    for i in range(k):
        for j in range(k):
            big = max(big, abs(K[i, j]))
    if big == 0.0:
        return False
    for col in range(k):
        piv = col
        for r in range(col + 1, k):
            if abs(K[r, col]) > abs(K[piv, col]):
                piv = r
        if abs(K[piv, col]) <= 1e-12 * big:
            return False
        if piv != col:
            for j in range(k):
                K[col, j], K[piv, j] = K[piv, j], K[col, j]
            rhs[col], rhs[piv] = rhs[piv], rhs[col]
        for r in range(col + 1, k):
            f = K[r, col] / K[col, col]
            if f != 0.0:
                for j in range(col, k):
                    K[r, j] -= f * K[col, j]
                rhs[r] -= f * rhs[col]
    for col in range(k - 1, -1, -1):
        s = rhs[col]
        for j in range(col + 1, k):
            s -= K[col, j] * rhs[j]
        rhs[col] = s / K[col, col]
    return True


EMPTY_SET, SET_OF_MULTIPLIERS, SET_OF_ADMM_ITERATE = 0, 1, 2


@njit(cache=True)
def _solve_on_set(P, c, A, l, u, active, side, k, K, rhs) -> bool:
    """The equality-constrained QP on the k rows ``active`` (each at the bound ``side`` names):
    [P A_S'; A_S 0][x; y_S] = [-c; b_S], solved densely into rhs (x first, then y_S)."""
    n = c.shape[0]
    size = n + k
    for i in range(size):
        for j in range(size):
            K[i, j] = 0.0
    for i in range(n):
        for j in range(n):
            K[i, j] = P[i, j]
        rhs[i] = -c[i]
    for a in range(k):
        row = active[a]
        for j in range(n):
            K[n + a, j] = A[row, j]
            K[j, n + a] = A[row, j]
        rhs[n + a] = l[row] if side[a] <= 0.0 else u[row]
    return _solve_dense(K, rhs, size)


@njit(cache=True)
def refine(Px, c, A, l, u, x_admm, y_admm, x_out, y_out, mode, feas_tol, dual_tol, max_swaps) -> bool:
    """Exact solution on an active set, accepted only if it satisfies the QP's KKT conditions.

    Rows with l_i = u_i are always in the set. ``mode`` picks the rest: EMPTY_SET (the unconstrained
    optimum), SET_OF_MULTIPLIERS (rows where ``y_admm`` is nonzero, on the side of its sign: the last
    tick's exact set, a hot start), SET_OF_ADMM_ITERATE (read off an ADMM iterate the way OSQP's own
    polishing does: at the lower bound if A_i x - l_i < -y_i, at the upper if u_i - A_i x < y_i). The
    equality-constrained QP on the set is solved densely; the result is accepted iff every row holds to
    ``feas_tol`` and every multiplier has the sign of its bound (to ``dual_tol``): then it is the QP's
    optimum (KKT, complementarity by construction), exact to round-off. If not, up to ``max_swaps``
    corrections are tried, each re-checked the same way: drop the row whose multiplier is most wrong,
    else add the most violated row, or at a vertex (n rows) trade it for the row whose multiplier is
    smallest (the set changes by one row: a neighbouring vertex). Writes x_out, y_out (zero off the
    set) only when accepted."""
    m = A.shape[0]
    n = c.shape[0]
    active = np.zeros(m, np.int64)       # row index of each active constraint
    side = np.zeros(m, np.float64)       # +1 upper, -1 lower, 0 equality
    k = 0
    for i in range(m):
        if l[i] <= -0.1 * INACTIVE and u[i] >= 0.1 * INACTIVE:     # a switched-off row (band inactive)
            continue
        if l[i] == u[i]:
            active[k], side[k] = i, 0.0
            k += 1
        elif mode == SET_OF_MULTIPLIERS:
            if y_admm[i] != 0.0:
                active[k], side[k] = i, 1.0 if y_admm[i] > 0.0 else -1.0
                k += 1
        elif mode == SET_OF_ADMM_ITERATE:
            ax = 0.0
            for j in range(n):
                ax += A[i, j] * x_admm[j]
            if ax - l[i] < -y_admm[i]:
                active[k], side[k] = i, -1.0
                k += 1
            elif u[i] - ax < y_admm[i]:
                active[k], side[k] = i, 1.0
                k += 1
    if k > n:
        return False                     # more active rows than variables: leave it to ADMM
    P = np.empty((n, n))
    _dense_upper(Px, n, P)
    K = np.zeros((2 * n, 2 * n))
    rhs = np.zeros(2 * n)
    for attempt in range(max_swaps + 1):
        if not _solve_on_set(P, c, A, l, u, active, side, k, K, rhs):
            return False
        # Dual feasibility: the worst wrong-signed multiplier, if any.
        worst, worst_at = dual_tol, -1
        for a in range(k):
            wrong = -side[a] * rhs[n + a]          # > 0 when the multiplier points the wrong way
            if side[a] != 0.0 and wrong > worst:
                worst, worst_at = wrong, a
        if worst_at >= 0:
            active[worst_at], side[worst_at] = active[k - 1], side[k - 1]
            k -= 1
            continue
        # Primal feasibility: the most violated row, if any.
        worst, worst_at, worst_side = feas_tol, -1, 0.0
        for i in range(m):
            ax = 0.0
            for j in range(n):
                ax += A[i, j] * rhs[j]
            if l[i] - ax > worst:
                worst, worst_at, worst_side = l[i] - ax, i, -1.0
            if ax - u[i] > worst:
                worst, worst_at, worst_side = ax - u[i], i, 1.0
        if worst_at < 0:
            for j in range(n):
                x_out[j] = rhs[j]
            for i in range(m):
                y_out[i] = 0.0
            for a in range(k):
                y_out[active[a]] = rhs[n + a]
            return True
        if k == n:
            # A vertex already: trade the violated row for the active one that binds least.
            weakest, weakest_at = np.inf, -1
            for a in range(k):
                if side[a] != 0.0 and abs(rhs[n + a]) < weakest:
                    weakest, weakest_at = abs(rhs[n + a]), a
            if weakest_at < 0:
                return False
            active[weakest_at], side[weakest_at] = worst_at, worst_side
            continue
        active[k], side[k] = worst_at, worst_side
        k += 1
    return False


@njit(cache=True)
def finish(A, l, u, J, dq, v_max, w_max, tol):
    """Post-checks of a solution, in place on dq: every row of l <= A dq <= u to ``tol`` (else code 1);
    clip into the joint box; exact end-effector speed norms, scaled down if the polytope let a hair
    through (the speed limit is for people and wins over the box). Returns (code, speed clamps)."""
    n = dq.shape[0]
    for i in range(A.shape[0]):
        s = 0.0
        for j in range(n):
            s += A[i, j] * dq[j]
        if s < l[i] - tol or s > u[i] + tol:
            return 1, 0
    for j in range(n):
        dq[j] = min(max(dq[j], l[j]), u[j])
    clamps = 0
    for part in range(2):
        limit = v_max if part == 0 else w_max
        for attempt in range(2):
            sq = 0.0
            for r in range(3 * part, 3 * part + 3):
                v = 0.0
                for j in range(n):
                    v += J[r, j] * dq[j]
                sq += v * v
            speed = np.sqrt(sq)
            if speed <= limit:
                break
            if attempt == 0:
                clamps += 1
            scale = (limit / speed) * (1.0 - 1e-9)
            for j in range(n):
                dq[j] = dq[j] * scale
                if attempt == 0:
                    dq[j] = min(max(dq[j], l[j]), u[j])
    return 0, clamps


# ------------------------------------------------------------------------------ OSQP's C API
# Indices into the array of function addresses (control/osqp_capi.py builds it in this order).
TICK_FUNCTIONS = ("osqp_update_data_vec", "osqp_update_data_mat", "osqp_update_settings", "osqp_warm_start",
                  "osqp_solve")
UPDATE_VEC, UPDATE_MAT, UPDATE_SETTINGS, WARM_START, SOLVE = range(len(TICK_FUNCTIONS))
OSQP_SOLVED = 1


@intrinsic
def call_c(typingctx, fn_address, args):
    """``call_c(address, (a0, a1, ...))``: call the C function at ``address`` with integer arguments
    (int64 for pointers and addresses, int32 for OSQPInt) and return its OSQPInt (int32) result. The
    compiled code then holds no ctypes objects, so numba can cache it."""
    if not isinstance(fn_address, types.Integer) or not isinstance(args, types.BaseTuple):
        return None
    if not all(isinstance(t, types.Integer) for t in args):
        return None

    def codegen(context, builder, signature, llargs):
        address, packed = llargs
        fnty = ir.FunctionType(ir.IntType(32), [context.get_value_type(t) for t in args])
        fn = builder.inttoptr(address, fnty.as_pointer())
        return builder.call(fn, [builder.extract_value(packed, i) for i in range(len(args))])

    return types.int32(fn_address, args), codegen


@njit(cache=True)
def osqp_tick(fns, solver, q, l, u, Px, Ax, x0, y0, settings, status):
    """New vectors and matrix values (OSQP refreshes its KKT factorisation), new settings (address of a
    Settings), warm start at (x0, y0), solve. OSQP's status (1 = solved), or -1 if a call failed."""
    null, zero = np.int64(0), np.int32(0)
    rc = call_c(fns[UPDATE_VEC], (solver, q.ctypes.data, l.ctypes.data, u.ctypes.data))
    rc |= call_c(fns[UPDATE_MAT], (solver, Px.ctypes.data, null, zero, Ax.ctypes.data, null, zero))
    rc |= call_c(fns[UPDATE_SETTINGS], (solver, settings))
    rc |= call_c(fns[WARM_START], (solver, x0.ctypes.data, y0.ctypes.data))
    rc |= call_c(fns[SOLVE], (solver,))
    return -1 if rc != 0 else status[0]


@njit(cache=True)
def osqp_resume(fns, solver, settings, status):
    """New settings, then solve on from the current iterate. Status as for ``osqp_tick``."""
    rc = call_c(fns[UPDATE_SETTINGS], (solver, settings))
    rc |= call_c(fns[SOLVE], (solver,))
    return -1 if rc != 0 else status[0]


# ------------------------------------------------------------------------------ hot-started solve
KKT_TOL = 1e-9          # row feasibility and multiplier sign tolerance of an accepted active-set solution
MAX_SWAPS = 14          # one-row corrections of a candidate active set before giving up on it (2n)


@njit(cache=True)
def hot_solve(Px, c, Ax, A, l, u, fns, solver, x, y, x_try, y_try, x_osqp, y_osqp, confirm, search, tight,
              status, counts):
    """One tick on the persistent OSQP workspace (see control/osqp_path.py): hot start from the last
    active set (or none), accepted on its KKT check, and confirmed by OSQP too where ``confirm`` (a Settings
    address) is not 0; else OSQP searches, its active set is refined; else OSQP iterates on to the full
    tolerance. The answer is left in (x, y). counts: [hot starts accepted, searches, raw ADMM answers].
    Returns OSQP's status (solved, for an unconfirmed hot start)."""
    exact = refine(Px, c, A, l, u, x, y, x_try, y_try, SET_OF_MULTIPLIERS, KKT_TOL, KKT_TOL, MAX_SWAPS)
    if not exact and np.any(y != 0.0):
        exact = refine(Px, c, A, l, u, x, y, x_try, y_try, EMPTY_SET, KKT_TOL, KKT_TOL, MAX_SWAPS)
    if exact:
        counts[0] += 1
        if confirm == 0:            # the KKT check is the certificate (osqp_path.OsqpSettings.confirm_hot_start)
            x[:] = x_try
            y[:] = y_try
            return OSQP_SOLVED
        st = osqp_tick(fns, solver, c, l, u, Px, Ax, x_try, y_try, confirm, status)
        if st == OSQP_SOLVED:
            x[:] = x_try
            y[:] = y_try
        return st
    st = osqp_tick(fns, solver, c, l, u, Px, Ax, x, y, search, status)
    if st != OSQP_SOLVED:
        return st
    counts[1] += 1
    if refine(Px, c, A, l, u, x_osqp, y_osqp, x, y, SET_OF_ADMM_ITERATE, KKT_TOL, KKT_TOL, MAX_SWAPS):
        return st
    st = osqp_resume(fns, solver, tight, status)
    if st != OSQP_SOLVED:
        return st
    if refine(Px, c, A, l, u, x_osqp, y_osqp, x, y, SET_OF_ADMM_ITERATE, KKT_TOL, KKT_TOL, MAX_SWAPS):
        return st
    counts[2] += 1
    x[:] = x_osqp
    for i in range(y.shape[0]):
        y[i] = y_osqp[i] if abs(y_osqp[i]) > 1e-12 else 0.0
    return st


# ------------------------------------------------------------------------------ the fused tick
OK, NOT_FINITE, NOT_SOLVED, CHECK_FAILED = 0, 1, 2, 3


@structref.register
class FusedQPType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class FusedQP(structref.StructRefProxy):
    """Everything the fused tick reads besides the tick's own inputs, by name, in one compiled struct
    (a numba structref: one pointer to unbox per call; a NamedTuple of the same fields cost ~7 us more per
    tick in the dispatcher, 29 positional arguments ~2 us more).

    Constants: ``w_task`` (6,) twist task weights, ``p_const`` posture + damping Hessian, ``posture_k``,
    ``q_home``. Limits: ``v_max``, ``q_lo``/``q_hi`` (the position limit's inner line), ``ddq``,
    ``speed_rows`` (the speed polytopes on the twist). Band (control.limits.PourPlaneBand): ``tilt_axis``,
    ``spout``, ``minus_skew_x``, ``band_sin``, ``band_gain``. The problem, filled in place: ``Px``, ``c``,
    ``Ax`` (OSQP's CSC data), ``A``, ``l``, ``u``. The OSQP workspace (control.osqp_path): ``fns`` (its C
    functions' addresses), ``solver`` (address), ``x``, ``y``, ``x_try``, ``y_try``, ``x_osqp``, ``y_osqp``
    (OSQP's own solution, read in place), ``confirm``/``search``/``tight`` (Settings addresses), ``status``,
    ``counts``."""


FUSED_QP_FIELDS = ("w_task", "p_const", "posture_k", "q_home", "v_max", "q_lo", "q_hi", "ddq", "speed_rows",
                   "tilt_axis", "spout", "minus_skew_x", "band_sin", "band_gain", "Px", "c", "Ax", "A", "l", "u",
                   "fns", "solver", "x", "y", "x_try", "y_try", "x_osqp", "y_osqp", "confirm", "search", "tight",
                   "status", "counts")
structref.define_proxy(FusedQP, FusedQPType, list(FUSED_QP_FIELDS))


@njit(cache=True)
def qp_tick(J, twist, q, dq_prev, dt, rot, has_band, s, dq, v_cmd, w_cmd):
    """assemble, hot_solve, finish in one call (one argument conversion instead of three, no Python glue
    between them), everything else read by name from ``s`` (a FusedQP). Returns (code, speed clamps); on OK
    the command is in dq."""
    if not assemble(J, twist, s.w_task, s.p_const, s.posture_k, s.q_home, q, dq_prev, dt, s.v_max, s.q_lo, s.q_hi,
                    s.ddq, s.speed_rows, rot, has_band, s.tilt_axis, s.spout, s.minus_skew_x, s.band_sin,
                    s.band_gain, s.Px, s.c, s.Ax, s.A, s.l, s.u):
        return NOT_FINITE, 0
    st = hot_solve(s.Px, s.c, s.Ax, s.A, s.l, s.u, s.fns, s.solver, s.x, s.y, s.x_try, s.y_try, s.x_osqp,
                   s.y_osqp, s.confirm, s.search, s.tight, s.status, s.counts)
    if st != OSQP_SOLVED:
        return NOT_SOLVED, 0
    dq[:] = s.x
    code, clamps = finish(s.A, s.l, s.u, J, dq, v_cmd, w_cmd, 1e-4)
    if code != 0 or not np.all(np.isfinite(dq)):
        return CHECK_FAILED, clamps
    return OK, clamps


# ------------------------------------------------------------------------------ the joint command around the QP
# scenarios.command ``JointCommand.step``'s steps before and after the QP, and the whole of it fused with
# ``qp_tick``. They take their products from BLAS through np.dot, as numpy's matmul does, so that they equal the
# readable ``JointCommand.step_reference`` bit for bit where numba's and numpy's BLAS agree
# (control.compiled_stages.agrees_with_numpy). ``_norm`` and ``_clip`` are copies of compiled_stages's: a
# compiled function inlines what it calls and numba's cache checks only its own file's timestamp (above), so
# the two files share no compiled code.


@njit(cache=True, error_model="numpy")
def _norm(v) -> float:
    return math.sqrt(np.dot(v, v))


@njit(cache=True, error_model="numpy")
def _clip(x, lo, hi) -> float:
    """np.clip of one array element, special values included (a NaN anywhere gives NaN; a tie keeps the
    bound, np.clip(-0.0, 0.0, 1.0) on an array is +0.0)."""
    if x != x or lo != lo or hi != hi:
        return math.nan
    m = x if x > lo else lo
    return m if m < hi else hi


@njit(cache=True, error_model="numpy")
def _finite_sum(v) -> bool:
    """math.isfinite(v.sum()) for a short vector (numpy sums fewer than 8 numbers in order)."""
    s = 0.0
    for i in range(v.shape[0]):
        s += v[i]
    return np.isfinite(s)


@njit(cache=True, error_model="numpy")
def command_pre(jacobian, dq, dq_last, last_give, has_last, ur, uh, v_max, w_max, reading, give, asked) -> int:
    """The joint command's first steps (scenarios.command ``JointCommand.step``): the servos' give
    J (dq - dq_last) into ``reading``, extrapolated (``SpeedGuard.predicted_give``) into ``give``, and
    ``asked`` = u_r + u_h. Returns bit 0: the reading is finite (it becomes the last give); bit 1: the speed
    guard's ``target`` leaves ``asked`` as it is (the give is not finite, or each part plus the give is
    within its limit), else the caller asks ``SpeedGuard.target``."""
    diff = np.empty(dq.shape[0])
    for j in range(dq.shape[0]):
        diff[j] = dq[j] - dq_last[j]
    reading[:] = np.dot(jacobian, diff)
    flags = 1 if _finite_sum(reading) else 0
    for i in range(6):
        give[i] = reading[i] if not has_last else 2.0 * reading[i] - last_give[i]
        asked[i] = ur[i] + uh[i]
    if not _finite_sum(give):
        return flags | 2
    both = np.empty(6)
    for i in range(6):
        both[i] = asked[i] + give[i]
    if _norm(both[:3]) <= v_max and _norm(both[3:]) <= w_max:
        flags |= 2
    return flags


@njit(cache=True, error_model="numpy")
def command_within(jacobian, dq_cmd, give, v_max, w_max, realised) -> bool:
    """``SpeedGuard.limit``'s common case: J dq_cmd into ``realised``; True if the command is sent as it is
    (the twist ahead, J dq_cmd + give, is not finite or within both limits), else the caller asks
    ``SpeedGuard.limit``."""
    realised[:] = np.dot(jacobian, dq_cmd)
    ahead = np.empty(6)
    for i in range(6):
        ahead[i] = realised[i] + give[i]
    if not _finite_sum(ahead):
        return True
    return _norm(ahead[:3]) <= v_max and _norm(ahead[3:]) <= w_max


@njit(cache=True, error_model="numpy")
def command_post(q, dq_cmd, dq_last, dt, band, q_lo, q_hi, mass, tau_max, q_ref, tau_ff) -> None:
    """The joint command's last steps: q_ref follows q within the band and the position limit's inner line
    (in place), and the feed-forward M(q) (dq_cmd - dq_last) / dt clamped to the torque limits into ``tau_ff``
    (``mass``: M(q), ``RobotModel.feedforward_torque``; a NaN entry gives no feed-forward there, as there)."""
    n = q.shape[0]
    ddq = np.empty(n)
    for j in range(n):
        x = q_ref[j] + dq_cmd[j] * dt
        x = _clip(x, q[j] - band, q[j] + band)
        q_ref[j] = _clip(x, q_lo[j], q_hi[j])
        ddq[j] = (dq_cmd[j] - dq_last[j]) / dt
    tau = np.dot(mass, ddq)
    for j in range(n):
        x = _clip(tau[j], -tau_max[j], tau_max[j])
        tau_ff[j] = x if x == x else 0.0          # never a NaN torque (a NaN M(q)): no feed-forward there


# JointCommand.step's stages (``command_tick``'s return value): where the fused call stopped; the caller goes on
# from there in Python (the rare cases: each is a branch of JointCommand.step_reference).
GUARD_TARGET = 0        # a part of u + give is over its limit: SpeedGuard.target shapes u; nothing else ran
QP_FAILED = 1           # the QP ran and did not give a command (qp code in the result): the brake fallback
GUARD_LIMIT = 2         # the QP's command would carry the hand too fast with the give: SpeedGuard.limit
SENT = 3                # the command, q_ref and the feed-forward are done
BLIND = 4               # a NaN or infinity in q: nothing ran (the caller brakes, JointCommand.blind)


@structref.register
class FusedCommandType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class FusedCommand(structref.StructRefProxy):
    """The joint command's constants by name (scenarios.command ``JointCommand``): ``qp`` (the QP's
    FusedQP), the speed guard's ``v_max``/``w_max``, the QP's post-check speeds ``v_cmd``/``w_cmd``, ``dt``,
    the tracking ``band``, the position limit's inner line ``q_lo``/``q_hi``, ``tau_max``."""


FUSED_COMMAND_FIELDS = ("qp", "v_max", "w_max", "v_cmd", "w_cmd", "dt", "band", "q_lo", "q_hi", "tau_max")
structref.define_proxy(FusedCommand, FusedCommandType, list(FUSED_COMMAND_FIELDS))


@njit(cache=True, error_model="numpy")
def command_tick(J, dq, q, ur, uh, dq_last, last_give, has_last, dq_prev, rot, has_band, mass, k, reading,
                 give, asked, dq_cmd, realised, q_ref, tau_ff):
    """``JointCommand.step`` in one call where nothing rare happens: command_pre, qp_tick on u = u_r + u_h
    (into ``dq_cmd``), command_within, command_post (``q_ref`` in place, ``tau_ff``), the same calls in the
    same order as the step-by-step path. Stops at the first rare case and says where (GUARD_TARGET,
    QP_FAILED, GUARD_LIMIT; BLIND before anything for a q that is not finite; else SENT). Returns (stage,
    command_pre's flags, the QP's code, its speed clamps)."""
    for j in range(q.shape[0]):
        if not np.isfinite(q[j]):
            return BLIND, 0, OK, 0
    flags = command_pre(J, dq, dq_last, last_give, has_last, ur, uh, k.v_max, k.w_max, reading, give, asked)
    if not flags & 2:
        return GUARD_TARGET, flags, OK, 0
    code, clamps = qp_tick(J, asked, q, dq_prev, k.dt, rot, has_band, k.qp, dq_cmd, k.v_cmd, k.w_cmd)
    if code != OK:
        return QP_FAILED, flags, code, clamps
    if not command_within(J, dq_cmd, give, k.v_max, k.w_max, realised):
        return GUARD_LIMIT, flags, code, clamps
    command_post(q, dq_cmd, dq_last, k.dt, k.band, k.q_lo, k.q_hi, mass, k.tau_max, q_ref, tau_ff)
    return SENT, flags, code, clamps
