"""Skill learning over seeds, not on one: in the shipped shaker scenario (the robot's prior favours tapping,
taps do not free this rice, the person shakes a stalled stream), on every seed with a second jam after the
person's first shake the robot shakes first and never taps again.

Seeds 0-4, one after another in the test's own worker (~65 s on one core; pytest-xdist runs the other tests
beside it). Seeds with a single jam cannot show a switch; the test asks that most seeds have a second one, so it
cannot pass by having nothing to judge. The wider check is `python tests/test_skill_seeds.py 10` (seeds 0-9;
at 0.4.9: seven learnt, 0-4, 6 and 9; three with a single jam, each believing shake).
Catches: the skill belief not updated by the person's shake (every judged seed taps again)."""

from __future__ import annotations

import sys
from pathlib import Path

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "rice_shaker_person.toml"


def _outcome(seed: int) -> tuple[int, str]:
    from scenarios.runner import run_episode
    from scenarios.schema import load

    res = run_episode(load(SCENARIO).replace("", seed=seed))
    stalls = [e for e in res.extra["stalls"] if e.robot_first_s is None or e.robot_first_s > 0.05]
    shown = next((i for i, e in enumerate(stalls) if e.person_shake_s is not None), None)
    if shown is None:
        return seed, "never shown"
    later = [e for e in stalls[shown + 1:] if e.robot_first is not None]
    if not later:      # nothing to show it on; its belief says what it would do on the next jam
        skills = res.robot.skills.posterior()
        return seed, "no second jam, " + ("shake" if skills["shake"] > skills["tap"] else "tap") + " believed"
    if any(e.robot_first == "tap" for e in later) or not any(e.robot_before_person for e in later):
        return seed, "not learnt"
    return seed, "learnt"


def _judge(seeds: range) -> None:
    outcomes = dict(_outcome(seed) for seed in seeds)
    learnt = [s for s, o in outcomes.items() if o == "learnt"]
    judged = [s for s, o in outcomes.items() if o in ("learnt", "not learnt")]
    assert len(judged) > len(seeds) // 2, outcomes
    assert learnt == judged, outcomes
    # Seeds that jam once: after the person's shake the robot's skill belief puts shake above tap.
    assert all(o.endswith("shake believed") for o in outcomes.values() if o.startswith("no second jam")), outcomes
    print(outcomes)


def test_the_robot_switches_to_shaking_on_every_seed_that_gives_it_the_chance():
    _judge(range(5))


if __name__ == "__main__":
    _judge(range(int(sys.argv[1]) if len(sys.argv) > 1 else 10))
