"""Planner: the NLP's choice against a dense grid search, point-mass accuracy, fallbacks."""

from __future__ import annotations

import numpy as np
import pytest

from belief.particles import GridBelief
from planner.api import Observation, Planner
from planner.mpc import STOP_UNIT_S
from planner.pour_model import simulate_tilt_pour
from scenarios.runner import robot_pour_model
from scenarios.schema import default_scenario_path, load
from sim.cup import CupGeometry


@pytest.fixture(scope="module")
def model():
    return robot_pour_model(load(default_scenario_path()), CupGeometry())


def _belief(kind: str) -> GridBelief:
    b = GridBelief(50.0, 350.0, 1501)
    if kind == "narrow":
        b.logw = -0.5 * ((b.beta - 160.0) / 5.0) ** 2
    elif kind == "wide":
        b.logw = -0.5 * ((b.beta - 200.0) / 60.0) ** 2
    else:  # bimodal
        b.logw = np.logaddexp(-0.5 * ((b.beta - 120.0) / 8.0) ** 2, -0.5 * ((b.beta - 260.0) / 8.0) ** 2)
    b.logw -= np.log(np.exp(b.logw).sum())
    return b


@pytest.mark.parametrize("kind", ["narrow", "wide", "bimodal"])
@pytest.mark.parametrize("x0, tilt", [(0.0, 0.0), (60.0, 1.5)])
def test_tilt_pour_is_near_the_grid_optimum(model, kind, x0, tilt):
    planner = Planner(model)
    b = _belief(kind)
    planner.plan(b, Observation(0.0, x0, 400.0 - x0, tilt))
    betas, weights = b.compressed(planner.mpc.K)
    p = planner.mpc.tilt_parameters(x0, 400.0 - x0, tilt, betas, weights)
    cand = planner.mpc.plan_tilt_pour(p)
    best_grid = np.inf
    for d in np.linspace(0, planner.mpc.p.max_extra_tilt, 46):
        for z1 in np.linspace(0, planner.mpc.tilt_ubx[1], 121):
            if float(planner.mpc.tilt_rate([d, z1], p)) > float(p[4]) + 1e-9:
                continue
            best_grid = min(best_grid, float(planner.mpc.tilt_cost([d, z1], p)[0]))
    assert cand.cost <= best_grid * 1.01 + 1e-4


def test_point_mass_belief_hits_the_target(model):
    planner = Planner(model)
    for target in (120.0, 180.0):
        b = GridBelief(target - 0.5, target + 0.5, 11)
        plan = planner.plan(b, Observation(0.0, 0.0, 400.0, 0.0))
        assert plan.name == "tilt_pour"
        assert abs(plan.predicted_final_g - target) < 1.0
        # The prediction is the model's own roll-out of the chosen primitive.
        prim = plan.primitive
        again = 1000 * simulate_tilt_pour(model, 0.4, 0.0, prim.extra_tilt, prim.stop_s)
        assert abs(again - plan.predicted_final_g) < 1e-6


def test_stops_when_the_target_is_reached(model):
    planner = Planner(model)
    b = GridBelief(99.5, 100.5, 11)
    plan = planner.plan(b, Observation(0.0, 100.0, 300.0, 0.2))
    assert plan.name == "stop"


def test_forced_failure_falls_back_and_counts(model):
    planner = Planner(model)
    b = _belief("wide")
    good = planner.plan(b, Observation(0.0, 0.0, 400.0, 0.0))
    planner.force_failure = True
    bad = planner.plan(b, Observation(0.1, 0.0, 400.0, 0.0))
    assert bad.fallback and bad.primitive == good.primitive and planner.stats.fallbacks == 1
    fresh = Planner(model)
    fresh.force_failure = True
    first = fresh.plan(b, Observation(0.0, 0.0, 400.0, 0.0))
    assert first.fallback and first.name == "stop"


def test_stalled_granular_stream_chooses_an_unjam_skill(model):
    planner = Planner(model)
    b = _belief("wide")
    plan = planner.plan(b, Observation(0.0, 50.0, 350.0, 1.6, stalled=True))
    assert plan.name in ("shake", "tap")
