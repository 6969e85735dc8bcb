"""Which poured amount a push is evidence at (scenarios.learn.LearnStage.evidence_amount)."""

from __future__ import annotations

from types import SimpleNamespace

from scenarios import schema
from scenarios.runner import build


def test_onset_evidence_reads_a_stop_at_the_amount_when_the_push_began():
    """LearnStage.evidence_amount: with onset_evidence a stop, and the first reading of any push, are read
    at the amount when the push began; a held more/less read again later at the amount then; without it,
    every reading at the amount when the classifier read it. (Mutation caught: the stop read late.)"""
    for onset in (True, False):
        s = schema.load(schema.default_scenario_path()).replace("robot", onset_evidence=onset)
        _, stack, _ = build(s)
        learn = stack.learn
        learn.observer = SimpleNamespace(poured_g=0.0, rate_g_s=0.0)
        reads = []
        for push, steps in ((["less", "less", "less"], (100.0, 104.0, 108.0)), (["stop", "stop"], (140.0, 143.0))):
            learn._onset_g, learn._push_evidence = steps[0] - 3.0, 0      # the push began 3 g earlier
            for action, x in zip(push, steps):
                learn.observer.poured_g = x
                reads.append(learn.evidence_amount(action))
        if onset:
            assert reads == [97.0, 104.0, 108.0, 137.0, 137.0]
        else:
            assert reads == [100.0, 104.0, 108.0, 140.0, 143.0]


def test_onset_tracking_starts_a_new_push_after_quiet_and_on_a_new_action():
    """LearnStage.track_onset and read_evidence, as the tick calls them (mutations caught: the onset never
    reset, or reset on every tick; a stop straight after a held "less" read at the less's onset)."""
    s = schema.load(schema.default_scenario_path()).replace("robot", onset_evidence=True)
    _, stack, _ = build(s)
    learn = stack.learn
    learn.observer = SimpleNamespace(poured_g=0.0, rate_g_s=0.0)
    dt = 0.001
    t = 1.0

    def ticks(n: int, pushed: bool, grams_per_tick: float) -> None:
        nonlocal t
        for _ in range(n):
            t += dt
            learn.observer.poured_g += grams_per_tick
            learn.track_onset(t, pushed)

    ticks(10, True, 0.01)                                # a push begins at 0.01 g
    onset = learn._onset_g
    assert abs(onset - 0.01) < 1e-12
    ticks(100, False, 0.01)                              # 0.1 s of quiet: the same push
    ticks(10, True, 0.01)
    assert learn._onset_g == onset
    ticks(300, False, 0.01)                              # 0.3 s of quiet: a new push
    ticks(1, True, 0.01)
    assert learn._onset_g > onset + 2.9
    # In one push: "less" read, then "stop" read 1 s later (the tick's rule): the stop's onset is the later one.
    learn._push_action = None
    assert learn.read_evidence(t, "less") == "less"
    x_less = learn.evidence_amount("less")
    ticks(1000, True, 0.01)
    assert learn.read_evidence(t, "stop") == "stop"
    assert learn.evidence_amount("stop") > x_less + 9.9
