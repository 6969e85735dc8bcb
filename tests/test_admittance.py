"""Admittance: wrench shifting, payload compensation, deadband, saturation, fault rejection."""

from __future__ import annotations

import numpy as np

from control.admittance import Admittance, AdmittanceParams, Payload, WrenchEstimator, shift_wrench


def test_shift_wrench_conserves_power(rng):
    w = rng.normal(size=6)
    a, b = rng.normal(size=3), rng.normal(size=3)
    v_b, omega = rng.normal(size=3), rng.normal(size=3)
    v_a = v_b + np.cross(omega, a - b)           # rigid-body velocity at a from the twist at b
    wa = w
    wb = shift_wrench(w, a, b)
    assert abs((wa[:3] @ v_a + wa[3:] @ omega) - (wb[:3] @ v_b + wb[3:] @ omega)) < 1e-12


def test_static_payload_reads_zero_external_wrench(rng):
    est = WrenchEstimator(AdmittanceParams(bias_samples=5))
    payload = Payload(0.45, np.array([0.0, 0.01, -0.02]))
    bias = np.array([0.7, -0.4, 1.1, 0.03, -0.02, 0.01])
    for k in range(50):
        angle = 0.03 * k
        c, s = np.cos(angle), np.sin(angle)
        rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        reading = est.static_load(rot, payload) + bias         # what a perfect sensor reads at rest
        w = est.estimate(reading, rot, np.zeros(3), np.array([0, -0.04, 0.05]), payload, np.zeros(3))
        np.testing.assert_allclose(w, 0.0, atol=1e-9)


def test_pushes_become_twists_with_deadband_and_saturation():
    p = AdmittanceParams()
    adm = Admittance(p, 0.001)
    small = np.array([0.5 * p.force_deadband_n, 0, 0, 0, 0, 0])
    for _ in range(500):
        u = adm.step(small)
    assert np.all(u == 0.0)
    big = np.array([0.0, 0.0, 1000.0, 50.0, 0.0, 0.0])
    for _ in range(2000):
        u = adm.step(big)
    assert np.linalg.norm(u[:3]) <= p.max_linear_speed + 1e-12
    assert np.linalg.norm(u[3:]) <= p.max_angular_speed + 1e-12
    push = np.array([0.0, 0.0, 0.0, 1.5, 0.0, 0.0])
    adm.reset()
    for _ in range(3000):
        u = adm.step(push)
    # Steady state of M du/dt + D u = w - deadband: u = (1.5 - deadband) / D.
    assert abs(u[3] - (1.5 - p.torque_deadband_nm) / p.damping[3]) < 1e-6


def test_nan_and_spike_samples_are_rejected_and_counted():
    est = WrenchEstimator(AdmittanceParams(bias_samples=1))
    payload = Payload(0.3, np.zeros(3))
    rot = np.eye(3)
    rest = est.static_load(rot, payload)
    est.estimate(rest, rot, np.zeros(3), np.zeros(3), payload, np.zeros(3))
    for bad in (np.full(6, np.nan), rest + np.array([1000.0, 0, 0, 0, 0, 0])):
        w = est.estimate(bad, rot, np.zeros(3), np.zeros(3), payload, np.zeros(3))
        assert np.all(np.isfinite(w)) and np.linalg.norm(w) < 1e-9
    assert est.rejected == 2


def test_short_strong_bump_is_flagged_as_disturbance():
    adm = Admittance(AdmittanceParams(), 0.001)
    flags = []
    for k in range(300):
        f = 80.0 if 100 <= k < 150 else 0.0
        adm.step(np.array([f, 0, 0, 0, 0, 0]))
        flags.append(adm.disturbance)
    assert any(flags[100:160]) and not any(flags[:100])


def test_rebias_absorbs_a_load_the_payload_model_does_not_know():
    """The cup was refilled with 60 g more than the robot was told: a residual of 0.59 N until the bias
    is learnt again at rest, then zero (to the reading's precision)."""
    est = WrenchEstimator(AdmittanceParams(bias_samples=20))
    told = Payload(0.45, np.array([0.0, 0.0, -0.03]))
    rot = np.eye(3)
    bias = np.array([0.7, -0.4, 1.1, 0.03, -0.02, 0.01])
    lip = np.array([0, -0.04, 0.05])
    for _ in range(20):
        est.estimate(est.static_load(rot, told) + bias, rot, np.zeros(3), lip, told, np.zeros(3))
    truth = Payload(0.51, told.com_in_cup)                    # what really hangs there after the refill
    reading = est.static_load(rot, truth) + bias
    before = est.estimate(reading, rot, np.zeros(3), lip, told, np.zeros(3))
    assert abs(np.linalg.norm(before[:3]) - 0.06 * 9.81) < 1e-9
    est.rebias()
    assert not est.calibrated
    for _ in range(20):
        assert not np.any(est.estimate(reading, rot, np.zeros(3), lip, told, np.zeros(3)))
    assert est.calibrated
    np.testing.assert_allclose(est.estimate(reading, rot, np.zeros(3), lip, told, np.zeros(3)), 0.0, atol=1e-12)


def test_stiffness_settles_at_the_static_deflection_w_over_k():
    """M du/dt + D u + K x = w: a steady push ends at rest at x = (w - deadband) / K; without K the
    hand drifts at (w - deadband) / D."""
    k = np.array([400.0, 400.0, 400.0, 20.0, 20.0, 20.0])
    w = np.array([10.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    p = AdmittanceParams(stiffness=tuple(k), filter_cutoff_hz=1000.0)
    springy = Admittance(p, 0.001)
    free = Admittance(AdmittanceParams(filter_cutoff_hz=1000.0), 0.001)
    for _ in range(20000):
        u = springy.step(w)
        v = free.step(w)
    eff = np.array([10.0 - p.force_deadband_n, 0, 0, 0, 0, 1.0 - p.torque_deadband_nm])
    np.testing.assert_allclose(springy.offset, eff / k, rtol=1e-3, atol=1e-6)
    assert np.abs(u).max() < 1e-6
    np.testing.assert_allclose(v, eff / np.array(p.damping), rtol=1e-3)


def test_overload_reflex_triggers_on_torque_budget_and_releases_after_calm():
    from control.reflex import OverloadReflex

    tau_max = np.array([87, 87, 87, 87, 12, 12, 12.0])
    jac = np.zeros((6, 7))
    jac[3, 5] = 1.0                            # a torque about world x loads joint 6 one to one
    reflex = OverloadReflex(tau_max, 0.001)
    assert not reflex.update(jac, np.array([0, 0, 0, 5.9, 0, 0]))       # 0.49 of 12 N m: fine
    assert reflex.update(jac, np.array([0, 0, 0, 6.1, 0, 0]))           # 0.51: brake
    for _ in range(499):
        assert reflex.update(jac, np.array([0, 0, 0, 2.0, 0, 0]))       # calm, but not for 0.5 s yet
    assert not reflex.update(jac, np.zeros(6))
    assert reflex.triggers == 1 and reflex.braked_ticks == 500
    assert reflex.steady_releases == 0 and not reflex.yielding     # a calm release is not a steady one


def test_overload_reflex_lets_a_steady_push_go_after_the_hold_and_rearms_after_calm():
    """A push the motors can hold (0.6 of a limit, over the 0.5 trigger) is braked for release_s, then yielded
    to; while it lasts only a load above steady_share (0.75) brakes again; after a calm the 0.5 trigger is
    back. Mutation caught: without the steady release (steady_share = 0, the 0.4.1 reflex) the arm stays
    braked as long as the person pushes (the first loop's assertion fails at 0.5 s)."""
    from control.reflex import OverloadReflex, ReflexParams

    tau_max = np.array([87, 87, 87, 87, 12, 12, 12.0])
    jac = np.zeros((6, 7))
    jac[3, 5] = 1.0
    push = np.array([0, 0, 0, 7.2, 0, 0])                               # 0.6 of joint 6's 12 N m
    for steady_share, stays_braked in ((0.75, False), (0.0, True)):
        reflex = OverloadReflex(tau_max, 0.001, ReflexParams(steady_share=steady_share))
        braked = [reflex.update(jac, push) for _ in range(2000)]
        assert all(braked[:500])                                        # held on the brakes for 0.5 s
        assert all(braked[500:]) == stays_braked and any(braked[500:]) == stays_braked
    reflex = OverloadReflex(tau_max, 0.001)
    for _ in range(600):
        reflex.update(jac, push)
    assert not reflex.update(jac, np.array([0, 0, 0, 8.9, 0, 0]))       # 0.74 while yielding: still free
    assert reflex.update(jac, np.array([0, 0, 0, 9.1, 0, 0]))           # 0.76: brake again
    for _ in range(500):
        reflex.update(jac, push)                                        # steady again: let go again
    assert not reflex.engaged and reflex.steady_releases == 2 and reflex.triggers == 2
    for _ in range(500):
        reflex.update(jac, np.zeros(6))                                 # calm for 0.5 s: the trigger is 0.5 again
    assert not reflex.yielding and reflex.update(jac, push)
    # A load under the trigger held before the push must not count towards the hold (the steady timer
    # restarts when the brakes go on): 0.4 for 2 s, then the push is braked its full 0.5 s.
    reflex = OverloadReflex(tau_max, 0.001)
    for _ in range(2000):
        assert not reflex.update(jac, np.array([0, 0, 0, 4.8, 0, 0]))
    assert all(reflex.update(jac, push) for _ in range(500)) and not reflex.update(jac, push)
