"""The robot's own stop can wait just below the onset before going upright (MPCParams.stop_pause_s).

Mutations caught (each tried once): the hold tilted the cup *up* to the hold tilt from upright; the wait
restarted at every replan (the planner handing back a new stop each time, so it never goes upright). Also
asserted: the person's latched stop goes straight upright (the person said done).
"""

from __future__ import annotations

import numpy as np

from belief.particles import GridBelief
from planner.api import Observation, Planner
from planner.mpc import MPCParams
from planner.pour_model import onset_tilt
from planner.primitives import Stop
from scenarios.plan_client import PlanClient
from scenarios.runner import robot_pour_model
from scenarios.schema import default_scenario_path, load
from sim.cup import CupGeometry


def _model():
    return robot_pour_model(load(default_scenario_path()), CupGeometry())


def test_a_waiting_stop_returns_to_the_hold_waits_then_goes_upright_and_never_tilts_up():
    m = _model()
    s = Stop(m, hold_tilt=1.0, hold_s=2.0)
    assert s.twist(0.0, 1.5)[3] < -0.1                       # above the hold: back towards it
    assert abs(s.twist(0.5, 1.0)[3]) == 0.0                  # at the hold: still
    assert s.twist(0.5, 0.4)[3] == 0.0                       # below the hold (upright already): no tilting up
    assert s.twist(2.5, 1.0)[3] < -0.1                       # after the wait: upright
    plain = Stop(m)
    assert plain.twist(0.5, 1.0)[3] < -0.1 and plain.twist(0.5, 0.4)[3] < 0.0


def test_the_planner_keeps_one_waiting_stop_and_a_latched_stop_goes_upright():
    m = _model()
    planner = Planner(m, MPCParams(stop_pause_s=2.5))
    b = GridBelief(50.0, 350.0, 1501)
    b.logw = -0.5 * ((b.beta - 100.0) / 1.0) ** 2
    b.logw -= np.log(np.exp(b.logw).sum())
    first = planner.plan(b, Observation(10.0, 101.0, 299.0, 1.3))     # past the target: stop
    again = planner.plan(b, Observation(10.1, 101.0, 299.0, 1.25))
    assert first.name == "stop" and again is first                     # the wait is not restarted
    hold = first.primitive.hold_tilt
    assert first.primitive.hold_s == 2.5
    assert abs(hold - (float(onset_tilt(m, 0.299)) - 0.15)) < 1e-12
    client = PlanClient(None, 10.0, m, latch_stops=False)
    assert client._stop(0.0, 100.0).primitive.hold_s == 0.0            # the person's stop: straight upright
