"""The MPC's NLPs compiled to C (planner.codegen, MPCParams.compiled) plan exactly as the interpreted ones.

The compiled functions are CasADi's own generated C of the same expression graphs, built without
fast-math, so every plan must agree bit for bit with the SX virtual machine's, warm starts included.
Mutations caught (each tried once): the compiled solver built without the interpreted one's options
(convexification off: other iterates), and ``-ffast-math`` in the flags (reassociated arithmetic differs
in the last bits).
"""

from __future__ import annotations

import numpy as np
import pytest

from belief.particles import GridBelief
from planner.api import Observation, Planner
from planner.mpc import MPCParams
from scenarios.runner import robot_pour_model
from scenarios.schema import default_scenario_path, load
from sim.cup import CupGeometry


def _belief(mean: float, sd: float) -> GridBelief:
    b = GridBelief(50.0, 350.0, 1501)
    b.logw = -0.5 * ((b.beta - mean) / sd) ** 2
    b.logw -= np.log(np.exp(b.logw).sum())
    return b


def _key(plan) -> str:
    """Everything a plan says, as text (so that NaN equals NaN and every float is compared exactly)."""
    return repr((plan.name, plan.cost, plan.predicted_final_g,
                 [(k.name, sorted(k.params.items()), k.cost, k.predicted_final_g) for k in plan.candidates]))


def test_compiled_plans_are_the_interpreted_plans_bit_for_bit(tmp_path, monkeypatch):
    """Rice (granular: the tilt-pour, shake and tap NLPs), beliefs wide, narrow and low, a stall among the
    observations, each planner warm-starting from its own previous solutions."""
    monkeypatch.setenv("PHRI_POUR_CASADI_CACHE", str(tmp_path))
    model = robot_pour_model(load(default_scenario_path()), CupGeometry())
    vm = Planner(model, MPCParams())
    cc = Planner(model, MPCParams(compiled=True))
    assert any(tmp_path.glob("tilt_pour-*.so"))          # the compiled path was really taken
    for mean, sd in ((200.0, 60.0), (160.0, 5.0), (60.0, 10.0)):
        b = _belief(mean, sd)
        for t, (x0, tilt, stalled) in enumerate(((0.0, 0.0, False), (40.0, 1.2, False), (45.0, 1.25, True),
                                                 (58.0, 1.1, False))):
            obs = Observation(float(t), x0, 400.0 - x0, tilt, stalled=stalled)
            a, c = vm.plan(b, obs), cc.plan(b, obs)
            assert _key(a) == _key(c)
    assert vm.mpc.stats.failures == cc.mpc.stats.failures == 0
