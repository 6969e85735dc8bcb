"""A person's stop ends the pour (``[robot] stop_latch``): after a stop is read, the robot asks the
planner nothing and holds the stop plan until the person pushes "resume" or "more"; the stop is still
evidence for the belief. Independent truth: the robot's own evidence log against its replan counter,
tick by tick. Mutation caught (tried): the latch not consulted before a solve (replans follow the stop)."""

from __future__ import annotations

from scenarios.runner import EpisodeHooks, run_episode
from scenarios.schema import default_scenario_path, load


def _run(latch: bool):
    s = load(default_scenario_path()).replace("", duration_s=30.0).replace("robot", stop_latch=latch)
    ticks: list[tuple[float, int, str]] = []

    def on_tick(world, robot, rd, info):
        ticks.append((rd.t, robot.counters.replans, robot.plan.name))

    res = run_episode(s, hooks=EpisodeHooks(on_tick=on_tick))
    return res, ticks


def test_after_the_persons_stop_the_robot_stops_and_asks_the_planner_nothing():
    res, ticks = _run(True)
    evidence = res.robot.evidence
    stops = [t for t, a, _ in evidence if a == "stop"]
    assert stops, evidence                                   # the default person ends the pour with a stop
    first = stops[0]
    reopened = [t for t, a, _ in evidence if a in ("resume", "more") and t > first]
    until = reopened[0] if reopened else ticks[-1][0]
    held = [(t, n, name) for t, n, name in ticks if first <= t < until]
    assert held and all(name == "stop" for _, _, name in held)
    assert held[-1][1] == held[0][1]                         # no replan while latched
    assert res.robot.counters.stop_latches >= 1
    assert any(a == "stop" for _, a, _ in evidence)          # the stop is still evidence


def test_without_the_latch_the_robot_replans_after_a_stop():
    """The control run for the test above: the same person, the latch off, replans follow the stop (so the
    latched run's silence is the latch's doing)."""
    res, ticks = _run(False)
    first = next(t for t, a, _ in res.robot.evidence if a == "stop")
    after = [n for t, n, _ in ticks if t >= first]
    assert after[-1] > after[0]
