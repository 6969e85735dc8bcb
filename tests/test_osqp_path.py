"""The OSQP path: C API against the Python bindings, the exact active-set refinement against daqp, the
fused compiled tick against the step-by-step path, and the bindings fallback."""

from __future__ import annotations

import ctypes

import numpy as np
import osqp
import pytest
import qpsolvers
import scipy.sparse as sp

from control import compiled, osqp_capi
from control.osqp_path import OsqpSettings
from control.wbqp import QPParams, WholeBodyQP


def _random_qp(rng, n=7, m_rows=12):
    """Strictly convex QP with a joint-style box and dense rows, often with several active constraints."""
    M = rng.normal(size=(n, n))
    P = M @ M.T + 0.1 * np.eye(n)
    c = rng.normal(size=n) * 3
    A = np.vstack([np.eye(n), rng.normal(size=(m_rows, n))])
    l = np.r_[-rng.uniform(0.1, 1, n), -rng.uniform(0.5, 2, m_rows)]
    u = np.r_[rng.uniform(0.1, 1, n), rng.uniform(0.5, 2, m_rows)]
    return P, c, A, l, u


def _daqp(P, c, A, l, u):
    return qpsolvers.solve_qp(P, c, G=np.vstack([A, -A]), h=np.concatenate([u, -l]), solver="daqp")


def test_c_api_layout_matches_the_bindings():
    lib = osqp_capi.load()
    assert lib is not None, "the osqp wheel's C API could not be bound (the fast path would be off)"
    assert osqp_capi.layout_matches(lib)


def test_c_api_solves_like_the_bindings(rng):
    """Same problem, same settings: the C API workspace and the Python bindings give the same iterates
    (same iteration count, same x), at setup and after an in-place update through the compiled tick."""
    P, c, A, l, u = _random_qp(rng)
    Ps, As = sp.csc_matrix(np.triu(P)), sp.csc_matrix(A)
    settings = dict(eps_abs=1e-8, eps_rel=1e-8, polishing=0, scaling=0, verbose=0, warm_starting=1)
    ws = osqp_capi.setup(Ps, c, As, l, u, **settings)
    ref = osqp.OSQP()
    ref.setup(Ps, c, As, l, u, **{k: bool(v) if k in ("polishing", "verbose", "warm_starting") else v
                                  for k, v in settings.items()})
    res = ref.solve(raise_error=False)
    c_settings = _settings_address(settings)
    st = compiled.osqp_resume(ws.functions, ws.address, c_settings, ws.status)
    assert st == 1 and ws.iterations[0] == res.info.iter
    np.testing.assert_allclose(ws.x, res.x, rtol=0, atol=1e-12)
    # New numbers in the same sparsity, warm start from zero on both.
    P2, c2, A2, l2, u2 = _random_qp(rng)
    Px, Ax = sp.csc_matrix(np.triu(P2)).data, sp.csc_matrix(A2).data
    zeros_x, zeros_y = np.zeros(len(c)), np.zeros(len(l))
    st = compiled.osqp_tick(ws.functions, ws.address, c2, l2, u2, Px, Ax, zeros_x, zeros_y, c_settings, ws.status)
    ref.update(q=c2, l=l2, u=u2, Px=Px, Ax=Ax)
    ref.warm_start(x=zeros_x, y=zeros_y)
    res = ref.solve(raise_error=False)
    assert st == 1 and ws.iterations[0] == res.info.iter
    np.testing.assert_allclose(ws.x, res.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ws.x, _daqp(P2, c2, A2, l2, u2), atol=1e-6)
    ws.close()


_KEEP = []          # Settings structs handed to C by address must outlive the calls


def _settings_address(settings: dict) -> int:
    st = osqp_capi.make_settings(osqp_capi.load(), **settings)
    _KEEP.append(st)
    return ctypes.addressof(st)


def test_refinement_is_daqp_exactly_and_rejects_a_wrong_active_set(rng):
    """Given the true active set (as multiplier signs) the refinement returns daqp's optimum to 1e-9;
    one row too many or too few fails its KKT check without corrections (it never accepts a wrong
    answer), and with up to 7 one-row corrections it finds the optimum from there, or gives up."""
    checked = recovered = 0
    for _ in range(60):
        P, c, A, l, u = _random_qp(rng)
        ref = _daqp(P, c, A, l, u)
        if ref is None:
            continue
        rows, cols = np.triu_indices(7)
        order = np.lexsort((rows, cols))
        Px = P[rows[order], cols[order]]           # upper triangle in CSC order, as the QP stores it
        slack_hi, slack_lo = u - A @ ref, A @ ref - l
        sign = np.where(slack_hi < 1e-9, 1.0, np.where(slack_lo < 1e-9, -1.0, 0.0))
        x_out, y_out = np.zeros(7), np.zeros(len(l))
        assert compiled.refine(Px, c, A, l, u, ref, sign, x_out, y_out, compiled.SET_OF_MULTIPLIERS, 1e-9, 1e-9, 0)
        np.testing.assert_allclose(x_out, ref, atol=1e-9)
        # Stationarity with the multipliers it returns: P x + c + A' y = 0.
        np.testing.assert_allclose(P @ x_out + c + A.T @ y_out, 0.0, atol=1e-9)
        active = np.flatnonzero(sign)
        inactive = np.flatnonzero(sign == 0)
        wrong_sets = []
        if len(active):
            wrong = sign.copy()
            wrong[rng.choice(active)] = 0.0
            wrong_sets.append(wrong)
        if len(inactive) and len(active) < 7:
            wrong = sign.copy()
            i = rng.choice(inactive)
            wrong[i] = 1.0 if slack_hi[i] < slack_lo[i] else -1.0
            wrong_sets.append(wrong)
        for wrong in wrong_sets:
            x_out[:] = np.nan
            assert not compiled.refine(Px, c, A, l, u, ref, wrong, x_out, y_out, compiled.SET_OF_MULTIPLIERS,
                                       1e-9, 1e-9, 0)
            assert np.all(np.isnan(x_out))          # nothing written when rejected
            if compiled.refine(Px, c, A, l, u, ref, wrong, x_out, y_out, compiled.SET_OF_MULTIPLIERS, 1e-9, 1e-9, 7):
                np.testing.assert_allclose(x_out, ref, atol=1e-9)
                recovered += 1
        checked += 1
    assert checked >= 40 and recovered >= 30


def _twist(i: int, rng) -> np.ndarray:
    """A pouring-like sweep with a lateral wobble, pushed 20x over the limits a third of the time."""
    t = i * 0.001
    twist = np.array([0.0, 0.02 * np.sin(3 * t), 0.0, 0.5 * np.sin(0.5 * t), 0.0, 0.0])
    return twist * 20 + rng.normal(0, 0.1, 6) if i % 300 > 200 else twist


def _trajectory(robot_model, layout, qp, steps, rng):
    """Joint velocity commands along the _twist motion, integrated from home."""
    q = np.array(layout.home_q)
    out = []
    for i in range(steps):
        twist = _twist(i, rng)
        kin = robot_model.kinematics(q)
        res = qp.solve(q, kin.jacobian, twist, 0.001, cup_rot=kin.cup_rot)
        out.append(res.dq)
        q = q + res.dq * 0.001
    return np.array(out)


def _qp(robot_model, layout, **osqp_kw):
    return WholeBodyQP(robot_model.q_min, robot_model.q_max, robot_model.dq_max, robot_model.ddq_max,
                       np.array(layout.home_q), QPParams(osqp=OsqpSettings(**osqp_kw)))


def test_fused_tick_equals_the_step_by_step_path(robot_model, layout):
    fused, stepwise = _qp(robot_model, layout), _qp(robot_model, layout)
    stepwise.keep_problem = True            # keeps it on the step-by-step path (it records each problem)
    a = _trajectory(robot_model, layout, fused, 900, np.random.default_rng(5))
    b = _trajectory(robot_model, layout, stepwise, 900, np.random.default_rng(5))
    assert fused._tick is not None and stepwise._tick is not None
    # Separately compiled, round-off differs; where two rows tie for "most violated" the active-set
    # corrections may take another route (so the hot-start/search counts can differ), the answers not.
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    # The motion saturates (limits bind) and the active set changes, so searches happen too.
    assert fused.osqp.searches > 0 and fused.osqp.hot_started > 0 and fused.stats.fallbacks == 0


def test_a_hot_start_accepted_on_its_kkt_check_gives_the_commands_osqp_confirms(robot_model, layout):
    """The default (session 20) takes a KKT-checked hot start as the answer without calling OSQP; with
    ``confirm_hot_start`` OSQP confirms it first, as up to then. Along the saturating trajectory (searches
    and hot starts both) the two send the same commands bit for bit and count the same hot starts and
    searches (OSQP never vetoed a checked hot start). Catches (tried): the hot start accepted whatever its
    KKT check says (daqp's and the step-by-step tests fail on it too)."""
    unconfirmed, confirmed = _qp(robot_model, layout), _qp(robot_model, layout, confirm_hot_start=True)
    a = _trajectory(robot_model, layout, unconfirmed, 1500, np.random.default_rng(7))
    b = _trajectory(robot_model, layout, confirmed, 1500, np.random.default_rng(7))
    assert unconfirmed._tick is not None and confirmed._tick is not None      # both on the fused C API path
    assert a.tobytes() == b.tobytes()
    for qp in (unconfirmed, confirmed):
        assert qp.osqp.searches > 0 and qp.osqp.hot_started > 1000 and qp.stats.fallbacks == 0
    assert unconfirmed.osqp.counts.tolist() == confirmed.osqp.counts.tolist()


@pytest.mark.parametrize("use_c_api", [True, False])
def test_trajectory_matches_daqp_tick_by_tick(robot_model, layout, use_c_api):
    """Every tick of the saturating trajectory against daqp on the same problem, to 1e-8 (the exact
    refinement), on the C API path (hot start) and on the Python bindings (no hot start) alike."""
    qp = _qp(robot_model, layout, use_c_api=use_c_api)
    qp.keep_problem = True
    q = np.array(layout.home_q)
    rng = np.random.default_rng(6)
    worst = 0.0
    for i in range(600):
        twist = _twist(i, rng)
        kin = robot_model.kinematics(q)
        res = qp.solve(q, kin.jacobian, twist, 0.001, cup_rot=kin.cup_rot)
        assert not res.fallback
        P, c, A, l, u = qp.last_problem
        raw = qp.osqp.x                      # the QP's answer before the post-checks' clip
        worst = max(worst, float(np.max(np.abs(raw - _daqp(P, c, A, l, u)))))
        q = q + res.dq * 0.001
    assert qp.osqp.uses_c_api == use_c_api
    assert worst <= 1e-8


@pytest.mark.parametrize("confirm", [False, True])
def test_a_failing_osqp_in_the_compiled_path_gives_counted_safe_brakes(robot_model, layout, confirm):
    """OSQP allowed 2 iterations (so every search ends at max_iter): the compiled tick reports it, the QP
    brakes within the acceleration limit, counts the fallback, and never returns a NaN; with the hot starts
    accepted on their KKT check alone (the default) and confirmed by OSQP (``confirm_hot_start``)."""
    qp = _qp(robot_model, layout, max_iter=2, check_termination=1, confirm_hot_start=confirm)
    q = np.array(layout.home_q)
    rng = np.random.default_rng(8)
    prev = np.zeros(7)
    for i in range(600):
        kin = robot_model.kinematics(q)
        res = qp.solve(q, kin.jacobian, _twist(i, rng), 0.001, cup_rot=kin.cup_rot)
        assert np.all(np.isfinite(res.dq))
        assert np.all(np.abs(res.dq - prev) <= qp.ddq_max * 0.001 + 1e-9)
        prev = res.dq
        q = q + res.dq * 0.001
    assert qp._tick is not None                            # the fused compiled tick ran
    assert qp.stats.fallbacks > 0 and qp.stats.fallbacks == qp.stats.failures
    assert qp.osqp.hot_started > 0                         # hot starts are still accepted (and confirmed, if asked)
