"""The lapse dimension (belief/lapse.py): exact on the grid, particles on the grid, and what it is for."""

from __future__ import annotations

import numpy as np
import pytest

from belief.lapse import LapsePrior, uniform_share
from belief.observation import SigmoidGapModel
from belief.particles import GridBelief, ParticleBelief

MODEL = SigmoidGapModel()
RATIONAL = [("more", 10.0), ("more", 40.0), ("less", 110.0), ("less", 125.0), ("stop", 148.0), ("stop", 149.0)]


def test_grid_with_lapse_is_exact_bayes_over_beta_and_eps():
    """Independent truth: the product of mixture likelihoods on a (level, beta) table, marginalised once."""
    prior = LapsePrior()
    grid = GridBelief(50.0, 350.0, 1501, lapse=prior)
    seq = RATIONAL + [("less", 20.0), ("resume", 150.0)]
    for a, x in seq:
        grid.update(MODEL, a, x)
    eps = np.asarray(prior.levels)[:, None]
    joint = np.tile(prior.probabilities[:, None], (1, len(grid.beta)))
    for a, x in seq:
        joint = joint * ((1 - eps) * MODEL.likelihood(a, grid.beta, x) + eps * uniform_share(a))
    joint /= joint.sum()
    np.testing.assert_allclose(grid.weights, joint.sum(axis=0), rtol=1e-9, atol=1e-15)
    assert grid.lapse_mean() == pytest.approx(float(np.sum(joint * eps)), rel=1e-9)


def test_particles_with_lapse_follow_the_grid():
    prior = LapsePrior()
    grid = GridBelief(50.0, 350.0, 3001, lapse=prior)
    pf = ParticleBelief(50.0, 350.0, 5000, np.random.default_rng(3), lapse=prior)
    rng = np.random.default_rng(4)
    seq = RATIONAL[:4] + [(str(rng.choice(["more", "less"])), float(rng.uniform(20, 120))) for _ in range(6)]
    for a, x in seq:
        grid.update(MODEL, a, x)
        pf.update(MODEL, a, x)
    assert pf.resamples >= 1                      # the joint survives resampling (eps moves with beta)
    assert abs(pf.mean() - grid.mean()) < 4.0
    assert pf.lapse_mean() == pytest.approx(grid.lapse_mean(), abs=0.03)
    edges = np.linspace(50, 350, 31)
    hp, _ = np.histogram(pf.beta, edges, weights=pf.weights)
    hg, _ = np.histogram(grid.beta, edges, weights=grid.weights)
    assert 0.5 * np.abs(hp - hg).sum() < 0.06


def test_random_pushes_raise_the_lapse_and_keep_the_belief_wide():
    """A noisy person's random more/less at random amounts: with the lapse dimension the posterior
    learns a large eps and keeps a wide belief; with the fixed noise floor it collapses."""
    rng = np.random.default_rng(8)
    plain, robust = GridBelief(50.0, 350.0, 1501), GridBelief(50.0, 350.0, 1501, lapse=LapsePrior())
    for _ in range(25):
        a, x = str(rng.choice(["more", "less"])), float(rng.uniform(20.0, 200.0))
        plain.update(MODEL, a, x)
        robust.update(MODEL, a, x)
    assert robust.lapse_mean() > 0.45
    width = lambda b: b.quantile(0.95) - b.quantile(0.05)  # noqa: E731
    assert width(robust) > 1.5 * width(plain)          # 106 g against 55 g here


def test_a_consistent_person_drives_the_lapse_down_and_keeps_the_target():
    plain, robust = GridBelief(50.0, 350.0, 1501), GridBelief(50.0, 350.0, 1501, lapse=LapsePrior())
    for a, x in RATIONAL:
        plain.update(MODEL, a, x)
        robust.update(MODEL, a, x)
    assert robust.lapse_mean() < float(np.dot(LapsePrior().probabilities, LapsePrior().levels))
    assert abs(robust.mean() - plain.mean()) < 2.0


def test_no_push_is_still_likelihood_one_with_lapse(rng):
    pf = ParticleBelief(50.0, 350.0, 500, rng, lapse=LapsePrior())
    w, eps = pf.weights.copy(), pf.eps.copy()
    pf.update(MODEL, "none", 120.0)
    assert np.array_equal(pf.weights, w) and np.array_equal(pf.eps, eps)


def _sample(model, target, x, r):
    p = model.probabilities(np.array([target]), x)
    names = list(p)
    return names[r.choice(len(names), p=np.array([p[a][0] for a in names]))]


@pytest.mark.parametrize("lapse", [None, LapsePrior()], ids=["no-lapse", "lapse"])
def test_resample_move_follows_a_late_change_of_mind_like_the_grid(lapse):
    """Converged on 120 g (stops at 120), then the person wants 200 g: "resume" pushes at 121 g, then the
    bowl fills at 1 g a push while the person's pushes follow the model with 200 g. The exact grid moves
    to ~200; plain particles have none left there (this fails without the move step: they end near 125),
    the resample-move particles follow the grid."""
    model = SigmoidGapModel()
    ends = []
    for seed in range(3):
        r = np.random.default_rng(seed)
        grid = GridBelief(50.0, 350.0, 3001, lapse=lapse)
        plain = ParticleBelief(50.0, 350.0, 2000, np.random.default_rng(100 + seed), lapse=lapse)
        moved = ParticleBelief(50.0, 350.0, 2000, np.random.default_rng(100 + seed), lapse=lapse, move=True)
        evidence = [(_sample(model, 120.0, float(x), r), float(x)) for x in range(0, 121, 2)]
        evidence += [("stop", 120.0)] * 4 + [("resume", 121.0)] * 3
        evidence += [(_sample(model, 200.0, float(x), r), float(x)) for x in range(121, 200)]
        for a, x in evidence:
            for b in (grid, plain, moved):
                b.update(model, a, x)
        assert abs(grid.mean() - 200.0) < 10.0
        assert abs(moved.mean() - grid.mean()) < 5.0, (moved.mean(), grid.mean())
        ends.append(abs(plain.mean() - grid.mean()))
        assert moved.moves_accepted > 0
        if lapse is not None:                        # eps moves with the particles (a move that froze it fails)
            # The lapse marginal lags: 0.06-0.11 off the grid after the change (MH mixing over a discrete eps).
            assert moved.lapse_mean() == pytest.approx(grid.lapse_mean(), abs=0.15)
    assert max(ends) > 20.0          # without the move step the particles stay behind (the mutation caught)


def test_the_move_step_finds_the_posterior_of_eps_from_a_wrong_start():
    """Particles on the exact beta marginal but all with eps = 0.7: thirty MH moves bring the eps marginal
    to the grid's exact one (a move that accepted beta but kept the old eps stays at 0.7: caught)."""
    prior = LapsePrior()
    rng = np.random.default_rng(12)
    seq = RATIONAL + [("less", 60.0), ("more", 170.0)]
    grid = GridBelief(50.0, 350.0, 3001, lapse=prior)
    pf = ParticleBelief(50.0, 350.0, 4000, rng, lapse=prior, move=True)
    for a, x in seq:
        grid.update(MODEL, a, x)
        pf.history.append((MODEL, a, x))
    cols = rng.choice(len(grid.beta), pf.n, p=grid.weights / grid.weights.sum())
    pf._set_particles(grid.beta[cols] + rng.uniform(-0.05, 0.05, pf.n), np.full(pf.n, 0.7))
    for _ in range(30):
        pf._move()
    assert pf.moves_accepted > 0
    assert pf.lapse_mean() == pytest.approx(grid.lapse_mean(), abs=0.05)
    assert pf.mean() == pytest.approx(grid.mean(), abs=1.5)
