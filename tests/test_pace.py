"""The pace belief (belief/pace.py) against independent truths.

- An exact posterior by quadrature on a 20 000-point continuous grid of ln tau: the 64-point grid's
  quantiles agree within one grid step. (Mutation caught: dropping the prior, or the likelihood's
  ``sign``, moves the median by more than a grid step.)
- Consistency: pushes drawn from the model itself with a known tau concentrate the posterior on it.
- Silence, stops and resumes say nothing about the pace: the posterior is unchanged bit for bit."""

from __future__ import annotations

import math

import numpy as np

from belief.pace import PaceBelief, PaceParams


def _exact_quantile(evidence, q, p: PaceParams) -> float:
    ln_tau = np.linspace(math.log(p.lo_s), math.log(p.hi_s), 20000)
    tau = np.exp(ln_tau)
    w = np.exp(-0.5 * ((ln_tau - math.log(p.prior_median_s)) / p.prior_sigma) ** 2)
    for action, r, g in evidence:
        sign = 1.0 if action == "less" else -1.0
        excess = math.log(r) - np.log(g / tau)
        w = w * (p.lapse + (1 - p.lapse) / (1 + np.exp(-p.slope * (sign * excess - math.log(p.tolerance)))))
    c = np.cumsum(w) / w.sum()
    return float(tau[np.searchsorted(c, q)])


def test_grid_quantiles_match_the_exact_posterior():
    p = PaceParams()
    step = math.log(p.hi_s / p.lo_s) / (p.points - 1)
    rng = np.random.default_rng(5)
    for _ in range(20):
        b = PaceBelief(p)
        evidence = [(str(rng.choice(["more", "less"])), float(rng.uniform(3, 30)), float(rng.uniform(5, 200)))
                    for _ in range(int(rng.integers(1, 8)))]
        for e in evidence:
            b.update(*e)
        for q in (0.1, 0.5, 0.9):
            assert abs(math.log(b.quantile(q) / _exact_quantile(evidence, q, p))) <= step, (evidence, q)


def test_pushes_from_a_known_pace_concentrate_the_belief_on_it():
    p = PaceParams()
    rng = np.random.default_rng(11)
    for tau_true in (1.2, 3.0, 8.0):
        b = PaceBelief(p)
        for _ in range(300):
            gap = float(rng.uniform(10, 200))
            rate = float(np.exp(rng.uniform(np.log(0.1), np.log(10.0))) * gap / tau_true)
            b_like = PaceBelief(p)
            b_like.tau = np.array([tau_true])
            p_less = float(b_like.likelihood("less", rate, gap)[0])
            p_more = float(b_like.likelihood("more", rate, gap)[0])
            u = rng.random()
            action = "less" if u < p_less * 0.5 else ("more" if u < 0.5 * (p_less + p_more) else "none")
            b.update(action, rate, gap)
        assert abs(math.log(b.median_s() / tau_true)) < 0.25, (tau_true, b.median_s())
        step = math.exp(math.log(p.hi_s / p.lo_s) / (p.points - 1))     # tau is seldom a grid point
        assert b.quantile(0.05) / step < tau_true < b.quantile(0.95) * step


def test_no_pace_evidence_leaves_the_posterior_unchanged():
    b = PaceBelief()
    before = b.weights.copy()
    for action, r, g in [("none", 10, 50), ("stop", 10, 50), ("resume", 0.0, 50), ("more", 0.2, 50),
                         ("less", 10, 0.5), ("shake", 10, 50)]:
        assert b.update(action, r, g) is False
    np.testing.assert_array_equal(b.weights, before)
    assert b.update("less", 20.0, 40.0) is True
    assert b.median_s() > PaceParams().prior_median_s          # too fast for them: they are slower
