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


def test_the_robot_reads_a_less_at_the_fastest_stream_after_the_push_began():
    """The first reading of a "less" waits for the stream the person saw to reach the scale, and is read at
    its peak (mutation caught: reading it at once at the lagging rate)."""
    from scenarios import schema
    from scenarios.runner import build

    s = schema.load(schema.default_scenario_path()).replace("robot", pace_model="joint")
    _, robot, _ = build(s)
    seen = []
    robot.belief = SimpleNamespace(update=lambda model, action, x_e, rate_g_s=None: seen.append((action, rate_g_s)))
    robot.observer = SimpleNamespace(rate_g_s=2.0, poured_g=50.0, measure_delay_s=0.45)
    dt, t = 0.001, 5.0
    robot._track_onset(t, True)                       # the push begins; the scale still shows 2 g/s
    for k in range(1, 200):                           # the stream the person saw arrives: up to 9 g/s
        t += dt
        robot.observer.rate_g_s = 2.0 + 7.0 * min(k / 150, 1.0)
        robot._track_onset(t, True)
    robot._push_evidence = 0
    robot._joint_evidence(t, "less", 50.0, first=True)
    assert seen == []                                 # 0.2 s after the onset: not yet
    for _ in range(300):                              # the person's push slows the stream again
        t += dt
        robot.observer.rate_g_s = max(robot.observer.rate_g_s - 0.03, 1.0)
        robot._track_onset(t, True)
        if robot._pending_less is not None and t >= robot._pending_less[1]:
            robot._apply_pending_less()
    assert len(seen) == 1 and seen[0][0] == "less"
    assert abs(seen[0][1] - 9.0) < 1e-9               # the peak, not the 1-2 g/s of later
