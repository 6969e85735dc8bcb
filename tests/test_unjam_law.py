"""The world's un-jam law at several points: shaking below, near and above its threshold, a steady push,
knocks below and above the tap threshold, and a shove (sim/cup.py ``step_pour``, sim/agitation.py,
sim/flow_laws.py).

Independent truth: the law's own statement in closed form. Shaking is a square wave of lateral acceleration
(|a| = A always, its sign flipping every half period h), so the peak-held amplitude is A throughout and the
third reversal, after which the axis counts as oscillating, comes at t = 3h; the hazard
``rate * max(A / a_th - 1, 0)`` then gives P(un-jammed by T) = 1 - exp(-hazard (T - 3h)). A knock above the
tap threshold frees the stream with the material's tap probability (times a smooth step of width 10 %).
Mutations caught: "always un-jams" and "no threshold" (below threshold the stream must stay jammed);
"double hazard" (at 1.5 and 2.4 x threshold the law gives 0.53 and 0.65, doubled 0.78 and 0.88); the old
envelope law of versions <= 0.3.2, which counted any acceleration above the threshold as shaking (a steady
push and knocks below the tap threshold then free the stream); oscillation by reversals alone, without the
duty (a train of knocks then frees it); a knock counted however long it lasts (a 0.2 s shove then frees
it).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
import pytest

from sim.cup import PourState, step_pour
from sim.materials import BUILTIN
from tests.test_flow import CUP

RICE = BUILTIN["rice"]
DT = 0.001
HALF_PERIOD_S = 0.1                      # a 5 Hz shake


def _share_unjammed(accel: Callable[[float], np.ndarray], seconds: float, trials: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    freed = 0
    for _ in range(trials):
        state = PourState(initial_kg=0.35, cup_kg=0.35, jammed=True)
        for i in range(int(round(seconds / DT))):
            step_pour(state, RICE, CUP, 1.8, DT, np.array([0, -0.045, 0.85]), np.zeros(3), np.array([0, -1.0]),
                      accel(i * DT), np.array([0, -0.13]), 0.09, 0.55, rng)
            if not state.jammed:
                freed += 1
                break
    return freed / trials


def _square_shake(amplitude: float) -> Callable[[float], np.ndarray]:
    return lambda t: np.array([0.0, amplitude * (1.0 if int(t / HALF_PERIOD_S) % 2 == 0 else -1.0), 0.0])


def _pulses(peak: float, width_s: float, every_s: float) -> Callable[[float], np.ndarray]:
    return lambda t: np.array([0.0, 0.0, peak if (t % every_s) < width_s else 0.0])


@pytest.mark.parametrize("ratio", [0.0, 0.5, 0.95])
def test_shaking_below_the_threshold_never_unjams(ratio):
    assert _share_unjammed(_square_shake(ratio * RICE.shake_threshold_mps2), 2.0, 60, seed=1) == 0.0


@pytest.mark.parametrize("ratio, seconds", [(1.5, 0.8), (2.4, 0.55)])
def test_shaking_above_the_threshold_unjams_at_the_laws_rate(ratio, seconds):
    expected = 1.0 - math.exp(-RICE.shake_rate_per_s * (ratio - 1.0) * (seconds - 3 * HALF_PERIOD_S))
    measured = _share_unjammed(_square_shake(ratio * RICE.shake_threshold_mps2), seconds, 300, seed=2)
    assert abs(measured - expected) < 0.12, (measured, expected)    # 300 trials: 4 sigma <= 0.12


def test_a_steady_push_is_no_shaking():
    """2 s of a constant 2 x threshold acceleration (a shove that never reverses): no oscillation."""
    assert _share_unjammed(lambda t: np.array([0.0, 2.0 * RICE.shake_threshold_mps2, 0.0]), 2.0, 60, seed=3) == 0.0


def test_a_train_of_knocks_is_no_shaking():
    """The robot's tap primitive's shape: 80 ms down-and-back pulses (acceleration one cosine period, so
    two sign reversals each), four a second, peak 0.9 x the tap threshold, for 3 s: reversals enough, but
    rests between the pulses; no knock above the tap threshold either."""
    peak = 0.9 * RICE.tap_threshold_mps2

    def taps(t: float) -> np.ndarray:
        phase = t % 0.25
        return np.array([0.0, 0.0, -peak * math.cos(2 * math.pi * phase / 0.08) if phase < 0.08 else 0.0])

    assert _share_unjammed(taps, 3.0, 60, seed=7) == 0.0


def test_knocks_below_the_tap_threshold_never_unjam():
    """30 ms knocks at 0.9 x the tap threshold (1.8 x the shake threshold), two a second for 3 s."""
    peak = 0.9 * RICE.tap_threshold_mps2
    assert peak > RICE.shake_threshold_mps2
    assert _share_unjammed(_pulses(peak, 0.03, 0.5), 3.0, 60, seed=4) == 0.0


def test_one_knock_above_the_tap_threshold_unjams_with_the_tap_probability():
    peak = 1.5 * RICE.tap_threshold_mps2
    step = 1.0 / (1.0 + math.exp(-(peak - RICE.tap_threshold_mps2) / (0.1 * RICE.tap_threshold_mps2)))
    expected = RICE.tap_probability * step
    measured = _share_unjammed(_pulses(peak, 0.03, 10.0), 0.2, 400, seed=5)
    assert abs(measured - expected) < 0.1, (measured, expected)     # 400 trials: 4 sigma = 0.1


def test_a_shove_above_the_tap_threshold_is_no_knock():
    """0.2 s at 1.5 x the tap threshold, once: longer than a knock, and no oscillation."""
    assert _share_unjammed(_pulses(1.5 * RICE.tap_threshold_mps2, 0.2, 10.0), 0.5, 60, seed=6) == 0.0


def test_a_strong_shake_is_not_also_a_train_of_knocks():
    """A 5 Hz sine at 1.2 x the tap threshold: its peaks pass the tap threshold for < 60 ms each; once the
    shake is recognised they add no knocks (measured with the knocks counted too: 10 a second)."""
    from sim.agitation import Agitation

    ag = Agitation(RICE.shake_threshold_mps2, RICE.tap_threshold_mps2)
    amp = 1.2 * RICE.tap_threshold_mps2
    knocks = 0
    for i in range(2000):
        t = i * DT
        shake, knock = ag.update(np.array([0.0, amp * math.sin(2 * math.pi * 5.0 * t), 0.0]), DT)
        knocks += knock > 0.0 and t > 0.5
    assert shake > RICE.shake_threshold_mps2 and knocks == 0


def test_a_refill_forgets_the_shaking():
    """A new pour starts with no shaking remembered: right after a refill, a shake needs its own three
    reversals again (mutation caught: PourState.refill without the agitation reset)."""
    state = PourState(initial_kg=0.35, cup_kg=0.35, jammed=True)
    rng = np.random.default_rng(0)
    shake = _square_shake(2.0 * RICE.shake_threshold_mps2)
    for i in range(600):
        step_pour(state, RICE, CUP, 0.1, DT, np.array([0, -0.045, 0.85]), np.zeros(3), np.array([0, -1.0]),
                  shake(i * DT), np.array([0, -0.13]), 0.09, 0.55, rng)
    assert state.agitation.update(shake(0.6), DT)[0] > 0.0          # shaking recognised by then
    state.refill(0.35)
    assert state.agitation.update(shake(0.0), DT)[0] == 0.0


def test_a_sine_shake_unjams_at_the_rate_of_its_peak_held_amplitude():
    """A 5 Hz sine at 1.5 x the threshold for 1 s. The law's amplitude is the peak-held |a| (0.3 s decay),
    integrated here from the sine itself from the third reversal on (at (3 pi + asin(1/3)) / omega: the
    reversal level is half the threshold, a third of the amplitude): P = 0.50. Mutation caught: the
    instantaneous |a| instead of the envelope gives 0.31."""
    amp, omega, seconds = 1.5 * RICE.shake_threshold_mps2, 2 * math.pi * 5.0, 1.0
    onset = (3 * math.pi + math.asin(1.0 / 3.0)) / omega
    env, hazard = 0.0, 0.0
    for i in range(int(round(seconds / DT))):
        t = i * DT
        env = max(abs(amp * math.sin(omega * t)), env * math.exp(-DT / 0.3))
        if t >= onset:
            hazard += RICE.shake_rate_per_s * max(env / RICE.shake_threshold_mps2 - 1.0, 0.0) * DT
    expected = 1.0 - math.exp(-hazard)
    measured = _share_unjammed(lambda t: np.array([0.0, amp * math.sin(omega * t), 0.0]), seconds, 400, seed=8)
    assert abs(measured - expected) < 0.1, (measured, expected)     # 400 trials: 4 sigma = 0.1
