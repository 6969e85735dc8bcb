"""Planner: the NLP's choice against a dense grid search, point-mass accuracy, fallbacks."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from belief.particles import GridBelief
from planner.api import Observation, Planner
from planner.mpc import STOP_UNIT_S, MPCParams, expected_left
from planner.pour_model import simulate_tilt_pour
from scenarios.runner import robot_pour_model
from scenarios.schema import default_scenario_path, load
from sim.cup import CupGeometry


@pytest.fixture(scope="module")
def model():
    return robot_pour_model(load(default_scenario_path()), CupGeometry())


def _belief(kind: str) -> GridBelief:
    b = GridBelief(50.0, 350.0, 1501)
    if kind == "narrow":
        b.logw = -0.5 * ((b.beta - 160.0) / 5.0) ** 2
    elif kind == "wide":
        b.logw = -0.5 * ((b.beta - 200.0) / 60.0) ** 2
    else:  # bimodal
        b.logw = np.logaddexp(-0.5 * ((b.beta - 120.0) / 8.0) ** 2, -0.5 * ((b.beta - 260.0) / 8.0) ** 2)
    b.logw -= np.log(np.exp(b.logw).sum())
    return b


@pytest.mark.parametrize("push_weight, stop_share", [(0.0, 0.0), (4e-3, 0.0), (0.0, 0.9)])
@pytest.mark.parametrize("kind", ["narrow", "wide", "bimodal"])
@pytest.mark.parametrize("x0, tilt", [(0.0, 0.0), (60.0, 1.5)])
def test_tilt_pour_is_near_the_grid_optimum(model, kind, x0, tilt, push_weight, stop_share):
    planner = Planner(model, MPCParams(push_weight=push_weight, stop_share=stop_share))
    b = _belief(kind)
    planner.plan(b, Observation(0.0, x0, 400.0 - x0, tilt))
    betas, weights = b.compressed(planner.mpc.K)
    p = planner.mpc.tilt_parameters(x0, 400.0 - x0, tilt, betas, weights)
    cand = planner.mpc.plan_tilt_pour(p)
    assert cand.cost <= _dense_best(planner.mpc, p) * 1.01 + 1e-4


def _dense_best(mpc, p, tilts: int = 46) -> float:
    """Lowest cost on a dense grid of (extra tilt, stop time) within the rate cap: the truth for the NLP."""
    best = np.inf
    for d in np.linspace(0, mpc.p.max_extra_tilt, tilts):
        for z1 in np.linspace(0, mpc.tilt_ubx[1], 121):
            if float(mpc.tilt_rate([d, z1], p)) > float(p[4]) + 1e-9:
                continue
            best = min(best, float(mpc.tilt_cost([d, z1], p)[0]))
    return best


@pytest.mark.parametrize("push_weight", [0.0, 4e-3])
def test_the_last_grams_of_a_granular_pour_are_found_within_a_small_cap(model, push_weight):
    """Stopped 2.2 g short of a known 88.1 g (the oracle's person 13 of the population, rice): the cap is
    the person's 3 g/s trickle, and rice streams under it only within ~0.03 rad just above 0.1 rad past
    its onset, between two of the coarse grid's tilts; the grid's feasible points there pour nothing and
    the NLP stayed on that flat (cost 0.0034 priced, against 0.0023 on the dense grid). Mutation caught:
    _grid_start without _cap_points. Priced, the plan pours the last grams (stopping short draws a push)."""
    planner = Planner(model, MPCParams(push_weight=push_weight, min_rate_g_s=2.0))
    b = GridBelief(87.9, 88.3, 201)
    betas, weights = b.compressed(planner.mpc.K)
    p = planner.mpc.tilt_parameters(85.94, 314.0, 1.28, betas, weights, 1.0, 4.0, 3.0)
    cand = planner.mpc.plan_tilt_pour(p)
    assert cand.cost <= _dense_best(planner.mpc, p, tilts=91) * 1.01 + 1e-5
    assert float(planner.mpc.tilt_rate([cand.params["extra_tilt"], 0.0], p)) <= 3.0 + 0.05
    if push_weight > 0.0:
        assert cand.cost < planner.mpc.stop_candidate(p).cost and cand.predicted_final_g > 87.5


def test_point_mass_belief_hits_the_target(model):
    planner = Planner(model)
    for target in (120.0, 180.0):
        b = GridBelief(target - 0.5, target + 0.5, 11)
        plan = planner.plan(b, Observation(0.0, 0.0, 400.0, 0.0))
        assert plan.name == "tilt_pour"
        assert abs(plan.predicted_final_g - target) < 1.0
        # The prediction is the model's own roll-out of the chosen primitive (the NLP's spline path, taken
        # by CasADi inputs), and the float path of the 1 kHz tick (bilinear table) agrees to 0.05 g.
        prim = plan.primitive
        again = 1000 * float(simulate_tilt_pour(model, ca.DM(0.4), 0.0, prim.extra_tilt, prim.stop_s))
        assert abs(again - plan.predicted_final_g) < 1e-6
        floats = 1000 * simulate_tilt_pour(model, 0.4, 0.0, prim.extra_tilt, prim.stop_s)
        assert abs(floats - plan.predicted_final_g) < 0.05


def test_stops_when_the_target_is_reached(model):
    planner = Planner(model)
    b = GridBelief(99.5, 100.5, 11)
    plan = planner.plan(b, Observation(0.0, 100.0, 300.0, 0.2))
    assert plan.name == "stop"


def test_forced_failure_falls_back_and_counts(model):
    planner = Planner(model)
    b = _belief("wide")
    good = planner.plan(b, Observation(0.0, 0.0, 400.0, 0.0))
    planner.force_failure = True
    bad = planner.plan(b, Observation(0.1, 0.0, 400.0, 0.0))
    assert bad.fallback and bad.primitive == good.primitive and planner.stats.fallbacks == 1
    fresh = Planner(model)
    fresh.force_failure = True
    first = fresh.plan(b, Observation(0.0, 0.0, 400.0, 0.0))
    assert first.fallback and first.name == "stop"


def test_stalled_granular_stream_chooses_an_unjam_skill(model):
    planner = Planner(model)
    b = _belief("wide")
    plan = planner.plan(b, Observation(0.0, 50.0, 350.0, 1.6, stalled=True))
    assert plan.name in ("shake", "tap")


def test_both_unjam_skills_are_solved_within_their_own_bounds(model):
    """A stall offers shake and tap, each solved within its own primitive's bounds, without a failed solve,
    twice over (the second warm-started). Mutation caught: the solver bounds converted once for all solvers
    instead of per solver (the tap NLP got the shake's three bounds, failed, and its candidate vanished)."""
    from planner.primitives import Shake, Tap
    planner = Planner(model)
    for _ in range(2):
        out = {c.name: c for c in planner.mpc.plan_unjam(2.0, 0.5)}
        assert set(out) == {"shake", "tap"}
        for name, bounds in (("shake", Shake.BOUNDS), ("tap", Tap.BOUNDS)):
            for key, (lo, hi) in bounds.items():
                if key in out[name].params:
                    assert lo - 1e-9 <= out[name].params[key] <= hi + 1e-9, (name, key, out[name].params)
            assert np.isfinite(out[name].cost)
    assert planner.mpc.stats.failures == 0


def test_compression_error_is_bounded(model):
    """Equal-mass bins keep the mean; the expected quadratic cost changes by exactly the within-bin
    variance, which is at most (bin width)^2 / 4 per bin: check both against the full particle set."""
    from belief.particles import ParticleBelief

    b = ParticleBelief(50.0, 350.0, 2000, np.random.default_rng(5))
    from belief.observation import SigmoidGapModel

    for a, x in (("less", 120.0), ("more", 40.0)):
        b.update(SigmoidGapModel(), a, x)
    pts, w = b.compressed(12)
    order = np.argsort(b.beta)
    beta, wt = b.beta[order], b.weights[order]
    for x_final in (80.0, 130.0, 200.0):
        full = float(np.sum(wt * (x_final - beta) ** 2))
        comp = float(np.sum(w * (x_final - pts) ** 2))
        assert comp <= full + 1e-9                       # compression drops the within-bin variance only
        # Bound: sum over bins of mass * (width/2)^2.
        cdf = np.cumsum(wt)
        edges = np.searchsorted(cdf, np.linspace(0, 1, 13)[1:-1]) + 1
        bound = sum(float(np.sum(c_w)) * (float(c_b.max() - c_b.min()) / 2) ** 2
                    for c_b, c_w in zip(np.split(beta, edges), np.split(wt, edges)) if len(c_b))
        assert full - comp <= bound + 1e-9


def test_point_mass_plan_never_predicts_overshoot(model):
    planner = Planner(model)
    for target, x0, tilt in ((120.0, 0.0, 0.0), (150.0, 100.0, 1.5), (200.0, 180.0, 1.6)):
        b = GridBelief(target - 0.5, target + 0.5, 11)
        plan = planner.plan(b, Observation(0.0, x0, 400.0 - x0, tilt))
        assert plan.predicted_final_g <= target + 1.0


def test_tilt_pour_reference_is_continuous_at_the_stop_time(model):
    from planner.primitives import TiltPour

    prim = TiltPour(0.2, 2.0, model)
    ts = np.arange(1.5, 2.6, 0.001)
    w = np.array([prim.twist(t, 1.6, 0.3)[3] for t in ts])
    assert np.max(np.abs(np.diff(w))) < 0.01           # no jump: at most ~3 rad/s^2 at 1 kHz


def test_a_planner_error_never_escapes(model):
    class Broken:
        def compressed(self, k):
            raise ValueError("degenerate belief")

    planner = Planner(model)
    plan = planner.plan(Broken(), Observation(0.0, 10.0, 390.0, 0.5))
    assert plan.fallback and plan.name == "stop"
    assert planner.stats.errors == 1 and planner.stats.fallbacks == 1


def test_exact_cup_spline_matches_the_exact_geometry():
    """The robot's NLP head (cubic B-spline on 41 x 81) against the exact tilted cylinder near the lip."""
    from planner.cup_model import exact_cup_model
    from sim.tilted_cylinder import exact_head_over_lip, exact_onset

    m = exact_cup_model(0.045, 0.11)
    rng = np.random.default_rng(0)
    fills, tilts = np.array([(rng.uniform(0.05, 0.95), rng.uniform(-0.5, 2.2)) for _ in range(1500)]).T
    exacts = exact_head_over_lip(fills * m.capacity, tilts, 0.045, 0.11)    # at once: ~10 ms a point one by one
    checked = 0
    for f, t, exact in zip(fills, tilts, exacts):
        if -0.01 < exact < 0.03:
            assert float(m.head(ca.DM(f * m.capacity), ca.DM(t))) == pytest.approx(exact, abs=2e-4)
            assert m.head(f * m.capacity, t) == pytest.approx(exact, abs=1e-4)
            checked += 1
    assert checked > 200
    fills = np.linspace(0.02, 0.98, 50)
    for f, exact in zip(fills, exact_onset(fills, 0.045, 0.11)):
        assert float(m.onset(ca.DM(f * m.capacity))) == pytest.approx(float(exact), abs=1e-4)
        assert m.onset(f * m.capacity) == pytest.approx(float(exact), abs=1e-4)


def test_priced_pushes_stop_later_on_a_belief_that_straddles_the_amount(model):
    """A belief over 60-70 g with 55 g poured: unpriced, the overshoot penalty stops the pour in the lower
    part of the belief (64 g); priced, the resume push predicted for every target above the stop moves it
    up (65.3 g here). Checks the direction the push price must move the plan, and the cost against g."""
    b = GridBelief(60.0, 70.0, 301)
    x0 = 55.0
    finals = {}
    for w in (0.0, 4e-3):
        planner = Planner(model, MPCParams(push_weight=w))
        betas, weights = b.compressed(planner.mpc.K)
        p = planner.mpc.tilt_parameters(x0, 300.0, 1.2, betas, weights)
        assert planner.mpc.p.push_slope == 46.0
        finals[w] = planner.mpc.plan_tilt_pour(p).predicted_final_g
        stop = planner.mpc.stop_candidate(p)
        unpriced = float(np.sum(weights * (((x0 - betas) / 100.0) ** 2)))
        resume = float(np.sum(weights * 0.5 * (1 + np.tanh(0.5 * 46.0 * ((betas - x0) / betas - 0.005)))))
        assert stop.cost == pytest.approx(unpriced + w * resume, rel=1e-6)       # the documented formula
    assert finals[4e-3] > finals[0.0] + 0.8


def test_the_persons_slowest_stream_raises_the_cap_near_the_target_and_only_there(model):
    """tilt_parameters: the stream cap is remaining / approach, floored by the slowest stream the person
    accepts (joint pace) but never below MPCParams.min_rate_g_s (mutation caught: the learnt slowest stream
    ignored, or allowed under the physical floor)."""
    planner = Planner(model, MPCParams(min_rate_g_s=2.0))
    betas, weights = np.array([100.0, 104.0]), np.array([0.5, 0.5])
    near = lambda slowest: planner.mpc.tilt_parameters(98.0, 300.0, 1.0, betas, weights, 1.0, 3.0, slowest)  # noqa: E731
    assert near(None)[4] == pytest.approx(2.0)            # (2 + 6) / 2 / 3 = 1.33 g/s: the floor
    assert near(5.0)[4] == pytest.approx(5.0)             # the person's trickle is faster than that
    assert near(1.0)[4] == pytest.approx(2.0)             # never below the physical floor
    far = planner.mpc.tilt_parameters(60.0, 300.0, 1.0, betas, weights, 1.0, 3.0, 5.0)
    assert far[4] == pytest.approx((40.0 + 44.0) / 2 / 3.0)   # far from the target the gap rules


def test_the_start_grid_is_the_best_point_within_the_cap_costed_one_by_one(model):
    """_grid_start against an independent truth: each point costed and rated on its own, the cap's points
    found by walking the 0.005 rad line one tilt at a time. For caps that leave none, one, a few and all of
    the grid feasible, the start is the cheapest of the grid's points within the cap and (when the cap cuts
    the grid) the points at the largest tilts whose stream is within 0.3 / 0.6 / 0.9 of the cap, at five stop
    times (inf when there is none); the tilt-pour plan built on it keeps the rate within the cap.
    Mutations caught: the cap mask dropped (the start and then the plan go over the cap), costs written
    to the wrong points, the cost's second output (the predicted amount) taken for the cost or the wrong
    point's amount returned with the start, the cap's
    points left out or placed over their share."""
    mpc = Planner(model).mpc
    b = _belief("wide")
    betas, weights = b.compressed(mpc.K)
    base = mpc.tilt_parameters(60.0, 340.0, 1.5, betas, weights)
    grid = [mpc._grid[:, i] for i in range(mpc._grid.shape[1])]
    rates = np.array([float(mpc.tilt_rate(z, base)) for z in grid])
    line = np.linspace(0.0, mpc.p.max_extra_tilt, 91)
    line_rates = np.maximum.accumulate([float(mpc.tilt_rate([d, 0.0], base)) for d in line])
    caps = np.sort(rates)
    for cap in (caps[0] - 1.0, caps[0], caps[2], float(np.median(caps)), caps[-1] + 1.0):
        p = np.array(base, float)
        p[4] = cap
        start, cost, final = mpc._grid_start(p)
        points = [z for z, r in zip(grid, rates) if r <= cap]
        if len(points) < len(grid):
            tilts = sorted({float(line[k]) for share in (0.3, 0.6, 0.9)
                            for k in [max((j for j in range(91) if line_rates[j] <= share * cap), default=0)] if k})
            points += [np.array([d, t]) for d in tilts for t in np.geomspace(0.02, mpc.tilt_ubx[1], 5)]
        if not points:
            assert cost == np.inf
            continue
        costs = [float(mpc.tilt_cost(z, p)[0]) for z in points]
        i = int(np.argmin(costs))
        assert start == pytest.approx(points[i].tolist(), abs=1e-12) and cost == pytest.approx(costs[i], rel=1e-12)
        assert final == pytest.approx(float(mpc.tilt_cost(points[i], p)[1]), rel=1e-12)
        assert float(mpc.tilt_rate(start, p)) <= cap + 1e-9
        cand = mpc.plan_tilt_pour(p)
        z = [cand.params["extra_tilt"], (cand.params["stop_s"] - float(p[5])) / STOP_UNIT_S]
        assert float(mpc.tilt_rate(z, p)) <= cap + 0.05


def _watch_params(mpc, betas, weights, x0=120.0, slowest=3.0, watch=1.0):
    return mpc.tilt_parameters(x0, 400.0 - x0, 1.2, betas, weights, 1.0, 3.0, slowest, watch=watch)


@pytest.mark.parametrize("push_weight", [0.0, 4e-3])
def test_a_watching_person_rules_out_the_targets_the_bowl_has_passed(model, push_weight):
    """Expected-stop model, q = 1: a watching person whose target is below the bowl would have pushed
    "stop", so the mass the belief puts below x_0 cannot change a plan's cost: two beliefs alike above x_0
    but with 3e-9 and 30 % of their mass below it cost the same (mutation caught: the truncation dropped,
    i.e. the lag charged for targets already passed in silence, which slowed the streams of the 0.4.0
    expect_stop). With q = 0 the model is the plain expected error and the passed mass counts. Priced, the
    resume term is weighed by the same watched weights (mutation caught: push_w = weights)."""
    mpc = Planner(model, MPCParams(stop_share=0.9, push_weight=push_weight)).mpc
    betas = np.r_[[40.0, 60.0, 80.0], np.linspace(140.0, 300.0, mpc.K - 3)]
    ahead = np.full(mpc.K - 3, 1.0 / (mpc.K - 3))
    w_a, w_b = np.r_[[1e-9] * 3, ahead], np.r_[[0.1] * 3, 0.7 * ahead]
    z = [0.2, 0.8]
    assert 140.0 < float(mpc.tilt_cost(z, _watch_params(mpc, betas, w_a))[1]) < 300.0   # ends among the targets
    def cost(w, q):                      # the robot's own caps (from its whole belief) kept as w_a's
        p = _watch_params(mpc, betas, w_a, watch=q)
        p[6 + mpc.K:6 + 2 * mpc.K] = w
        return float(mpc.tilt_cost(z, p)[0])
    assert cost(w_a, 1.0) == pytest.approx(cost(w_b, 1.0), rel=1e-4)     # the step's tail: s(-4.6) at 100 g
    assert abs(cost(w_a, 0.0) - cost(w_b, 0.0)) > 0.1 * cost(w_a, 0.0)
    # q is the NLP's parameter, not a constant, and the silence up to x_0 lowers it: the cost is linear in the
    # watching share, which is q's posterior q m / (q m + 1 - q), m the mass ahead of x_0 (0.7 for w_b); the
    # step is evaluated as documented (mutation caught: the prior q used as it is)
    m = float(np.sum(w_b * 0.5 * (1.0 + np.tanh(0.5 * 46.0 * (betas - 120.0) / betas))))
    assert m == pytest.approx(0.7, abs=0.01)
    for q in (0.5, 0.9):
        q_post = q * m / (q * m + 1.0 - q)
        assert cost(w_b, q) == pytest.approx(cost(w_b, 0.0) + q_post * (cost(w_b, 1.0) - cost(w_b, 0.0)), rel=1e-6)


def test_a_watching_person_slows_a_fast_stream_before_stopping_it(model):
    """q = 1: the stream at arrival is at most PACE_TOLERANCE x the person's slowest stream, whatever the
    plan streams, so the lag error (the only error of a pour that ends past every target) stops growing with
    the plan's stream there: a faster person trickle (a larger slowest stream) costs more lag. Mutation
    caught: the watched arrival cap removed (the lag then grows with the plan's stream, not the person's)."""
    mpc = Planner(model, MPCParams(stop_share=0.9, min_rate_g_s=1.0)).mpc     # the slowest stream is not floored
    betas = np.linspace(150.0, 200.0, mpc.K)
    w = np.full(mpc.K, 1.0 / mpc.K)
    z = [0.3, 2.0]                                    # a long pour: it passes every target
    lag_only = lambda slowest: float(mpc.tilt_cost(z, _watch_params(mpc, betas, w, slowest=slowest))[0])  # noqa: E731
    p = _watch_params(mpc, betas, w)
    assert float(mpc.tilt_cost(z, p)[1]) > 230.0 and float(mpc.tilt_rate(z, p)) > 4.5 * 1.5
    # the robot's own cap when the bowl reaches beta_i (it slows near the top of its belief), then the person's
    arrive = lambda s: np.clip(expected_left(betas, w, betas) / 3.0, s, mpc.p.max_rate_g_s)  # noqa: E731
    lag = lambda s: float(np.sum(w * (np.minimum(arrive(s), 1.5 * s) * mpc.p.stop_lag_s / 100.0) ** 2)  # noqa: E731
                          * (1.0 + mpc.p.overshoot_weight))
    time_and_tilt = mpc.p.time_weight * float(p[5] + 10.0 * z[1]) + mpc.p.tilt_weight * z[0] ** 2
    for slowest in (2.0, 3.0, 6.0):
        assert lag_only(slowest) == pytest.approx(lag(slowest) + time_and_tilt, rel=0.01)


def test_the_watch_share_starts_at_the_prior_and_is_one_once_the_person_pushed():
    """RobotStack._watch: expect_stop's prior until the first push of the session, then 1; None when off."""
    import types

    from scenarios import robot as robot_mod
    from scenarios.robot import RobotConfig
    stack = types.SimpleNamespace(cfg=RobotConfig(expect_stop=0.9), learn=types.SimpleNamespace(evidence=[]))
    watch = robot_mod.RobotStack._watch
    assert watch(stack) == 0.9
    stack.learn.evidence.append((1.0, "less", 40.0))
    assert watch(stack) == 1.0
    stack.cfg = RobotConfig(expect_stop=0.0)
    assert watch(stack) is None
    from scenarios.robot import resolved
    assert resolved(RobotConfig()).expect_stop == 0.9 and resolved(RobotConfig(policy="point_estimate")).expect_stop == 0.0


def test_a_belief_wholly_below_the_bowl_keeps_the_watched_cost_finite(model):
    """Every hypothesis far below x_0 (the step is ~0 for all of them): the watched weights keep the belief's
    own shape (the 1e-6 guard; without it 0/0 and NaN), at q = 0.9 and 1."""
    mpc = Planner(model, MPCParams(stop_share=0.9, push_weight=4e-3)).mpc
    betas = np.linspace(50.0, 60.0, mpc.K)
    w = np.full(mpc.K, 1.0 / mpc.K)
    for q in (0.9, 1.0):
        p = mpc.tilt_parameters(150.0, 250.0, 1.2, betas, w, 1.0, 3.0, 3.0, watch=q)
        for z in ([0.0, 0.0], [0.2, 0.8]):
            assert np.isfinite(float(mpc.tilt_cost(z, p)[0]))
        assert np.isfinite(mpc.stop_candidate(p).cost)


def test_the_observations_watch_share_reaches_the_planner(model):
    """planner.api: Observation.watch is the NLP's q (mutation caught: the planner always given None, i.e.
    MPCParams.stop_share): a belief straddling the bowl plans at different costs for q = 0 and q = 1."""
    costs = {}
    for q in (0.0, 1.0):
        planner = Planner(model, MPCParams(stop_share=0.9))
        b = _belief("wide")
        plan = planner.plan(b, Observation(0.0, 150.0, 250.0, 1.2, watch=q))
        costs[q] = plan.cost
    assert abs(costs[0.0] - costs[1.0]) > 1e-3 * max(abs(costs[0.0]), abs(costs[1.0]))
