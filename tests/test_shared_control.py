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



def test_shifting_a_wrench_and_a_twist_to_another_point_keeps_their_power():
    """control.admittance.shift_wrench / shift_twist: the power f.v + tau.w of a wrench on a rigid body's
    twist is the same about any point (independent truth: rigid-body mechanics); and a twist shifted
    there and back is unchanged. (Mutation caught: either sign of the cross product flipped.)"""
    from control.admittance import shift_twist, shift_wrench

    rng = np.random.default_rng(8)
    for _ in range(200):
        w, v = rng.normal(size=6), rng.normal(size=6)
        a, b = rng.normal(size=3), rng.normal(size=3)
        w_b, v_b = shift_wrench(w, a, b), shift_twist(v, a, b)
        assert np.isclose(w @ v, w_b @ v_b)
        np.testing.assert_allclose(shift_twist(v_b, b, a), v, atol=1e-12)
