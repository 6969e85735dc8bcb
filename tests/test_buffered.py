"""planner.buffered against CasADi's own Python call of the same Function: the same numbers, bit for bit."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from belief.particles import ParticleBelief
from planner.buffered import BufferedFunction
from planner.cup_model import _TILT_RANGE, exact_cup_model
from planner.mpc import PourMPC
from scenarios.robot import RobotConfig, mpc_params
from scenarios.runner import robot_pour_model
from scenarios.schema import default_scenario_path, load
from sim.cup import CupGeometry
from sim.tilted_cylinder import exact_head_over_lip

QUIET_SQP = {"print_time": False, "print_header": False, "print_iteration": False, "print_status": False,
             "qpsol": "qrqp", "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False}}


def _mpc() -> PourMPC:
    return PourMPC(robot_pour_model(load(default_scenario_path()), CupGeometry()), mpc_params(RobotConfig()))


def test_a_matrix_input_is_taken_column_by_column_and_every_call_reads_its_own_arguments():
    """Catches a matrix flattened row by row (np.ravel's default order), arguments not copied into the buffer
    on every call (the first call's read again), and results returned as views the next call overwrites."""
    x = ca.SX.sym("x", 2, 3)
    k = ca.SX.sym("k")
    fn = ca.Function("f", [x, k], [ca.vec(x) * ca.DM(np.arange(1.0, 7.0)) + k, ca.sum1(ca.sum2(x)) * k])
    buffered = BufferedFunction(fn)
    rng = np.random.default_rng(3)
    first = None
    for _ in range(3):
        m, s = rng.normal(size=(2, 3)), float(rng.normal())
        got = buffered(m.ravel(order="F"), s)
        want = [np.array(v.elements()) for v in fn(m, s)]
        assert all(np.array_equal(g, w) for g, w in zip(got, want))
        if first is None:
            first, first_copy = got, [g.copy() for g in got]
    assert all(np.array_equal(a, b) for a, b in zip(first, first_copy))


def test_the_replans_calls_give_the_python_calls_numbers():
    """The tilt-pour's cost, its map over a grid of start points and its solver, through buffers, against the
    Python calls of the same Functions: identical costs, final amounts, solutions, constraints and solver
    statistics (the buffer has its own memory; its stats are its own solve's). Catches the statistics read
    from the Function (its own last solve, not the buffer's) and an output bound to the wrong slot. (The
    planner's own use, its grid column by column and nlpsol's input order, is tests/test_planner.py's: a grid
    passed row by row or ubg dropped each fails a test there.)"""
    mpc = _mpc()
    belief = ParticleBelief(50.0, 350.0, 500, np.random.default_rng(0))
    betas, weights = belief.compressed(mpc.K)
    p = mpc.tilt_parameters(40.0, 360.0, 1.5, betas, weights)
    points = mpc._grid[:, ::3]
    mapped = BufferedFunction(mpc.tilt_cost.map("m", "serial", points.shape[1], [1], [], {}))
    got = mapped(points.ravel(order="F"), p)
    want = [np.array(v.elements()) for v in mpc.tilt_cost(ca.DM(points), ca.DM(p))]
    assert all(np.array_equal(g, w) for g, w in zip(got, want))
    solver = BufferedFunction(mpc.tilt_solver)
    iterations = set()
    for start in ([0.1, 0.5], [0.03, 0.02], [0.4, 2.0]):
        z, f, g, lam_x, lam_g, _ = solver(start, p, mpc.tilt_lbx, mpc.tilt_ubx, -np.inf, 0.0, 0.0, 0.0)
        mine = solver.stats()
        sol = mpc.tilt_solver(x0=start, p=p, lbx=mpc.tilt_lbx, ubx=mpc.tilt_ubx, lbg=-np.inf, ubg=0.0)
        for got, key in ((z, "x"), (f, "f"), (g, "g"), (lam_x, "lam_x"), (lam_g, "lam_g")):
            assert np.array_equal(got, np.array(sol[key].elements())), key
        theirs = mpc.tilt_solver.stats()
        assert (mine["success"], mine["iter_count"]) == (theirs["success"], theirs["iter_count"])
        iterations.add(mine["iter_count"])
    assert len(iterations) > 1          # the starts take different paths: a stale statistic would show


def test_a_solver_that_reports_a_nan_returns_its_last_iterate_as_the_python_call_does():
    """sqpmethod without error_on_fail returns 1 on a NaN in its Jacobian, and the Python call still returns
    its last iterate (the planner's _solve then counts a non-converged solve and keeps a finite iterate).
    Catches a nonzero return code raised as an error (review of session 21: NaN parameters then counted
    failures where they had counted non-converged solves, and a plan kept a tilt-pour it used to stop)."""
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    solver = ca.nlpsol("s", "sqpmethod", {"x": x, "p": p, "f": (x[0] - p) ** 2 + ca.sqrt(x[1]) * p,
                                          "g": x[0] + x[1]}, {"error_on_fail": False, **QUIET_SQP})
    buffered = BufferedFunction(solver)
    for p_value, start in ((np.nan, [0.5, 0.5]), (1.0, [0.5, -1.0]), (-1.0, [0.5, 0.5])):
        got = buffered(start, p_value, [-10.0, -10.0], [10.0, 10.0], -np.inf, 0.0, 0.0, 0.0)
        mine = buffered.stats()
        sol = solver(x0=start, p=p_value, lbx=[-10.0, -10.0], ubx=[10.0, 10.0], lbg=-np.inf, ubg=0.0)
        assert np.array_equal(got[0], np.array(sol["x"].elements()), equal_nan=True)
        assert (mine["success"], mine["return_status"]) == (solver.stats()["success"], solver.stats()["return_status"])
        assert (buffered.ret() != 0) == (not mine["success"])


def test_the_planners_solves_are_the_python_calls_of_its_solvers():
    """PourMPC._solve through its buffers against each solver's Python call with nlpsol's own defaults (the
    multipliers' start, the bounds), cold-started: the same clipped solution for the tilt-pour (a rate cap),
    the shake (a speed band) and the tap (no constraint), and with a NaN parameter the same kept iterate,
    counted as not converged. Catches the multipliers started at anything but nlpsol's default 0, the bounds
    passed in another order, and a NaN-reporting solve counted as a failure."""
    mpc = _mpc()
    belief = ParticleBelief(50.0, 350.0, 500, np.random.default_rng(2))
    betas, weights = belief.compressed(mpc.K)
    p_tilt = mpc.tilt_parameters(60.0, 340.0, 1.2, betas, weights)
    cases = [("tilt", mpc._tilt_solver_buf, mpc.tilt_solver, [0.2, 0.6], mpc.tilt_lbx, mpc.tilt_ubx, p_tilt,
              {"lbg": -np.inf, "ubg": 0.0}),
             ("shake", mpc._shake_solver_buf, mpc.shake_solver, [4.0, 0.006, 1.5], mpc.shake_lbx, mpc.shake_ubx,
              [0.3, 0.1], {"lbg": 0.0, "ubg": 0.2}),
             ("shake", mpc._shake_solver_buf, mpc.shake_solver, [4.0, 0.006, 1.5], mpc.shake_lbx, mpc.shake_ubx,
              [np.nan, 0.1], {"lbg": 0.0, "ubg": 0.2}),
             ("tap", mpc._tap_solver_buf, mpc.tap_solver, [3.0, 0.1], mpc.tap_lbx, mpc.tap_ubx, [0.3, 0.1], {})]
    for key, buffered, solver, start, lbx, ubx, p, g_bounds in cases:
        before = (mpc.stats.failures, mpc.stats.not_converged)
        z = mpc._solve(key, buffered, start, lbx, ubx, p, warm=False, **g_bounds)
        sol = solver(x0=start, p=p, lbx=lbx, ubx=ubx, **g_bounds)
        assert np.array_equal(z, np.clip(np.array(sol["x"].elements()), lbx, ubx)), key
        not_converged = not solver.stats()["success"]
        assert (mpc.stats.failures, mpc.stats.not_converged) == (before[0], before[1] + not_converged), key
    assert not_converged is False and mpc.stats.not_converged == 1       # the NaN case alone did not converge


def test_bad_arguments_and_a_failed_evaluation_raise():
    """A wrong count or size of arguments, a sparse output and a solver that fails with error_on_fail raise
    (the planner's _solve counts a RuntimeError as a failed solve); catches a failure read as a solution."""
    x = ca.SX.sym("x", 2)
    buffered = BufferedFunction(ca.Function("f", [x], [x * 2.0]))
    with pytest.raises(TypeError, match="takes 1 inputs"):
        buffered([1.0, 2.0], 3.0)
    with pytest.raises(ValueError):
        buffered([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="output 0 is sparse"):
        BufferedFunction(ca.Function("g", [x], [ca.SX(ca.Sparsity.diag(2))]))
    failing = ca.nlpsol("s", "sqpmethod", {"x": x, "f": (x[0] - 1) ** 4 + ca.exp(x[1]) * x[1] ** 2},
                        {"max_iter": 1, "error_on_fail": True, **QUIET_SQP})
    with pytest.raises(RuntimeError):
        BufferedFunction(failing)([3.0, 2.0], [], -np.inf, np.inf, [], [], 0.0, [])


def test_the_head_splines_binary_search_gives_the_default_lookups_numbers():
    """The robot's head B-spline looks its knot interval up by binary search (planner.cup_model); CasADi's
    default below 100 knots is a linear scan. Both must find the same interval everywhere, the knots and
    their neighbours included: the spline, its gradient and its Hessian against a default-lookup spline of
    the same data, bit for bit. Catches a lookup that picks a neighbouring interval on or next to a knot
    (an arithmetic index on this nearly uniform grid: CasADi's "exact" mode, which refuses it)."""
    g = CupGeometry()
    model = exact_cup_model(g.radius_m, g.height_m)
    fill, tilt = np.linspace(0.0, 1.0, 41), np.linspace(*_TILT_RANGE, 81)
    f, t = np.meshgrid(fill, tilt, indexing="ij")
    values = exact_head_over_lip(f * model.capacity, t, g.radius_m, g.height_m)
    default = ca.interpolant("default_head", "bspline", [fill, tilt], values.ravel(order="F"))
    knots = np.array(np.meshgrid(fill, tilt)).reshape(2, -1)
    rng = np.random.default_rng(1)
    x = np.hstack([np.vstack([rng.uniform(0, 1, 4000), rng.uniform(*_TILT_RANGE, 4000)]), knots,
                   knots + 1e-15, knots - 1e-15])
    x = np.vstack([np.clip(x[0], 0.0, 1.0), np.clip(x[1], *_TILT_RANGE)])
    z = ca.SX.sym("z", 2)

    def value_gradient_hessian(spline):
        out = spline(z)
        fn = ca.Function("d", [z], [out, ca.gradient(out, z), ca.vec(ca.hessian(out, z)[0])]).map(x.shape[1])
        return [np.array(v) for v in fn(x)]

    mine, theirs = value_gradient_hessian(model._head_spline), value_gradient_hessian(default)
    assert all(np.array_equal(a, b) for a, b in zip(mine, theirs))
