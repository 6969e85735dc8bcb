"""The lockstep planner ([robot] plan_latency_s): a plan computed from the tick at t takes over at
t + latency, evaluated at its own clock (its t0 is the tick it was computed from), and the next solve
starts only when the last is out (one planner). Independent truth: each plan's own time stamp against the
tick it took over at. Mutation caught: the latency ignored (every plan takes over at its own tick)."""

from __future__ import annotations

import pytest

from scenarios.runner import EpisodeHooks, run_episode
from scenarios.schema import default_scenario_path, load


def _takeovers(latency: float) -> list[tuple[float, float]]:
    """(tick it took over at, its t0) for every change of the robot's plan in a short default run."""
    s = load(default_scenario_path()).replace("", duration_s=4.0).replace("robot", plan_latency_s=latency)
    seen: list[tuple[float, float]] = []
    last = [None]

    def on_tick(world, robot, rd, info):
        if robot.plan is not last[0]:
            last[0] = robot.plan
            seen.append((rd.t, robot.plan.t0))

    run_episode(s, hooks=EpisodeHooks(on_tick=on_tick))
    return seen[1:]                       # the first is the hold plan the robot starts with


@pytest.mark.parametrize("latency", [0.0, 0.05])
def test_a_plan_takes_over_one_latency_after_the_tick_it_was_computed_from(latency):
    changes = _takeovers(latency)
    assert len(changes) > 10, changes
    lags = [t - t0 for t, t0 in changes]
    # The world's clock and the controller's agree to rounding; a fallback plan keeps an older t0.
    assert all(lag >= latency - 1e-6 for lag in lags), lags
    exact = sum(abs(lag - latency) < 1e-6 for lag in lags)
    assert exact >= 0.9 * len(lags), lags
