"""The push classifier on realistic hands (sim/hand.py) through the real admittance, not textbook twists.

A hand's "more" comes with a few newtons of unintended lift and sideways force; the classifier used to
read 10 % of such windows as "stop" (a lift) and 24 % as nothing (sideways motion), which collapsed the
belief on people it had never seen. This test fails on that classifier (more -> stop 0.10, less -> stop
0.06, more -> more 0.66)."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from belief.actions import ClassifierParams, PushClassifier
from control.admittance import Admittance, AdmittanceParams
from sim.hand import LEVER_M, Hand, HandParams

DT = 0.001


def _ideal(mode: str, t: float, torque: float) -> np.ndarray:
    w = np.zeros(6)
    if mode == "more":
        w[3] = torque
    elif mode == "less":
        w[3] = -torque
    elif mode == "stop":
        w[2], w[3] = 14.0, -2.2
    elif mode == "shake":
        w[1] = 14.0 * math.sin(2 * math.pi * 3.0 * t)
    return w


def _confusion(mode: str, people: int = 120, seed: int = 0) -> dict[str, float]:
    """Share of the classifier's decisions per action over held pushes of people drawn like
    studies/population.toml's hands (decisions from 0.3 s into the push to its end)."""
    rng = np.random.default_rng(seed)
    counts: Counter[str] = Counter()
    for _ in range(people):
        torque = rng.uniform(1.0, 2.5)
        size = {"more": torque / LEVER_M, "less": torque / LEVER_M, "stop": 14 + 2.2 / LEVER_M, "shake": 14.0}[mode]
        hand = Hand(HandParams(kind="realistic", jitter_deg=rng.uniform(3, 12), off_axis=rng.uniform(0.05, 0.25),
                               grip_load_n=rng.uniform(0.3, 1.5), tremor_share=rng.uniform(0.01, 0.05),
                               rise_s=rng.uniform(0.04, 0.12)), DT, rng)
        adm, cl = Admittance(AdmittanceParams(), DT), PushClassifier(ClassifierParams(), DT)
        for i in range(1000):
            t = i * DT
            uh = adm.step(hand.apply(mode, _ideal(mode, t, torque), t, size))
            ev = cl.push(uh, adm.disturbance)
            if ev is not None and i >= 300:
                counts[ev.action] += 1
    total = sum(counts.values())
    return {k: v / total for k, v in counts.items()}


@pytest.mark.parametrize("mode", ["more", "less", "stop", "shake"])
def test_realistic_pushes_are_read_as_meant(mode):
    c = _confusion(mode, seed=7)          # hands the thresholds were not chosen on (those: seeds 0 and 1)
    assert c.get(mode, 0.0) >= 0.80, c
    if mode in ("more", "less"):
        assert c.get("stop", 0.0) <= 0.06, c            # a tilt push is seldom a stop
    if mode == "stop":
        assert c.get("more", 0.0) == 0.0, c             # a stop is never "pour more"
