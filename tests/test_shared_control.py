"""Shared control (control/shared_control.py): the plan gives way to a push axis by axis, never adds motion.

Mutation caught: the former projection ``u_plan - firm (u_plan . u_h / |u_h|^2) u_h`` fails
``test_a_push_against_a_faster_plan_adds_no_sideways_motion`` (it commands -0.1 m/s sideways, 2.3 x the
person's own sideways motion) and ``test_yield_never_adds_motion``."""

from __future__ import annotations

import numpy as np

from control.shared_control import FIRM_TWIST, yield_to_push


def test_a_push_against_a_faster_plan_adds_no_sideways_motion():
    u_plan = np.array([0.0, 0.0, 0.0, -0.6, 0.0, 0.0])              # stop: back upright at 0.6 rad/s
    uh = np.array([-0.009, -0.043, -0.008, 0.19, 0.037, 0.088])     # a real hand's "more" (population p41)
    out = yield_to_push(u_plan, uh)
    np.testing.assert_array_equal(out, np.zeros(6))                 # tilt yields fully, nothing else moves


def test_yield_never_adds_motion():
    rng = np.random.default_rng(3)
    for _ in range(2000):
        u_plan = rng.normal(0, 0.3, 6) * (rng.random(6) < 0.6)
        uh = rng.normal(0, 0.1, 6) * (rng.random(6) < 0.7)
        out = yield_to_push(u_plan, uh)
        assert np.all(np.abs(out) <= np.abs(u_plan) + 1e-15)
        assert np.all(out * u_plan >= 0.0)                          # never reverses the plan
        keep = u_plan * uh >= 0.0
        np.testing.assert_array_equal(out[keep], u_plan[keep])      # along the push or unpushed: unchanged


def test_firmness_is_per_axis():
    u_plan = np.array([0.0, 0.1, 0.0, 0.4, 0.0, 0.0])
    half = np.array([0.0, -0.5 * FIRM_TWIST[1], 0.0, -2.0 * FIRM_TWIST[3], 0.0, 0.0])
    out = yield_to_push(u_plan, half)
    assert out[3] == 0.0                                            # a firm tilt-back stops the tilt
    assert np.isclose(out[1], 0.05)                                 # a light sideways push halves that axis

