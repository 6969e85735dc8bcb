"""What a run records of the robot's belief (its histogram every 100 ticks, the mass near the target behind
convergence_s) is computed from copies of beta and the weights taken at its tick, on a later tick
(scenarios.runner._settle). Independent truth: the same quantities computed live, from the belief itself, at the
ticks the copies were taken."""

from __future__ import annotations

import numpy as np
import pytest

from belief.particles import GridBelief, ParticleBelief, mass_within
from belief.point import FixedGuess, PointEstimate
from scenarios.runner import EpisodeHooks, _histogram, run_episode
from scenarios.schema import default_scenario_path, load


def test_the_recorded_belief_is_the_belief_at_the_tick_it_was_taken(monkeypatch):
    """A short default run whose belief the test moves itself at every tick (a "more" at a rising amount), so
    that no two ticks' beliefs are alike: each recorded histogram equals the live one at its tick, and the
    mass near the person's target that convergence_s is computed from equals the live one. Catches: a record
    computed from the belief when it is settled (50 ticks later) instead of the copy, a mass repeated from an
    earlier record. (The default person keeps one target, so a mass against the wrong tick's target would pass.)"""
    from scenarios import runner

    s = load(default_scenario_path()).replace("", duration_s=2.0)
    live: dict[float, tuple[np.ndarray, float]] = {}
    edges = np.linspace(s["robot"]["prior_min_g"], s["robot"]["prior_max_g"], 61)
    people = []
    seen = []
    convergence = runner._convergence
    monkeypatch.setattr(runner, "_convergence", lambda times, mass: seen.append((times, mass)) or
                        convergence(times, mass))

    def on_tick(world, robot, rd, info):
        robot.belief.update(robot.learn.obs_model, "more", 50.0 + 100.0 * rd.t)
        live[round(rd.t, 9)] = (_histogram(robot.belief.beta, robot.belief.weights, edges),
                                robot.belief.mass_within(people[0].target_g(rd.t), 0.05))

    res = run_episode(s, hooks=EpisodeHooks(on_build=lambda world, robot, person: people.append(person),
                                            on_tick=on_tick))
    assert len(res.belief_times) >= 15 and np.array_equal(res.belief_edges, edges)
    assert len({h.tobytes() for h in res.belief_hist}) == len(res.belief_hist)     # all unlike
    for t, hist in zip(np.round(res.belief_times, 9), res.belief_hist):
        assert np.array_equal(hist, live[t][0]), t
    (times, mass), = seen
    assert np.array_equal(times, res.belief_times)
    assert mass.tolist() == [live[t][1] for t in np.round(times, 9)]
    assert len(set(mass.tolist())) > 3                                          # the mass moved too


@pytest.mark.parametrize("make", [
    lambda rng: ParticleBelief(50.0, 350.0, 800, rng),
    lambda rng: GridBelief(50.0, 350.0, 600),
    lambda rng: PointEstimate(50.0, 350.0),
    lambda rng: FixedGuess(50.0, 350.0),
])
def test_the_mass_of_copies_near_a_target_is_the_beliefs_own(make):
    """belief.particles.mass_within on copies of beta and the weights against each belief's own mass_within
    (the point beliefs compute theirs from their one value), after a few updates, at centres on and off the
    hypotheses. Catches a record's mass that uses another window (rel against the centre's square, say)."""
    from belief.observation import MODELS

    rng = np.random.default_rng(7)
    belief = make(rng)
    model = MODELS["sigmoid"]()
    for action, x_e in (("more", 120.0), ("less", 160.0), ("more", 150.0)):
        belief.update(model, action, x_e)
    beta, weights = belief.beta.copy(), belief.weights.copy()
    for center in (60.0, 130.0, 150.0, 155.5, 170.0, 340.0, float(np.asarray(belief.beta)[0])):
        for rel in (0.0, 0.05, 0.2):
            assert mass_within(beta, weights, center, rel) == belief.mass_within(center, rel), (center, rel)
