"""Belief: the particle filter against exact grid Bayes, no-push invariance, robustness, actions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from belief.actions import ClassifierParams, PushClassifier
from belief.kernels import ExactKernel, kernel_for, sigmoid_kernel_applies
from belief.observation import BoltzmannGapModel, SigmoidGapModel
from belief.particles import GridBelief, ParticleBelief


def _tv(a: ParticleBelief | GridBelief, b: GridBelief, bins: np.ndarray) -> float:
    ha, _ = np.histogram(a.beta, bins=bins, weights=a.weights)
    hb, _ = np.histogram(b.beta, bins=bins, weights=b.weights)
    return 0.5 * float(np.abs(ha - hb).sum())


SEQUENCE = [("more", 10.0), ("more", 40.0), ("less", 110.0), ("less", 125.0), ("stop", 148.0), ("stop", 149.0)]


def test_grid_posterior_is_exact_bayes():
    model = SigmoidGapModel()
    grid = GridBelief(50.0, 350.0, 3001)
    for a, x in SEQUENCE:
        grid.update(model, a, x)
    # Independent truth: multiply the likelihoods directly on the same grid, normalise once.
    post = np.ones_like(grid.beta)
    for a, x in SEQUENCE:
        post = post * model.likelihood(a, grid.beta, x)
    post /= post.sum()
    np.testing.assert_allclose(grid.weights, post, rtol=1e-9, atol=1e-15)


def test_particles_match_grid_posterior():
    model = SigmoidGapModel()
    grid = GridBelief(50.0, 350.0, 3001)
    pf = ParticleBelief(50.0, 350.0, 2000, np.random.default_rng(7))
    for a, x in SEQUENCE[:4]:
        grid.update(model, a, x)
        pf.update(model, a, x)
    bins = np.linspace(50, 350, 31)
    assert _tv(pf, grid, bins) < 0.05
    assert abs(pf.mean() - grid.mean()) < 3.0


def test_no_push_leaves_weights_bit_identical(rng):
    model = SigmoidGapModel()
    pf = ParticleBelief(50.0, 350.0, 500, rng)
    pf.update(model, "more", 20.0)
    before_w, before_b = pf.weights.copy(), pf.beta.copy()
    for x in (0.0, 50.0, 149.9, 1e6):
        pf.update(model, "none", x)
    assert np.array_equal(pf.weights, before_w) and np.array_equal(pf.beta, before_b)


ACTIONS = ("more", "less", "stop", "resume", "shake", "tap", "none")
_models = st.one_of(
    st.builds(SigmoidGapModel, slope=st.floats(0.5, 2000.0), stop_slope=st.floats(0.5, 5000.0),
              more_offset=st.floats(-0.5, 1.0), stop_offset=st.floats(-0.5, 0.5), noise=st.floats(1e-15, 0.9)),
    st.builds(BoltzmannGapModel, rationality=st.floats(0.1, 3000.0), noise=st.floats(1e-15, 0.9)),
)
_sequences = st.lists(st.tuples(st.sampled_from(ACTIONS), st.floats(-1e3, 1e5)), min_size=1, max_size=300)


def _assert_valid(b) -> None:
    w = b.weights
    assert np.all(np.isfinite(w)) and np.all(w >= 0)
    assert abs(w.sum() - 1.0) < 1e-9
    assert np.all((b.beta >= b.lo) & (b.beta <= b.hi))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(model=_models, sequence=_sequences, n=st.integers(1, 400), seed=st.integers(0, 2**31))
def test_weights_stay_finite_and_normalised_under_generated_sequences(model, sequence, n, seed):
    """Any model in a wide parameter box, any action sequence, any amount poured (even negative or huge)."""
    pf = ParticleBelief(50.0, 350.0, n, np.random.default_rng(seed))
    grid = GridBelief(50.0, 350.0, 301)
    for action, x in sequence:
        pf.update(model, action, x)
        grid.update(model, action, x)
        _assert_valid(pf)
        _assert_valid(grid)


class _BrokenModel:
    """Returns NaN, zeros, huge and denormal likelihoods in turn: updates that cannot be normalised."""

    def __init__(self) -> None:
        self.calls = 0

    def likelihood(self, action, beta, x_e):
        self.calls += 1
        return [np.full_like(beta, np.nan), np.zeros_like(beta), np.full_like(beta, 1e308) * 10,
                np.full_like(beta, 5e-324)][self.calls % 4]


def test_updates_that_cannot_be_normalised_are_rejected_and_counted(rng):
    pf = ParticleBelief(50.0, 350.0, 200, rng)
    before = pf.weights.copy()
    broken = _BrokenModel()
    with np.errstate(over="ignore"):
        for _ in range(8):
            pf.update(broken, "more", 100.0)
            _assert_valid(pf)
    # zeros, inf, denormal (normalises), NaN, zeros, inf, denormal (now underflows to a zero sum), NaN
    assert pf.rejected_updates == 7
    # Rejected updates leave the weights alone and a constant likelihood does not change them, so the
    # belief is still the prior (an update that half-applied a rejected likelihood would show here).
    np.testing.assert_allclose(pf.weights, before, rtol=1e-12)


@pytest.mark.parametrize("action", ["more", "less", "stop", "resume", "shake", "tap"])
def test_fast_sigmoid_kernel_matches_the_model(action):
    """The float32 kernel against the model's float64 formula over every gap from far below to far past."""
    model = SigmoidGapModel()
    assert sigmoid_kernel_applies(model)
    beta = np.geomspace(1.0, 5000.0, 20000)
    kernel = kernel_for(model, beta.size)
    for x in (-5.0, 0.0, 0.3, 30.0, 100.0, 149.0, 200.0, 500.0, 3000.0, 1e5):
        got = kernel(action, (1.0 / beta).astype(np.float32), beta, x)
        np.testing.assert_allclose(got, model.likelihood(action, beta, x), rtol=2e-5)


def test_kernel_falls_back_to_the_exact_formula_outside_its_range():
    assert not sigmoid_kernel_applies(SigmoidGapModel(slope=500.0, stop_slope=2000.0))
    assert not sigmoid_kernel_applies(SigmoidGapModel(noise=1e-9))
    assert not sigmoid_kernel_applies(BoltzmannGapModel())
    assert isinstance(kernel_for(BoltzmannGapModel(), 10), ExactKernel)


def test_likelihood_never_zero_and_unknown_action_is_an_error():
    model = SigmoidGapModel()
    beta = np.linspace(1, 1000, 200)
    for a in ("more", "less", "stop", "resume", "shake", "tap"):
        assert np.all(model.likelihood(a, beta, 150.0) > 0)
    with pytest.raises(ValueError, match="unknown action"):
        model.likelihood("wiggle", beta, 10.0)


def test_compression_keeps_the_mean(rng):
    pf = ParticleBelief(50.0, 350.0, 1000, rng)
    pf.update(SigmoidGapModel(), "less", 120.0)
    pts, w = pf.compressed(12)
    assert len(pts) <= 12 and abs(w.sum() - 1) < 1e-12
    assert abs(float(pts @ w) - pf.mean()) < 1e-9


def _classify(signal: np.ndarray, dt: float = 0.001):
    c = PushClassifier(ClassifierParams(), dt)
    events = [c.push(u, False) for u in signal]
    return [e.action for e in events if e is not None]


def test_classifier_reads_the_push_patterns():
    dt, n = 0.001, 1000
    t = np.arange(n) * dt
    more = np.zeros((n, 6)); more[:, 3] = 0.25
    less = np.zeros((n, 6)); less[:, 3] = -0.25
    stop = np.zeros((n, 6)); stop[:, 2] = 0.2; stop[:, 3] = -0.15
    shake = np.zeros((n, 6)); shake[:, 1] = 0.12 * np.sin(2 * np.pi * 3.0 * t)
    assert set(_classify(more)[2:]) == {"more"}
    assert set(_classify(less)[2:]) == {"less"}
    assert set(_classify(stop)[2:]) == {"stop"}
    assert "shake" in _classify(shake)[5:]
    assert set(_classify(np.zeros((n, 6)))) == {"none"}


def test_a_sideways_half_swing_is_no_tilt_correction():
    """The first half-swing of a shake (as a person's shake that the robot's own shake cut short, from
    the session scenario) tilts the cup a little through the lever arm: it must not read as "less"."""
    dt, n = 0.001, 600
    t = np.arange(n) * dt
    swing = np.zeros((n, 6))
    half = (t > 0.1) & (t < 0.4)
    swing[half, 1] = 0.15 * np.sin(np.pi * (t[half] - 0.1) / 0.3)       # one lateral half-swing
    swing[half, 3] = -0.07 * np.sin(np.pi * (t[half] - 0.1) / 0.3)      # and the tilt it drags along
    assert "less" not in _classify(swing) and "more" not in _classify(swing)
    tilt_only = swing.copy()
    tilt_only[:, 1] = 0.0
    assert "less" in _classify(tilt_only)                             # the same tilt alone is a "less"


def test_shake_frequency_is_estimated():
    dt, n = 0.001, 1200
    t = np.arange(n) * dt
    for f in (2.0, 2.5, 3.0, 3.5, 4.0):
        c = PushClassifier(ClassifierParams(), dt)
        sig = np.zeros((n, 6)); sig[:, 1] = 0.12 * np.sin(2 * np.pi * f * t)
        events = [c.push(u, False) for u in sig]
        freqs = [e.frequency_hz for e in events if e is not None and e.action == "shake"]
        assert freqs and abs(np.median(freqs) - f) <= 0.3


@pytest.mark.parametrize("model", [SigmoidGapModel(), BoltzmannGapModel()])
def test_action_probabilities_sum_to_one(model):
    beta = np.linspace(50, 350, 301)
    for x in (0.0, 100.0, 200.0, 400.0):
        p = model.probabilities(beta, x)
        np.testing.assert_allclose(sum(p.values()), 1.0, atol=1e-12)


def _sample_actions(model, beta_true, x_e, r):
    p = model.probabilities(np.array([beta_true]), x_e)
    names = list(p)
    return names[r.choice(len(names), p=np.array([p[a][0] for a in names]))]


def test_change_of_mind_is_followed_as_the_exact_posterior_follows_it():
    """The target drops from 200 to 120 g halfway (the bowl fills at 10 g/s, pushes at 10 Hz): the
    particles stay within 8 g of the exact grid's mean throughout and both end on the new target."""
    model = SigmoidGapModel()
    for seed in range(3):
        r = np.random.default_rng(seed)
        pf, grid = ParticleBelief(50.0, 350.0, 1000, r), GridBelief(50.0, 350.0, 3001)
        gap = 0.0
        for k in range(150):
            x = 1.0 * k
            action = _sample_actions(model, 200.0 if x < 80 else 120.0, x, r)
            pf.update(model, action, x)
            grid.update(model, action, x)
            gap = max(gap, abs(pf.mean() - grid.mean()))
        assert gap < 8.0
        assert abs(pf.mean() - 120.0) < 0.05 * 120.0 and abs(grid.mean() - 120.0) < 0.05 * 120.0


def test_particles_stay_on_the_exact_posterior_of_a_real_pour():
    """The evidence of a real first pour (session scenario: resume, resume, less, stop, stop): 5000
    particles (the scenarios' count) give the exact posterior's mean to 1.5 g and its 5 % / 95 %
    quantiles to 3 g, for 20 seeds. (Mixing 1 % prior particles in at every resample, as the filter did
    before, gave means up to 10 g off and 5 % quantiles down to 79 g; 500 particles without it still
    err by more than 3 g on one seed in twenty, which made the robot stop 10 g short in the next pour.)"""
    model = SigmoidGapModel()
    evidence = [("resume", 167.74), ("resume", 167.75), ("less", 168.1), ("stop", 175.44), ("stop", 180.45)]
    grid = GridBelief(50.0, 350.0, 3001)
    for a, x in evidence:
        grid.update(model, a, x)
    for seed in range(20):
        pf = ParticleBelief(50.0, 350.0, 5000, np.random.default_rng(seed))
        for a, x in evidence:
            pf.update(model, a, x)
        assert abs(pf.mean() - grid.mean()) < 1.5
        assert abs(pf.quantile(0.05) - grid.quantile(0.05)) < 3.0
        assert abs(pf.quantile(0.95) - grid.quantile(0.95)) < 3.0


def test_disturbance_ticks_do_not_reach_the_belief():
    dt = 0.001
    c = PushClassifier(ClassifierParams(), dt)
    actions = []
    for k in range(600):
        bump = 100 <= k < 150
        u = np.array([0.2, 0, 0, 0.5, 0, 0]) if bump else np.zeros(6)
        e = c.push(u, disturbance=bump)
        if e is not None:
            actions.append(e.action)
    assert set(actions) == {"none"}


def test_bump_is_flagged_and_leaves_the_belief_untouched(rng):
    from control.admittance import Admittance, AdmittanceParams

    dt = 0.001
    adm = Admittance(AdmittanceParams(), dt)
    c = PushClassifier(ClassifierParams(), dt)
    pf = ParticleBelief(50.0, 350.0, 500, rng)
    before = pf.logw.copy()
    flagged = False
    for k in range(1500):
        f = 80.0 if 200 <= k < 250 else 0.0                 # 50 ms, 80 N, sideways
        uh = adm.step(np.array([0.0, f, 0.0, 0.0, 0.0, 0.0]))
        flagged |= adm.disturbance
        e = c.push(uh, adm.disturbance)
        if e is not None:
            pf.update(SigmoidGapModel(), e.action, 100.0)
    assert flagged
    assert np.array_equal(pf.logw, before)


@pytest.mark.parametrize("seed", range(5))
def test_linear_time_systematic_resampling_matches_the_searchsorted_definition(seed):
    r = np.random.default_rng(seed)
    pf = ParticleBelief(50.0, 350.0, 1000, r, jitter_rel=0.0)
    pf.logw = np.log(r.random(1000) ** 8 + 1e-300)
    w, beta = pf.weights.copy(), pf.beta.copy()
    state = r.bit_generator.state
    u = r.random()
    reference = beta[np.minimum(np.searchsorted(np.cumsum(w), (u + np.arange(1000)) / 1000), 999)]
    r.bit_generator.state = state
    pf.resample()
    np.testing.assert_array_equal(np.sort(pf.beta), np.sort(reference))


def test_long_contradictory_sequences_keep_weights_valid():
    """Thousands of updates without a resample in between drive raw weights to 1e-300: rescaling keeps
    the sums representable (the benchmark's cycle once divided by a zero sum of squares)."""
    pf = ParticleBelief(50.0, 350.0, 1000, np.random.default_rng(0))
    pf.resample = lambda: None                 # never resample: the hardest case for the weights
    for i in range(3000):
        pf.update(SigmoidGapModel(), ("more", "less", "resume")[i % 3], 100.0 + i % 50)
    _assert_valid(pf)
    assert pf.ess >= 1.0


def test_particles_stay_sorted_and_summaries_match_the_sorting_definition(rng):
    """beta is kept ascending through updates and resamples, so quantiles need no sort: they equal
    the quantiles of an explicit argsort of the same weighted set."""
    model = SigmoidGapModel()
    pf = ParticleBelief(50.0, 350.0, 3000, rng)
    for a, x in [("more", 20.0), ("less", 120.0), ("stop", 148.0), ("resume", 149.0), ("stop", 151.0)]:
        pf.update(model, a, x)
        assert np.all(np.diff(pf.beta) >= 0)
        order = np.argsort(pf.beta, kind="stable")
        cdf = np.cumsum(pf.weights[order])
        for q in (0.05, 0.5, 0.95):
            assert pf.quantile(q) == pf.beta[order][min(np.searchsorted(cdf, q), len(cdf) - 1)]
    assert pf.resamples >= 1
