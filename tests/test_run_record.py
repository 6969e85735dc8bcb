"""What a run records of the robot's belief (its histogram every 100 ticks, the mass near the target behind
convergence_s) is computed after the pour from copies taken in the loop (scenarios.runner.BeliefRecord),
off the 1 kHz loop. Independent truth: the same quantities computed live, from the belief itself, at the
ticks the copies were taken."""

from __future__ import annotations

import numpy as np
import pytest

from belief.particles import GridBelief, ParticleBelief
from belief.point import FixedGuess, PointEstimate
from scenarios.runner import BeliefRecord, EpisodeHooks, _histogram, run_episode
from scenarios.schema import default_scenario_path, load


def test_the_recorded_belief_is_the_belief_at_the_tick_it_was_taken():
    """A short default run whose belief the test moves itself (an evidence update every 0.3 s, so that every
    snapshot differs): each recorded histogram equals the live one at its tick. Catches: snapshots taken at
    the wrong tick, or all computed from the belief as it ends (the record of a whole pour then shows its
    last belief)."""
    s = load(default_scenario_path()).replace("", duration_s=2.0)
    live: dict[float, np.ndarray] = {}
    edges = np.linspace(s["robot"]["prior_min_g"], s["robot"]["prior_max_g"], 61)

    def on_tick(world, robot, rd, info):
        if round(rd.t * 1000) % 300 == 0:
            robot.belief.update(robot.learn.obs_model, "more", 60.0 + 100.0 * rd.t)
        live[round(rd.t, 9)] = _histogram(robot.belief, edges)

    res = run_episode(s, hooks=EpisodeHooks(on_tick=on_tick))
    assert len(res.belief_times) >= 15
    assert np.array_equal(res.belief_edges, edges)
    recorded = dict(zip(np.round(res.belief_times, 9), res.belief_hist))
    assert len({h.tobytes() for h in recorded.values()}) >= 5       # the belief did move
    for t, hist in recorded.items():
        assert np.array_equal(hist, live[t]), t


@pytest.mark.parametrize("make", [
    lambda rng: ParticleBelief(50.0, 350.0, 800, rng),
    lambda rng: GridBelief(50.0, 350.0, 600),
    lambda rng: PointEstimate(50.0, 350.0),
    lambda rng: FixedGuess(50.0, 350.0),
])
def test_a_snapshots_mass_near_a_target_is_the_beliefs_own(make):
    """BeliefRecord.mass_within on copies of beta and the weights against each belief's own mass_within
    (the point beliefs compute theirs from their one value), after a few updates, at centres on and off the
    hypotheses. Catches a snapshot whose mass uses another window (rel against the centre's square, say)."""
    from belief.observation import MODELS

    rng = np.random.default_rng(7)
    belief = make(rng)
    model = MODELS["sigmoid"]()
    for action, x_e in (("more", 120.0), ("less", 160.0), ("more", 150.0)):
        belief.update(model, action, x_e)
    snapshot = BeliefRecord(belief.beta.copy(), belief.weights.copy())
    for center in (60.0, 130.0, 150.0, 155.5, 170.0, 340.0, float(np.asarray(belief.beta)[0])):
        for rel in (0.0, 0.05, 0.2):
            assert snapshot.mass_within(center, rel) == belief.mass_within(center, rel), (center, rel)
