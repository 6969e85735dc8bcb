"""The online flow gain (planner/flow_gain.py): the estimator's law, and in the closed loop against the
world's true mismatch (the world's Beverloo C is the robot's nominal one times 1.3)."""

from __future__ import annotations

import numpy as np
import pytest

from planner.flow_gain import FlowGainEstimator
from scenarios.runner import run_episode
from scenarios.schema import default_scenario_path, load
from scenarios.summary import summarise
from sim.materials import BUILTIN

DT = 0.001


def test_steady_flow_gives_the_ratio_and_the_prior_weighs_as_documented():
    est = FlowGainEstimator()
    phi, ratio = 10.0, 1.3
    # After t seconds of steady flow at phi_ref: g = (2 * 1 + s * 1.3) / (2 + s), s = memory-weighted time.
    for k in range(2000):
        est.update(ratio * phi, phi, False, DT)
    s = 20.0 * (1 - np.exp(-2.0 / 20.0))
    assert est.gain == pytest.approx((2.0 + s * ratio) / (2.0 + s), rel=2e-3)
    for k in range(30000):
        est.update(ratio * phi, phi, False, DT)
    assert est.gain == pytest.approx(ratio, rel=0.03)


@pytest.mark.parametrize("measured, nominal, stalled", [(0.0, 20.0, False),   # jammed: nothing arrives
                                                        (20.0, 20.0, True),   # flagged stall
                                                        (0.2, 1.0, False),    # a trickle below the minimum rate
                                                        (float("nan"), 20.0, False)])
def test_jams_stalls_and_trickles_are_not_a_slower_material(measured, nominal, stalled):
    """Each case held steady for 5 s (so only its own exclusion can keep it out): no sample, gain 1.
    The same steady block of real flow at half the nominal rate moves the gain, so the blocks would count."""
    est = FlowGainEstimator()
    for k in range(5000):
        est.update(measured, nominal, stalled, DT)
    assert est.gain == 1.0 and est.samples == 0
    slow = FlowGainEstimator()
    for k in range(5000):
        slow.update(0.5 * 20.0, 20.0, False, DT)
    assert slow.samples > 4000 and slow.gain < 0.8


def test_gain_is_bounded():
    est = FlowGainEstimator()
    for k in range(60000):
        est.update(100.0, 10.0, False, DT)
    assert est.gain == est.hi


def test_closed_loop_gain_finds_the_worlds_mismatch():
    """The flow gain's own estimate in the loop (adapt_volume off: since 0.4.3 ours learns the volume scale
    by default, whose gain then replaces this one)."""
    c = BUILTIN["rice"].beverloo_c * 1.3
    s = (load(default_scenario_path()).replace("", duration_s=25.0).replace("material", beverloo_c=c)
         .replace("person", model="passive").replace("robot", adapt_flow=True, adapt_volume=False, particles=500, prior_min_g=140.0,
                                                      prior_max_g=160.0))
    summary = summarise(run_episode(s))
    assert summary["flow_gain"]["samples"] > 1000
    assert summary["flow_gain"]["gain"] == pytest.approx(1.3, rel=0.1)      # 1.21 here: the delayed nominal
    # rate lags the emptying cup a little, which biases the fit low by ~7 %
