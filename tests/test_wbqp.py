"""Whole-body QP: same answer as a second solver, every limit respected, safe fallbacks."""

from __future__ import annotations

import numpy as np
import qpsolvers

from control.limits import CartesianSpeedLimit, polytope_inflation
from control.wbqp import QPParams, WholeBodyQP


def _qp(robot_model, home, **kw):
    return WholeBodyQP(robot_model.q_min, robot_model.q_max, robot_model.dq_max, robot_model.ddq_max, home,
                       QPParams(**kw))


def _interior_margin(A, l, u) -> float:
    """Largest t with l + t <= A x <= u - t for some x (LP): how far from empty the feasible set is."""
    from scipy.optimize import linprog

    rows = (l > -1e29) | (u < 1e29)
    A, l, u = A[rows], l[rows], u[rows]
    n = A.shape[1]
    G = np.block([[A, np.ones((len(A), 1))], [-A, np.ones((len(A), 1))]])
    res = linprog(np.r_[np.zeros(n), -1.0], A_ub=G, b_ub=np.r_[u, -l], bounds=[(None, None)] * n + [(None, 1.0)])
    return float(-res.fun) if res.status == 0 else -np.inf


def _check_against_daqp(qp, robot_model, q, twist, atol) -> bool:
    """Solve one tick; compare with daqp on the exact problem; check every limit. Returns fallback flag."""
    qp.keep_problem = True
    dq_prev = qp._dq_prev.copy()
    kin = robot_model.kinematics(q)
    res = qp.solve(q, kin.jacobian, twist, 0.001, cup_rot=kin.cup_rot)     # pour-plane band active
    P, c, A, l, u = qp.last_problem
    ref = qpsolvers.solve_qp(P, c, G=np.vstack([A, -A]), h=np.concatenate([u, -l]), solver="daqp")
    if res.fallback:
        # Braking is right only when there is no command to give: the feasible set is empty or a sliver.
        assert ref is None or _interior_margin(A, l, u) < 1e-6
        return True
    np.testing.assert_allclose(res.dq, ref, atol=atol)
    n = len(res.dq)
    # The joint box holds exactly (the solution is clipped into it); the speed polytope rows to the
    # solver's tolerance, and the exact speed norms below (they are what the limit is about).
    assert np.all(res.dq >= l[:n]) and np.all(res.dq <= u[:n])
    assert np.all(A[n:] @ res.dq >= l[n:] - 1e-5) and np.all(A[n:] @ res.dq <= u[n:] + 1e-5)
    v = kin.jacobian @ res.dq
    assert np.linalg.norm(v[:3]) <= 0.25 + 1e-9
    assert np.linalg.norm(v[3:]) <= 1.0 + 1e-9
    assert np.all(np.abs(res.dq - dq_prev) <= qp.ddq_max * 0.001 + 1e-9)
    return False


def test_matches_daqp_on_problems_a_running_controller_meets(robot_model, layout, rng):
    """Cup inside its pour-plane band, ticks chained from rest (each previous command obeys this tick's
    limits, as in the loop; warm starts included): never a fallback, and the answer is daqp's to 1e-6
    (OSQP plus the KKT-checked active-set refinement). Twists are often far over the limits."""
    home = np.array(layout.home_q)
    band = _qp(robot_model, home).band_limit
    configurations = 0
    while configurations < 12:
        q = np.clip(home + rng.normal(0, 0.4, 7), robot_model.q_min + 0.1, robot_model.q_max - 0.1)
        if np.any(np.abs(band.leans(robot_model.kinematics(q).cup_rot)) > 0.9 * band.s):
            continue
        configurations += 1
        qp = _qp(robot_model, home)
        for tick in range(10):
            twist = rng.normal(0, 1.0, 6) * np.array([0.5, 0.5, 0.5, 2, 2, 2]) * rng.choice([0.02, 1.0])
            assert not _check_against_daqp(qp, robot_model, q, twist, atol=1e-6)


def test_brakes_only_where_no_command_fits(robot_model, layout, rng):
    """Random configurations (cup often outside its band) and random previous commands (often over the
    speed limits): most of these problems are empty; a fallback is allowed only where the LP says so."""
    home = np.array(layout.home_q)
    solved = 0
    for k in range(30):
        q = robot_model.q_min + (robot_model.q_max - robot_model.q_min) * rng.uniform(0.05, 0.95, 7)
        twist = rng.normal(0, 1.0, 6) * np.array([0.5, 0.5, 0.5, 2, 2, 2])
        qp = _qp(robot_model, home)
        qp.reset(rng.normal(0, 0.3, 7))
        solved += not _check_against_daqp(qp, robot_model, q, twist, atol=1e-4)
    assert 0 < solved < 30          # both branches are exercised


def test_polytope_is_inscribed_in_the_speed_ball(rng):
    lim = CartesianSpeedLimit(0.25, slice(0, 3))
    C, d = lim.constraint(np.eye(6)[:, :3])          # J_lin = I: the rows are the directions themselves
    # Any v with |C v| <= d has |v| <= 0.25: check the worst of many random directions scaled to the boundary.
    u = rng.normal(size=(20000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    scale = d / np.max(np.abs(u @ C.T), axis=1)
    assert np.max(scale) <= 0.25
    assert polytope_inflation() > 1.0


def test_nan_input_and_forced_failure_give_counted_finite_brake(robot_model, layout):
    home = np.array(layout.home_q)
    qp = _qp(robot_model, home)
    qp.reset(np.full(7, 0.5))
    kin = robot_model.kinematics(home)
    res = qp.solve(home, kin.jacobian, np.full(6, np.nan), 0.001)
    assert res.fallback and np.all(np.isfinite(res.dq))
    assert np.all(np.abs(res.dq) < 0.5)                       # it brakes
    res2 = qp.solve(home, kin.jacobian, np.zeros(6), 0.001, force_failure=True)
    assert res2.fallback and np.all(np.isfinite(res2.dq))
    assert qp.stats.fallbacks == 2 and qp.stats.failures == 1
    np.testing.assert_allclose(np.abs(res.dq - res2.dq), qp.ddq_max * 0.001, rtol=1e-9)


def test_daqp_backend_runs_the_same_interface(robot_model, layout):
    home = np.array(layout.home_q)
    a, b = _qp(robot_model, home), _qp(robot_model, home, backend="daqp")
    kin = robot_model.kinematics(home)
    twist = np.array([0.05, 0.0, 0.0, 0.3, 0.0, 0.0])
    for _ in range(20):
        ra, rb = a.solve(home, kin.jacobian, twist, 0.001), b.solve(home, kin.jacobian, twist, 0.001)
        np.testing.assert_allclose(ra.dq, rb.dq, atol=1e-4)


def test_task_costs_match_their_least_squares_definition(robot_model, layout, rng):
    """Each task's (H, g) is the gradient/Hessian of its least-squares term: check by finite differences."""
    from control.tasks import DampingTask, PostureTask, TwistTask

    q = np.array(layout.home_q) + rng.normal(0, 0.1, 7)
    jac = robot_model.kinematics(q).jacobian
    twist = rng.normal(size=6)
    w = np.array([1, 1, 1, 0.3, 0.3, 0.3])
    terms = [
        (TwistTask(w).cost(jac, twist), lambda dq: 0.5 * np.sum(w * (jac @ dq - twist) ** 2)),
        (PostureTask(np.array(layout.home_q), 1e-2, 2.0).cost(q),
         lambda dq: 0.5 * 1e-2 * np.sum((dq - 2.0 * (np.array(layout.home_q) - q)) ** 2)),
        (DampingTask(1e-3).cost(7), lambda dq: 0.5 * 1e-3 * np.sum(dq ** 2)),
    ]
    for (H, g), f in terms:
        dq0 = rng.normal(size=7)
        grad_fd = np.array([(f(dq0 + e) - f(dq0 - e)) / 2e-6 for e in np.eye(7) * 1e-6])
        np.testing.assert_allclose(H @ dq0 + g, grad_fd, atol=1e-6)


def test_pour_plane_band_rows_match_finite_differences(robot_model, layout, rng):
    """d/dt of the sideways leans equals the band rows times dq (central differences along dq)."""
    from control.limits import OrientationBandLimit

    band = OrientationBandLimit(0.2, 5.0)
    for _ in range(20):
        q = robot_model.q_min + (robot_model.q_max - robot_model.q_min) * rng.uniform(0.1, 0.9, 7)
        dq = rng.normal(size=7)
        kin = robot_model.kinematics(q)
        C, _, _ = band.constraint(kin.jacobian, kin.cup_rot)
        h = 1e-6
        plus = band.leans(robot_model.kinematics(q + h * dq).cup_rot)
        minus = band.leans(robot_model.kinematics(q - h * dq).cup_rot)
        np.testing.assert_allclose(C @ dq, (plus - minus) / (2 * h), atol=1e-6)


def test_compiled_assembly_equals_the_readable_build(robot_model, layout, rng):
    """control/compiled.py against WholeBodyQP.build (tasks and limits as classes): same P, c, A, l, u."""
    home = np.array(layout.home_q)
    qp = _qp(robot_model, home)
    assert qp.fast
    for k in range(20):
        q = robot_model.q_min + (robot_model.q_max - robot_model.q_min) * rng.uniform(0.0, 1.0, 7)
        qp.reset(rng.normal(0, 0.5, 7))
        kin = robot_model.kinematics(q)
        twist = rng.normal(0, 1.0, 6)
        rot = kin.cup_rot if k % 2 else None
        P, c, A, l, u = (np.array(x, copy=True) for x in qp.build(q, kin.jacobian, twist, 0.001, rot))
        qp.assemble(q, kin.jacobian, twist, 0.001, rot)
        np.testing.assert_allclose(qp._Px, P[qp._p_rows, qp._p_cols], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(qp._Ax, A[qp._a_rows, qp._a_cols], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(qp._c, c, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(qp._l, l)
        np.testing.assert_array_equal(qp._u, u)
