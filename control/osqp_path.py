"""The whole-body QP's OSQP solver: one persistent workspace, updated in place, hot-started.

Every tick the workspace gets the new data (q, l, u and the P and A values; the sparsity pattern is
fixed at construction, so OSQP only refreshes its KKT factorisation) and solves. What it starts from:

1. Hot start. The last tick's active set, then the empty set, is solved exactly (dense KKT system,
   ``control.compiled.refine``) and kept only if it passes the KKT check (every row holds, every
   multiplier has its bound's sign): then it *is* the optimum. A failed check is corrected by up to 14
   one-row swaps (drop the worst wrong-signed multiplier, else add the most violated row, at a vertex
   in place of the least binding one), each checked the same way. The check is a certificate: for this
   strictly convex QP (the posture and damping tasks make P positive definite) a point that satisfies
   every row and whose multipliers have their bounds' signs on a solved active set is the optimum, to
   the check's 1e-9. So the accepted point is the answer, and OSQP is not called (since session 20;
   ``confirm_hot_start`` = True warm-starts OSQP there and has it confirm the point in one iteration,
   as before: ~14 us of a ~37 us QP tick in the loop. The confirmation never replaced the point: OSQP
   converges from any warm start, and the point kept was the checked one; it only turned a failed OSQP
   solve into a fallback). In the loop this is almost every tick: the active set changes only
   when a limit starts or stops binding, and then mostly by one row.
2. Otherwise OSQP searches from the last solution to a loose tolerance, the active set of its
   iterate is solved exactly and KKT-checked (with the same corrections); if that fails OSQP iterates
   on to the full tolerance and is refined again; if that fails too its ADMM answer is used as it is
   (counted).

Through OSQP's C API (``control/osqp_capi.py``) all of this is one compiled call. Where the C API is
not usable, the Python bindings run the same workspace warm-started from its last iterate at the full
tolerance, and the active set of its answer is refined the same way (no hot start: slower, as exact).
"""

from __future__ import annotations

import ctypes as C
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from control import osqp_capi
from control.compiled import KKT_TOL, MAX_SWAPS, OSQP_SOLVED, SET_OF_ADMM_ITERATE, hot_solve, refine

SOLVED = OSQP_SOLVED


@dataclass(frozen=True)
class OsqpSettings:
    """Tolerances of the OSQP solves."""

    eps: float = 1e-6                 # full tolerance (confirming a hot start, or the last resort)
    search_eps: float = 1e-4          # search for a new active set; its set is then solved exactly
    check_termination: int = 5        # iterations between termination checks while searching
    max_iter: int = 4000
    use_c_api: bool = True            # the C API from compiled code (else the Python bindings)
    confirm_hot_start: bool = False   # OSQP also confirms a KKT-checked hot start (C API path; ~14 us a tick)


class OsqpPath:
    """Persistent OSQP workspace for ``min 1/2 x'Px + c'x s.t. l <= Ax <= u`` with a fixed sparsity:
    P's upper triangle and A given as CSC data vectors in the order of (p_rows, p_cols), (a_rows, a_cols)."""

    def __init__(self, n: int, m: int, p_index: tuple[np.ndarray, np.ndarray], a_index: tuple[np.ndarray, np.ndarray],
                 settings: OsqpSettings | None = None) -> None:
        self.n, self.m = n, m
        self.s = settings or OsqpSettings()
        self._p_index, self._a_index = p_index, a_index
        self.x, self.y = np.zeros(n), np.zeros(m)        # the answer; also the next hot start
        self._x_try, self._y_try = np.zeros(n), np.zeros(m)
        self.counts = np.zeros(3, np.int64)              # hot starts accepted, searches, raw ADMM answers
        self._ws = None
        self._hot_solve = None

    @property
    def hot_started(self) -> int:
        return int(self.counts[0])

    @property
    def searches(self) -> int:
        return int(self.counts[1])

    @property
    def admm_answers(self) -> int:
        return int(self.counts[2])

    @property
    def uses_c_api(self) -> bool:
        return self._hot_solve is not None

    def compiled_state(self) -> tuple | None:
        """The arguments of the compiled ``hot_solve`` after (Px, c, Ax, A, l, u), for fusing it into a
        compiled tick; None before the first solve or on the Python bindings."""
        if self._hot_solve is None:
            return None
        ws = self._ws
        return (ws.functions, ws.address, self.x, self.y, self._x_try, self._y_try, ws.x, ws.y, self._confirm,
                self._search, self._tight, ws.status, self.counts)

    def solve(self, Px: np.ndarray, c: np.ndarray, Ax: np.ndarray, A: np.ndarray, l: np.ndarray,
              u: np.ndarray) -> int:
        """OSQP's status of this tick's solve (1 = solved); the answer is left in ``x`` and ``y``.
        ``A`` is the dense constraint matrix (the same numbers as ``Ax``), for the exact refinement."""
        if self._ws is None:
            self._setup(Px, c, Ax, l, u)
        if self._hot_solve is not None:
            return int(self._hot_solve(Px, c, Ax, A, l, u, *self.compiled_state()))
        ws = self._ws
        ws.update_data_vec(q=c, l=l, u=u)
        ws.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)
        ws.solve()
        self.counts[1] += 1
        status = int(ws.info.status_val)
        x_osqp, y_osqp = np.asarray(ws.solution.x), np.asarray(ws.solution.y)
        refined = status == SOLVED and refine(
            Px, c, A, l, u, x_osqp, y_osqp, self.x, self.y, SET_OF_ADMM_ITERATE, KKT_TOL, KKT_TOL, MAX_SWAPS)
        if status == SOLVED and not refined:
            self.counts[2] += 1
            self.x[:], self.y[:] = x_osqp, y_osqp
        return status

    def _base_settings(self) -> dict:
        s = self.s
        return dict(eps_abs=s.eps, eps_rel=s.eps, max_iter=s.max_iter, polishing=0, warm_starting=1, scaling=0,
                    adaptive_rho_interval=25, check_termination=s.check_termination, verbose=0)

    def _setup(self, Px, c, Ax, l, u) -> None:
        """Set the workspace up on the first tick's data. Scaling is off: the data are well scaled and
        OSQP re-runs its Ruiz equilibration on every matrix update (~11 us here)."""
        Ps = sp.csc_matrix((Px, self._p_index), shape=(self.n, self.n))
        As = sp.csc_matrix((Ax, self._a_index), shape=(self.m, self.n))
        base = self._base_settings()
        lib = osqp_capi.load() if self.s.use_c_api else None
        ws = osqp_capi.setup(Ps, c, As, l, u, **base) if lib is not None else None
        if ws is not None:
            self._ws = ws
            self._keep = [osqp_capi.make_settings(lib, **dict(base, check_termination=1)),
                          osqp_capi.make_settings(lib, **dict(base, eps_abs=self.s.search_eps,
                                                              eps_rel=self.s.search_eps)),
                          osqp_capi.make_settings(lib, **base)]
            self._confirm, self._search, self._tight = (C.addressof(st) for st in self._keep)
            if not self.s.confirm_hot_start:
                self._confirm = 0                        # hot_solve's "accept on the KKT check alone"
            self._hot_solve = hot_solve
            return
        solver = osqp.OSQP()
        solver.setup(Ps, c, As, l, u, **{k: bool(v) if k in ("polishing", "warm_starting", "verbose") else v
                                         for k, v in base.items()})
        self._ws = solver._solver       # the compiled workspace, no Python-side bookkeeping
