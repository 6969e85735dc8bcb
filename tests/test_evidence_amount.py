"""Which poured amount a push is evidence at (RobotStack._evidence_amount)."""

from __future__ import annotations

from types import SimpleNamespace

from scenarios import schema
from scenarios.runner import build


def test_onset_evidence_reads_a_stop_at_the_amount_when_the_push_began():
    """RobotStack._evidence_amount: with onset_evidence a stop, and the first reading of any push, are read
    at the amount when the push began; a held more/less read again later at the amount then; without it,
    every reading at the amount when the classifier read it. (Mutation caught: the stop read late.)"""
    for onset in (True, False):
        s = schema.load(schema.default_scenario_path()).replace("robot", onset_evidence=onset)
        _, robot, _ = build(s)
        robot.observer = SimpleNamespace(poured_g=0.0)
        reads = []
        for push, steps in ((["less", "less", "less"], (100.0, 104.0, 108.0)), (["stop", "stop"], (140.0, 143.0))):
            robot._onset_g, robot._push_evidence = steps[0] - 3.0, 0      # the push began 3 g earlier
            for action, x in zip(push, steps):
                robot.observer.poured_g = x
                reads.append(robot._evidence_amount(action))
        if onset:
            assert reads == [97.0, 104.0, 108.0, 137.0, 137.0]
        else:
            assert reads == [100.0, 104.0, 108.0, 140.0, 143.0]
