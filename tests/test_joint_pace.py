"""The pace learnt jointly with beta (belief.pace.JointPaceParams in belief.particles.ParticleBelief).

Independent truths:
- the push law by hand at points where it is known in closed form;
- the exact posterior over (beta, ln tau, ln slowest) on a dense 3-D grid with the clipped log-normal prior
  put on it exactly (tails at the edges): the particles' marginals agree within their Monte Carlo error.
  (Mutations caught: the particles' pace dimensions not carried through the sort or the resampling, a
  likelihood with the wrong sign, or "less" read through the gap model, move the marginals far off.)
- the robot reads a "less" at the fastest stream the scale shows after the push began, not at the lagging
  rate when the classifier reads it (RobotStack._joint_evidence).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
from scipy.stats import norm

from belief.observation import SigmoidGapModel
from belief.pace import JointPaceParams
from belief.particles import ParticleBelief
from scenarios.less_readings import LessReadings

P = JointPaceParams()


def _s(z: float) -> float:
    return 1.0 / (1.0 + math.exp(-z))


def test_the_push_law_at_known_points():
    beta, tau, slowest = np.array([100.0]), np.array([2.0]), np.array([3.0])
    # gap 60 g over 2 s: wanted 30 g/s; a stream exactly a = 1.5 times that sits on the sigmoid's centre
    got = P.likelihood("less", 45.0, beta, 40.0, tau, slowest)[0]
    pace = P.lapse + (1 - P.lapse) * 0.5
    want = P.noise / 3 + (1 - P.noise) * _s(P.passed_slope * 0.6) * pace
    assert abs(got - want) < 1e-12
    # near the target the slowest stream rules: gap 1 g over 2 s is 0.5 g/s, but the person wants >= 3 g/s
    more = P.likelihood("more", 1.0, beta, 99.0, tau, slowest)[0]
    pace = P.lapse + (1 - P.lapse) * _s(P.slope * (math.log(3.0 / 1.0) - math.log(P.tolerance)))
    assert abs(more - (P.noise / 3 + (1 - P.noise) * _s(P.passed_slope * 0.01) * pace)) < 1e-12
    # a target the bowl has passed explains a more/less only by the floor
    assert P.likelihood("less", 30.0, beta, 150.0, tau, slowest)[0] < P.noise / 3 + 1e-6


def _grid_posterior(lo, hi, evidence, gap_model):
    beta = np.linspace(lo, hi, 351)
    ln_t = np.linspace(math.log(P.tau_lo_s), math.log(P.tau_hi_s), 61)
    ln_s = np.linspace(math.log(P.slowest_lo_g_s), math.log(P.slowest_hi_g_s), 51)

    def prior(ln_x, median, sigma):           # the clipped log-normal, cell by cell, tails in the edge cells
        edges = np.concatenate([[-np.inf], 0.5 * (ln_x[1:] + ln_x[:-1]), [np.inf]])
        return np.diff(norm.cdf((edges - math.log(median)) / sigma))

    w = (prior(ln_t, P.tau_median_s, P.tau_sigma)[:, None] * prior(ln_s, P.slowest_median_g_s, P.slowest_sigma)[None, :])
    w = np.broadcast_to(w, (len(beta),) + w.shape).copy()
    B = beta[:, None, None] * np.ones_like(w)
    T = np.exp(ln_t)[None, :, None] * np.ones_like(w)
    S = np.exp(ln_s)[None, None, :] * np.ones_like(w)
    for action, x_e, rate in evidence:
        if P.speaks_to(action, rate):
            w *= P.likelihood(action, rate, B, x_e, T, S)
        else:
            w *= gap_model.likelihood(action, beta, x_e)[:, None, None]
    w /= w.sum()
    return beta, np.exp(ln_t), np.exp(ln_s), w


def _wquantile(x, w, q):
    o = np.argsort(x)
    return float(x[o][np.searchsorted(np.cumsum(w[o]), q)])


def test_particle_marginals_match_the_exact_joint_posterior():
    gap_model = SigmoidGapModel()
    # a slow person: "less" early at fast streams, a "more" while a slow stream flows, a resume, then a stop
    evidence = [("less", 15.0, 20.0), ("less", 40.0, 12.0), ("less", 60.0, 8.0), ("more", 75.0, 1.6),
                ("resume", 78.0, 0.0), ("stop", 82.0, 3.0)]
    beta, tau, slowest, w = _grid_posterior(30.0, 380.0, evidence, gap_model)
    wb, wt, ws = w.sum(axis=(1, 2)), w.sum(axis=(0, 2)), w.sum(axis=(0, 1))
    b = ParticleBelief(30.0, 380.0, 40000, np.random.default_rng(3), pace=P)
    for action, x_e, rate in evidence:
        b.update(gap_model, action, x_e, rate_g_s=rate)
    assert b.resamples >= 2                    # the pace dimensions went through resampling
    # a fifth of the mass lies in a long tail above 100 g (the stop's noise floor): the mean and p90 carry
    # the Monte Carlo error of that tail (seeds 3-5: mean 105.3-107.3 g, p90 181-195 g; grid 106.4, 189)
    mean_grid = float(wb @ beta)
    assert abs(b.mean() - mean_grid) < 0.02 * mean_grid, (b.mean(), mean_grid)
    for q, tol in ((0.1, 1.5), (0.5, 1.5), (0.9, 0.08 * _wquantile(beta, wb, 0.9))):
        assert abs(b.quantile(q) - _wquantile(beta, wb, q)) < tol, q
        t_p, s_p = b.pace_quantiles(q)
        assert abs(math.log(t_p / _wquantile(tau, wt, q))) < 0.1, (q, t_p, _wquantile(tau, wt, q))
        assert abs(math.log(s_p / _wquantile(slowest, ws, q))) < 0.1, (q, s_p, _wquantile(slowest, ws, q))
    # and the evidence did say something about the pace: the posterior tau is well above the prior's 3 s
    assert b.pace_quantiles(0.5)[0] > 4.0


def test_without_a_pace_the_update_is_the_gap_models():
    gap_model = SigmoidGapModel()
    a = ParticleBelief(30.0, 380.0, 2000, np.random.default_rng(1))
    b = ParticleBelief(30.0, 380.0, 2000, np.random.default_rng(1))
    a.update(gap_model, "less", 40.0)
    b.update(gap_model, "less", 40.0, rate_g_s=12.0)
    np.testing.assert_array_equal(a.weights, b.weights)
    assert a.pace_quantiles(0.5) is None


def test_a_less_is_read_at_the_peak_of_its_own_window():
    """scenarios.less_readings: a first "less" waits until the stream the person saw reaches the scale and
    is read at the peak since its push began; a new push or a new action meanwhile opens its own window and
    flushes nothing (mutations caught, found by review: a waiting less read at the next push's peak, read
    early when the next reading came, or a later less read at an old window's peak)."""
    r = LessReadings(wait_s=0.45)
    dt, t = 0.001, 0.0
    r.onset(t, 2.0)                                   # push A: the scale still shows 2 g/s
    due = []
    for k in range(1, 1000):
        t = k * dt
        rate = 2.0 + 7.0 * min(k / 150, 1.0) if t < 0.3 else 1.0    # A's stream arrives (9 g/s), then slows
        if k == 100:
            assert r.read(t, 50.0) is None            # A's less is read at 0.1 s: it waits
        if k == 400:
            r.onset(t, rate)                          # push B begins at 0.4 s, before A's reading is due
            assert r.read(t, 55.0) is None            # and B's own less waits in B's window
        due += [(round(t, 3), x, peak) for x, peak in r.see(t, rate)]
    assert due[0][1:] == (50.0, 9.0) and 0.45 <= due[0][0] <= 0.452      # A at its own peak, when due
    assert due[1][1:] == (55.0, 1.0) and 0.85 <= due[1][0] <= 0.852      # B at B's peak
    # a less read after its window is read at once, at that window's peak
    r.onset(2.0, 3.0)
    r.see(2.1, 7.0)
    assert r.read(2.6, 60.0) == 7.0
    assert r.flush() == []


def test_the_robot_waits_for_a_less_and_replans_on_it():
    """The learn stage's wiring (scenarios.learn): with the joint pace the first less is not evidence when
    read, but once due, at the peak, and the stack asks for a replan then."""
    from scenarios import schema
    from scenarios.learn import Learnt
    from scenarios.runner import build

    s = schema.load(schema.default_scenario_path()).replace("robot", pace_model="joint")
    _, robot, _ = build(s)
    learn = robot.learn
    seen = []
    learn.belief.update = lambda model, action, x_e, rate_g_s=None: seen.append((action, rate_g_s))
    learn.observer = SimpleNamespace(rate_g_s=2.0, poured_g=50.0, measure_delay_s=0.45)
    t = 5.0
    learn.track_onset(t, True)
    learn.joint_evidence(t + 0.1, "less", 50.0, first=True)
    assert seen == []
    learn.observer.rate_g_s = 9.0
    assert not learn.apply_less(learn.less_readings.see(t + 0.3, 9.0))
    assert seen == []
    assert learn.apply_less(learn.less_readings.see(t + 0.46, 4.0))
    assert seen == [("less", 9.0)]
    robot.plan_client.next_t = 99.0
    robot._take_learnt(t + 0.46, Learnt(np.zeros(6), np.zeros(6), True, None, replan=True))
    assert robot.plan_client.next_t == t + 0.46
    learn.joint_evidence(t + 0.5, "more", 51.0, first=True)        # any other push: at once, at the rate now
    assert seen[-1] == ("more", 9.0)


def test_point_beliefs_ignore_the_joint_pace():
    """The baselines' one-number beliefs have no pace: pace_model = "joint" leaves their updates as they are
    (found by review: they were called with a rate they do not take)."""
    from scenarios import schema
    from scenarios.runner import build

    s = schema.load(schema.default_scenario_path()).replace("robot", pace_model="joint", policy="point_estimate")
    _, robot, _ = build(s)
    assert not robot._joint_pace


def _first_at_or_past(values: np.ndarray, w: np.ndarray, q: float) -> float:
    """The value where the weights, summed one by one in the values' order, first reach q (the last if
    they never do): pace_quantiles' definition, without numpy's cumsum, searchsorted or a kept order."""
    order = sorted(range(len(values)), key=lambda i: (values[i], i))
    total = 0.0
    for i in order:
        total += w[i]
        if total >= q:
            return float(values[i])
    return float(values[order[-1]])


def test_pace_quantiles_follow_the_particles_as_they_move_and_reweigh():
    """pace_quantiles keeps each dimension's sort apart from the weights (it changes only where particles
    move): after a reweighing, a resample and a reweighing again, each answer is the weighted quantile
    computed afresh, exactly. Mutations caught: the kept order not refreshed when the particles move (its key
    without the values), tau's order used for the slowest stream. Particles clipped at a bound tie: the reference sums
    them in index order, np.argsort (not stable) in its own; the sums could differ in a last bit, which
    changes the answer only where q falls within that bit of a partial sum (not for these seeds)."""
    gap_model = SigmoidGapModel()
    b = ParticleBelief(30.0, 380.0, 3000, np.random.default_rng(5), pace=P)
    steps = [("less", 20.0, 15.0), ("less", 60.0, 8.0), ("more", 75.0, 1.6), ("stop", 82.0, 3.0)]
    seen_resamples = set()
    for action, x_e, rate in steps:
        b.update(gap_model, action, x_e, rate_g_s=rate)
        seen_resamples.add(b.resamples)
        w = b.weights
        for q in (0.1, 0.5, 0.9):
            assert b.pace_quantiles(q) == (_first_at_or_past(b.tau, w, q), _first_at_or_past(b.slowest, w, q))
    assert len(seen_resamples) >= 2                # asked both before and after the particles moved


def test_a_new_pour_applies_held_learning_before_the_waiting_less():
    """LearnStage.new_pour runs the updates a tick held (``step(defer=True)``, for a planner process) before
    it reads a "less" still waiting, as a tick that learnt at once would have: the held "more" first, then the
    flushed "less". Independent truth: the same two updates, one after the other, on a copy of the belief
    (its random state included). Mutation caught: new_pour without apply_pending (the waiting "less" read
    first, the held "more" left pending: review, session 27); RobotStack.close not applying what a last tick
    held (a driver that never called after_tick)."""
    import copy

    from scenarios import schema
    from scenarios.runner import build

    _, robot, _ = build(schema.load(schema.default_scenario_path()).replace("robot", pace_model="joint"))
    learn = robot.learn
    learn.observer = SimpleNamespace(rate_g_s=9.0, poured_g=50.0, measure_delay_s=0.45)
    t = 5.0
    learn.track_onset(t, True)
    learn.joint_evidence(t + 0.1, "less", 50.0, first=True)            # waits for the scale
    assert len(learn.less_readings.waiting) == 1
    reference = copy.deepcopy(learn.belief)
    learn._holding = True                      # what step(defer=True) does around a push it reads
    learn.joint_evidence(t + 0.2, "more", 52.0, first=True)
    learn._holding = False
    assert len(learn.pending) == 1
    learn.new_pour()
    assert learn.pending == [] and learn.less_readings.waiting == []
    reference.update(learn.obs_model, "more", 52.0, rate_g_s=9.0)
    reference.update(learn.obs_model, "less", 50.0, rate_g_s=9.0)
    assert np.array_equal(learn.belief.beta, reference.beta)
    assert np.array_equal(learn.belief.weights, reference.weights)
    learn._holding = True                      # a last tick's held push, its driver gone without after_tick
    learn.joint_evidence(t + 0.3, "more", 53.0, first=False)
    learn._holding = False
    robot.close()                              # RobotStack.close applies it: the summary's belief is whole
    reference.update(learn.obs_model, "more", 53.0, rate_g_s=9.0)
    assert learn.pending == [] and np.array_equal(learn.belief.weights, reference.weights)
