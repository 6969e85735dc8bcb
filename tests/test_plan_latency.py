"""The lockstep planner ([robot] plan_latency_s): a plan computed from the tick at t takes over at
t + latency, evaluated at its own clock (its t0 is the tick it was computed from), and the next solve
starts only when the last is out (one planner). Independent truth: each plan's own time stamp against the
tick it took over at. Mutation caught: the latency ignored (every plan takes over at its own tick)."""

from __future__ import annotations

import numpy as np
import pytest

from scenarios.runner import EpisodeHooks, build, run_episode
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


def test_one_planner_no_solve_starts_while_a_plan_is_pending():
    """With 0.2 s of latency and a person who pushes (evidence asks for a replan at once), no solve starts
    while the last plan is still in the planner, and every plan computed takes over. Mutation caught: the
    pending check dropped (evidence replans overwrite plans that never take over)."""
    s = (load(default_scenario_path()).replace("", duration_s=8.0).replace("robot", plan_latency_s=0.2)
         .replace("person", target_g=60.0))      # a low target: the person pushes "stop" early
    started_while_pending, computed, installed = [], [], []

    def on_build(world, robot, person):
        plan = robot.planner.plan

        def watched(belief, obs):
            started_while_pending.append(robot.plans.busy)
            p = plan(belief, obs)
            computed.append(p)
            return p
        robot.planner.plan = watched

    last = [None]

    def on_tick(world, robot, rd, info):
        if robot.plan is not last[0]:
            last[0] = robot.plan
            installed.append(robot.plan)

    result = run_episode(s, hooks=EpisodeHooks(on_build=on_build, on_tick=on_tick))
    assert result.pours[0].interaction_s > 0.5              # the person pushed: evidence replans happened
    assert len(computed) > 10 and not any(started_while_pending)
    distinct = {id(p) for p in computed}
    assert distinct - {id(p) for p in installed} <= {id(computed[-1])}    # all but perhaps the last took over


def test_the_brake_drops_a_pending_plan():
    """A plan still in the planner when the overload reflex brakes is dropped, and the robot replans on
    release (it was made for an arm that was moving)."""
    s = load(default_scenario_path()).replace("", duration_s=1.0).replace("robot", plan_latency_s=0.2)
    _, robot, _ = build(s)
    robot.plans._pending = (5.0, robot.plan)
    robot._brake(1.0, np.zeros(7), 0.0)
    assert not robot.plans.busy and robot.plans.times.dropped == 1 and robot._next_plan_t == 1.0
