"""The MPC's roll-out of a tilt-pour (planner.pour_model.simulate_tilt_pour) against independent truths: the
tilt law integrated in fine explicit steps, and the whole roll-out integrated in fine explicit steps."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from planner import pour_model
from planner.api import Planner
from planner.mpc import MPCParams
from planner.pour_model import (approach_rate, onset_tilt, return_rate, simulate_tilt_pour,
                                simulate_tilt_pour_euler, tilt_step)
from scenarios.runner import robot_pour_model
from sim.cup import CupGeometry
from sim.materials import BUILTIN

CUP = CupGeometry()
CAPACITY_M3 = math.pi * CUP.radius_m ** 2 * CUP.height_m


def _model(name: str, head_model: str = "exact"):
    return dataclasses.replace(robot_pour_model({"material": {"name": name}}, CUP), head_model=head_model)


def _fine_tilt(law, tilt: float, dt: float, n: int = 20000) -> float:
    h = dt / n
    for _ in range(n):
        tilt += law(tilt) * h
    return tilt


@pytest.mark.parametrize("returning", [False, True])
def test_the_tilt_step_is_the_tilt_law_integrated_exactly(returning):
    """tilt_step against the tilt law (approach: r tanh((T - theta) / (r tau)); return: the same towards 0)
    integrated in 20 000 explicit steps, from far below and above the target, for steps from a tenth of tau
    to ten times it (where one explicit step oscillates or diverges). Mutations caught: the decay as
    exp(-dt tau), the width a = r / tau, the sign of the error. (The two laws' widths r tau are both 0.2 rad
    here, so the return law's r and tau taken for the approach's is equivalent; its tau in the roll-out's
    decays is caught below.)"""
    p = _model("rice")
    rng = np.random.default_rng(3)
    tau = p.return_tau_s if returning else p.tilt_tau_s
    for _ in range(12):
        target = 0.0 if returning else rng.uniform(0.2, 1.8)
        tilt0 = rng.uniform(-0.3, 2.2)
        dt = tau * rng.choice([0.1, 1.0, 3.0, 10.0])
        law = (lambda th: return_rate(p, th)) if returning else (lambda th, T=target: approach_rate(p, th, T))
        exact = tilt_step(p, target, tilt0, math.exp(-dt / tau), returning=returning)
        assert exact == pytest.approx(_fine_tilt(law, tilt0, dt), abs=2e-4)


def _draws(p, n: int, rng: np.random.Generator):
    """Starts the MPC sees: upright, part-way to the onset, or near a pour tilt; extra tilts and stop times
    over the NLP's bounds (stop times counted from the onset, as the NLP does)."""
    for _ in range(n):
        cup = rng.uniform(0.1, 0.95) * CAPACITY_M3 * p.density_kg_m3
        onset = onset_tilt(p, cup)
        kind = rng.integers(3)
        tilt0 = 0.0 if kind == 0 else (rng.uniform(0.0, onset) if kind == 1 else onset + rng.uniform(-0.1, 0.4))
        extra = rng.uniform(0.0, 0.45)
        reach = max(onset - tilt0, 0.0) / p.tilt_rate_max
        yield cup, tilt0, extra, reach + rng.uniform(0.0, 25.0) * rng.uniform()


def _fine(p, cup, tilt0, extra, t_stop, n: int) -> float:
    """The pour integrated in n + 0.4 n explicit steps, extrapolated (Richardson: the explicit step's error is
    first order, so 2 E(n) - E(n / 2) cancels it), in g."""
    fine, half = (1000 * simulate_tilt_pour_euler(p, cup, tilt0, extra, t_stop, n_hold=k, n_return=2 * k // 5)
                  for k in (n, n // 2))
    return 2.0 * fine - half


def test_the_rollout_is_ten_times_closer_to_the_fine_integration_than_the_explicit_steps_it_replaced():
    """Every built-in material, 20 starts each: the roll-out's 24 steps against the same pour integrated in
    2000 + 800 explicit steps, extrapolated (converged: from twice as many steps it moves by < 0.1 g on the
    draws checked). Measured when built: |error| p90 1.2 g and p99 8 g here, against 16 g and 63 g for the
    40 + 16 explicit steps the MPC used up to 0.4.8 (the bounds leave about 1.5x). Mutations caught: the
    stream at the step's start tilt instead of its middle, the contents' half-step predictor left out, the
    target at the start contents, one pour step instead of POUR_STEPS, the return blend left out, the
    return law's decay at the approach law's tau, the approach time zero (the stop time all pouring), the
    half-step tilt taken at the step's end."""
    rng = np.random.default_rng(11)
    new, old = [], []
    for name in sorted(BUILTIN):
        p = _model(name)
        for k, (cup, tilt0, extra, t_stop) in enumerate(_draws(p, 20, rng)):
            ref = _fine(p, cup, tilt0, extra, t_stop, 2000)
            if k == 0:   # the reference has converged
                assert _fine(p, cup, tilt0, extra, t_stop, 4000) == pytest.approx(ref, abs=0.1)
            new.append(1000 * simulate_tilt_pour(p, cup, tilt0, extra, t_stop) - ref)
            old.append(1000 * simulate_tilt_pour_euler(p, cup, tilt0, extra, t_stop) - ref)
    new, old = np.abs(new), np.abs(old)
    print(f"new p50 {np.median(new):.2f} p90 {np.percentile(new, 90):.2f} p99 {np.percentile(new, 99):.2f} max {new.max():.2f}; "
          f"old p50 {np.median(old):.2f} p90 {np.percentile(old, 90):.2f} p99 {np.percentile(old, 99):.2f} max {old.max():.2f}")
    assert np.percentile(new, 90) < 2.0 and np.percentile(new, 99) < 12.0
    assert np.percentile(new, 90) < 0.2 * np.percentile(old, 90)


@pytest.mark.parametrize("name", ["water", "rice"])
def test_the_symbolic_rollout_is_the_float_rollout(name):
    """The NLP's roll-out (CasADi symbols) and the float one are one definition: with the closed-form side-wall
    head (no spline against table) they agree to rounding, at bounds the line search may probe too (a
    negative stop time, an extra tilt past its bounds, an empty cup). Mutations caught: a float-only branch
    (math.exp where the step is symbolic, a target dropped on the symbolic path)."""
    p = _model(name, "side_wall")
    x = ca.SX.sym("x", 4)
    f = ca.Function("roll", [x], [simulate_tilt_pour(p, x[0], x[1], x[2], x[3])])
    rng = np.random.default_rng(5)
    cases = [tuple(d) for d in _draws(p, 10, rng)] + [(0.3, 0.0, 0.2, -1.0), (0.3, 0.5, 2.0, 8.0),
                                                        (0.0, 1.2, 0.3, 5.0), (0.2, 1.0, -1.5, 3.0)]
    for args in cases:
        assert float(f(args)) == pytest.approx(float(simulate_tilt_pour(p, *args)), rel=1e-9, abs=1e-12)


def test_the_rollout_conserves_the_cups_contents():
    """Nothing poured from upright in no time (the stop candidate), never more than the cup holds, never a
    negative amount, even by a steep pour long enough to empty it; a liquid, which the model lets run dry,
    pours what it held (to 0.1 g). Mutations caught: the step's cap at the contents removed (the last steps
    pour grams the cup no longer holds), a negative stream left in."""
    for name in sorted(BUILTIN):
        p = _model(name)
        cup = 0.8 * CAPACITY_M3 * p.density_kg_m3
        assert 0.0 <= simulate_tilt_pour(p, cup, 0.0, 0.2, 0.0) < 1e-6
        rng = np.random.default_rng(7)
        for c, tilt0, extra, t_stop in _draws(p, 20, rng):
            assert 0.0 <= simulate_tilt_pour(p, c, tilt0, extra, t_stop) <= c + 1e-12
        emptied = simulate_tilt_pour(p, cup, 0.0, 1.5, 400.0)
        assert 0.0 <= emptied <= cup + 1e-12
        if not p.granular:
            assert emptied == pytest.approx(cup, abs=1e-4)


@pytest.mark.xfail(strict=True, reason="known (review of 0.4.9): a step that would empty a granular cup takes "
                                       "all of it, where the model's stream stops at a residue (0.3-13 g)")
@pytest.mark.parametrize("name", sorted(n for n in BUILTIN if _model(n).granular))
def test_a_pour_that_empties_a_granular_cup_leaves_the_residue_the_fine_integration_leaves(name):
    """A granular stream stops before the cup is empty (no stream where the tilt is below the onset of what
    is left); integrated finely, a steep pour long enough to empty the cup leaves that residue (beans ~13 g
    of 420 g, rice ~2 g). The roll-out's long last steps cap what they pour at the contents, not at the
    contents above the residue, so they pour it too: the planner over-predicts a pour that would empty the
    cup, which matters only for a target within the residue of everything the cup holds. Strict: this fails
    the day the roll-out caps at the residue, and the mark comes off then."""
    p = _model(name)
    cup = 0.8 * CAPACITY_M3 * p.density_kg_m3
    for extra, t_stop in ((0.6, 40.0), (1.5, 400.0)):
        ref = _fine(p, cup, 0.0, extra, t_stop, 8000)
        assert 1000 * simulate_tilt_pour(p, cup, 0.0, extra, t_stop) == pytest.approx(ref, abs=0.1)


def test_the_mpc_rolls_out_with_the_scheme_it_is_asked_for():
    """MPCParams.rollout picks the roll-out in the NLP: the tilt-pour cost's predicted amount is the chosen
    function's, for each (a switch that ignored the key would make one of them differ). An unknown scheme and
    a box the start grids cannot span (an infinite or NaN tilt bound repeated the line of tilts: review of
    session 21) are refused with the key's name."""
    p = _model("rice")
    for rollout, fn in (("exact_tilt", simulate_tilt_pour), ("euler", simulate_tilt_pour_euler)):
        mpc = Planner(p, MPCParams(rollout=rollout)).mpc
        betas, weights = np.full(mpc.K, 150.0), np.full(mpc.K, 1.0 / mpc.K)
        par = mpc.tilt_parameters(20.0, 300.0, 0.3, betas, weights)
        z = [0.2, 0.4]
        final = float(mpc.tilt_cost(z, par)[1])
        stop_s = float(par[5]) + 10.0 * z[1]
        direct = 20.0 + 1000.0 * float(fn(p, ca.DM(0.3), 0.3, z[0], stop_s))
        assert final == pytest.approx(direct, rel=1e-12)
    with pytest.raises(ValueError, match="rollout"):
        MPCParams(rollout="rk4")
    for key, bad in (("max_extra_tilt", math.inf), ("max_extra_tilt", math.nan), ("max_stop_s", 0.0)):
        with pytest.raises(ValueError, match=f"MPCParams.{key} = {bad!r}: must be a finite number > 0"):
            MPCParams(**{key: bad})
    assert pour_model.APPROACH_STEPS + pour_model.POUR_STEPS + len(pour_model.RETURN_STEPS_S) == 24
