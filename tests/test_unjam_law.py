"""The world's un-jam law under shaking, at several points: below, near and above the threshold, at two
rates (sim/cup.py ``step_pour`` with sim/flow_laws.py ``unjam_probability_shake``).

Independent truth: the law's own statement, hazard ``rate * max(a / a_th - 1, 0)``, integrated in closed
form, P(un-jammed by T) = 1 - exp(-hazard T), against Monte-Carlo over the world's tick-by-tick draws.
Mutations caught: "always un-jams" and "no threshold" (below threshold, the stream must stay jammed);
"double hazard" (at 1.5 and 2.4 x threshold the law gives 0.53 and 0.65, doubled 0.78 and 0.88). Above
the tap threshold (2.5 x for rice) the onset of the acceleration also counts as one knock.
Taps are not tested here: the world's agitation envelope lets a knock count as shaking too (the issue on
tests and input; the note says so)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.cup import PourState, step_pour
from sim.materials import BUILTIN
from tests.test_flow import CUP

RICE = BUILTIN["rice"]


def _share_unjammed(accel: float, seconds: float, trials: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    freed = 0
    for _ in range(trials):
        state = PourState(initial_kg=0.35, cup_kg=0.35, jammed=True)
        for _ in range(int(round(seconds / 0.001))):
            step_pour(state, RICE, CUP, 1.8, 0.001, np.array([0, -0.045, 0.85]), np.zeros(3), np.array([0, -1.0]),
                      accel, np.array([0, -0.13]), 0.09, 0.55, rng)
            if not state.jammed:
                freed += 1
                break
    return freed / trials


@pytest.mark.parametrize("ratio", [0.0, 0.5, 0.95])
def test_shaking_below_the_threshold_never_unjams(ratio):
    assert _share_unjammed(ratio * RICE.shake_threshold_mps2, 2.0, 60, seed=1) == 0.0


@pytest.mark.parametrize("ratio, seconds", [(1.5, 0.5), (2.4, 0.25)])     # 2.4 x: just below a knock
def test_shaking_above_the_threshold_unjams_at_the_laws_rate(ratio, seconds):
    expected = 1.0 - math.exp(-RICE.shake_rate_per_s * (ratio - 1.0) * seconds)
    measured = _share_unjammed(ratio * RICE.shake_threshold_mps2, seconds, 300, seed=2)
    assert abs(measured - expected) < 0.12, (measured, expected)    # 300 trials: 4 sigma <= 0.12
