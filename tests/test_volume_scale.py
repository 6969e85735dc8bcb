"""The volume scale (planner.volume_scale) against independent truths.

- Streams drawn from the nominal law itself with a known volume scale v and flow gain g, delayed as the
  scale delays them: the estimate lands within two grid steps of v and its gain within 10 % of g, where the
  flow gain alone (planner.flow_gain) cannot explain a stream the nominal model says is zero.
  (Mutation caught: the grid's v not applied to the contents: 2 failed.)
- The MPC's prediction with a volume scale equals a direct float simulation on effective contents
  (v x grams), its masses divided by v (mutation caught: the NLP not dividing by v: 2 failed).
"""

from __future__ import annotations

import numpy as np
import pytest

from belief.particles import GridBelief
from planner.api import Planner
from planner.mpc import MPCParams
from planner.pour_model import mass_rate, onset_tilt, simulate_tilt_pour
from planner.volume_scale import VolumeScaleEstimator
from scenarios.runner import robot_pour_model
from scenarios.schema import default_scenario_path, load
from sim.cup import CupGeometry


@pytest.fixture(scope="module")
def water():
    return robot_pour_model(load(default_scenario_path()).replace("material", name="water"), CupGeometry())


def _drive(model, v_true: float, g_true: float, seed: int) -> VolumeScaleEstimator:
    est = VolumeScaleEstimator(model)
    rng = np.random.default_rng(seed)
    dt, cup_g, t = 0.001, 400.0, 0.0
    delay = est.delay_s
    past = []                                              # (t, true stream) as it reaches the scale later
    for hold in range(12):                                 # tilt held at levels around the real onset
        onset = float(onset_tilt(model, v_true * cup_g / 1000.0))
        tilt = onset + rng.uniform(-0.02, 0.12)
        for _ in range(1500):
            true = 1000.0 * g_true * float(mass_rate(model, v_true * cup_g / 1000.0, tilt, 0.0)) / v_true
            cup_g -= true * dt
            past.append((t, true))
            while past and past[0][0] < t - delay:
                past.pop(0)
            measured = past[0][1] + 0.3 * rng.standard_normal()
            est.update(t, measured, tilt, cup_g)
            t += dt
    return est


@pytest.mark.parametrize("v_true, g_true", [(1.08, 1.0), (0.92, 1.25)])
def test_the_scale_and_gain_are_recovered_from_streams_the_nominal_law_gets_wrong(water, v_true, g_true):
    est = _drive(water, v_true, g_true, seed=1)
    step = (est.hi / est.lo) ** (1.0 / (est.points - 1))
    assert abs(np.log(est.scale / v_true)) <= 2 * np.log(step) + 1e-9, est.scale
    assert abs(est.gain / g_true - 1.0) < 0.1, est.gain
    assert est.samples > 100


def test_the_nominal_model_is_far_off_for_these_streams(water):
    """The truth the estimator is tested on is not explainable by a gain: near the real onset of a 8 %
    lighter material the nominal model streams nothing at all."""
    cup = 0.4
    tilt = float(onset_tilt(water, 1.08 * cup)) + 0.01
    assert float(mass_rate(water, cup, tilt, 0.0)) == 0.0
    assert float(mass_rate(water, 1.08 * cup, tilt, 0.0)) > 0.0


@pytest.mark.parametrize("v", [0.9, 1.0, 1.12])
def test_the_mpc_predicts_on_effective_contents(water, v):
    planner = Planner(water, MPCParams())
    b = GridBelief(50.0, 350.0, 301)
    betas, weights = b.compressed(planner.mpc.K)
    x0, cup_g, tilt, gain = 20.0, 380.0, 0.6, 1.1
    p = planner.mpc.tilt_parameters(x0, cup_g, tilt, betas, weights, gain, volume_scale=v)
    assert p[3] == pytest.approx(float(onset_tilt(water, v * cup_g / 1000.0)))
    z = np.array([0.12, 0.8])
    reach = float(p[5])
    final = float(planner.mpc.tilt_cost(z, p)[1])
    direct = x0 + 1000.0 * float(simulate_tilt_pour(water, v * cup_g / 1000.0, tilt, z[0], reach + 10.0 * z[1],
                                                    gain=gain)) / v
    assert final == pytest.approx(direct, rel=1e-4)      # the NLP head is a B-spline, the float one a table
