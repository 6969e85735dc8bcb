"""Shared control (control/shared_control.py): the plan gives way to a push axis by axis, never adds motion.

Mutation caught: the former projection ``u_plan - firm (u_plan . u_h / |u_h|^2) u_h`` fails
``test_a_push_against_a_faster_plan_adds_no_sideways_motion`` (it commands -0.1 m/s sideways, 2.3 x the
person's own sideways motion) and ``test_yield_never_adds_motion``."""

from __future__ import annotations

import numpy as np
import pytest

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


# ---------------------------------------------------------------- a push to tilt further, held near the pour tilt
from control.shared_control import PUSH_BAND_RAD, TILT, hold_against_more  # noqa: E402


def _rice_model():
    """The robot's nominal pour model of the default scenario (rice, the shipped cup)."""
    from scenarios.runner import robot_pour_model
    from scenarios.schema import default_scenario_path, load
    from sim.cup import CupGeometry

    return robot_pour_model(load(default_scenario_path()), CupGeometry())


def _more(rate: float) -> np.ndarray:
    uh = np.zeros(6)
    uh[TILT] = rate
    return uh


def test_a_push_to_tilt_further_is_cancelled_by_its_share_past_the_pour_tilt():
    """Full yield at or below the pour tilt, none from PUSH_BAND_RAD past it, linear between; a tilt-back
    push and a plan that is not pouring are never held. (Mutations caught: the share without its clip to 1
    commands a tilt-back beyond the push; holding a tilt-back push too; holding with no pour tilt.)"""
    pour = 1.2
    uh = _more(0.38)
    np.testing.assert_array_equal(hold_against_more(uh, pour - 0.1, pour), np.zeros(6))
    np.testing.assert_array_equal(hold_against_more(uh, pour, pour), np.zeros(6))
    half = hold_against_more(uh, pour + 0.5 * PUSH_BAND_RAD, pour)
    assert np.isclose(half[TILT], -0.19) and np.count_nonzero(half) == 1
    far = hold_against_more(uh, pour + 5 * PUSH_BAND_RAD, pour)
    assert far[TILT] == -0.38                                        # the cup holds: u_h + this = 0 on the tilt
    np.testing.assert_array_equal(hold_against_more(_more(-0.3), pour + 0.2, pour), np.zeros(6))
    np.testing.assert_array_equal(hold_against_more(uh, pour + 0.2, None), np.zeros(6))


def test_a_held_more_push_settles_within_the_band_past_the_pour_tilt():
    """Closed loop of the shared control on a kinematic tilt (d tilt / dt = u_r + u_h on the tilt axis, the
    QP's job when nothing saturates): a firm 0.38 rad/s "more" push held for 2 s against a tilt-pour that
    pours at 1.2 rad. With the hold the cup ends within PUSH_BAND_RAD past it; without, the push takes it
    0.3 rad further (population 0.4.3, person 25). When the push ends the plan brings it back.
    (Mutation caught: SharedControl.step ignoring its pour_tilt.)"""
    import pinocchio as pin

    from planner.pour_model import onset_tilt
    from planner.primitives import TiltPour
    from scenarios.command import HoldGains, SharedControl

    model = _rice_model()
    cup_kg = 0.25
    plan = TiltPour(extra_tilt=1.2 - onset_tilt(model, cup_kg), stop_s=10.0, model=model)
    home_lip, home_rot, dt = np.zeros(3), np.eye(3), 1e-3

    class Kin:                                  # the lip at its pour point, the cup in its pour plane
        lip_pos = home_lip

    def run(hold: bool, push_s: float, total_s: float) -> float:
        shared = SharedControl(HoldGains(2.0, 3.0, 0.1, 6.0, 8.0), home_lip, home_rot, dt)
        tilt = 1.2
        for k in range(int(total_s / dt)):
            t = k * dt
            Kin.cup_rot = pin.utils.rpyToMatrix(tilt, 0.0, 0.0) @ home_rot
            uh = _more(0.38) if t < push_s else np.zeros(6)
            pour_tilt = plan.pour_tilt(t, cup_kg) if hold else None
            ur = shared.step(plan.twist(t, tilt, cup_kg), uh, Kin, tilt, pour_tilt)
            tilt += dt * (ur[TILT] + uh[TILT])
        return tilt

    held, free = run(True, 2.0, 2.0), run(False, 2.0, 2.0)
    assert 1.2 + 0.5 * PUSH_BAND_RAD < held <= 1.2 + PUSH_BAND_RAD
    assert held <= 1.2 + 0.06                                       # the documented 0.05 rad, not a wider band
    assert free > 1.2 + 0.3
    assert abs(run(True, 2.0, 5.0) - 1.2) < 0.01                    # released: back to the pour tilt


def test_only_a_pouring_tilt_pour_has_a_pour_tilt():
    """planner.api.Plan.pour_tilt: a tilt-pour's onset + extra tilt until its stop time, then None (it
    returns upright); a stop has none."""
    from planner.api import Plan
    from planner.pour_model import onset_tilt
    from planner.primitives import Stop, TiltPour

    model = _rice_model()
    pour = Plan(TiltPour(0.1, 3.0, model), t0=5.0, cost=0.0, predicted_final_g=0.0)
    assert np.isclose(pour.pour_tilt(7.9, 0.2), onset_tilt(model, 0.2) + 0.1)
    assert pour.pour_tilt(8.1, 0.2) is None
    assert Plan(Stop(model), t0=5.0, cost=0.0, predicted_final_g=0.0).pour_tilt(6.0, 0.2) is None


# ---------------------------------------------------------------- a push carrying the lip off its pour point
from control.shared_control import LIP_BAND_M, LIP_FREE_M, hold_lip_near  # noqa: E402


def test_only_the_outward_part_of_a_push_past_the_free_radius_is_cancelled():
    """Within LIP_FREE_M nothing; beyond it the push's horizontal component away from the pour point is
    cancelled by the share of the band it has crossed (all of it at the band's end); inward, tangential,
    vertical and angular motion are kept. (Mutations caught: cancelling the whole horizontal push instead of
    its outward part; the share without its clip to 1; no free radius.)"""
    home = np.array([0.4, 0.0, 0.3])
    uh = np.array([0.1, 0.2, 0.05, 0.3, 0.0, 0.0])
    np.testing.assert_array_equal(hold_lip_near(uh, home + [0.0, 0.9 * LIP_FREE_M, 0.0], home), np.zeros(6))
    half = hold_lip_near(uh, home + [0.0, LIP_FREE_M + 0.5 * LIP_BAND_M, 0.0], home)
    np.testing.assert_allclose(half, [0.0, -0.1, 0.0, 0.0, 0.0, 0.0])      # half of the outward 0.2 m/s in y
    far = hold_lip_near(uh, home + [0.0, 3 * (LIP_FREE_M + LIP_BAND_M), 0.0], home)
    np.testing.assert_allclose(far, [0.0, -0.2, 0.0, 0.0, 0.0, 0.0])       # x (tangential) and z kept
    inward = np.array([0.0, -0.2, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(hold_lip_near(inward, home + [0.0, 0.2, 0.0], home), np.zeros(6))


def test_a_long_sideways_push_no_longer_carries_the_lip_off_the_bowl():
    """Closed loop of the shared control on a kinematic lip (d lip / dt = u_r + u_h, linear part): the
    sideways part of a real hand's push (population 0.4.4-hold, person 51: 0.17 m/s in y, -0.14 in x) held
    for 3 s. The hold twist alone pulls back at most 0.1 m/s, so the lip drifts tens of cm; with hold_lip it
    stays within LIP_FREE_M + LIP_BAND_M. (Mutation caught: SharedControl.step ignoring hold_lip.)"""
    import pinocchio as pin

    from scenarios.command import HoldGains, SharedControl

    home_lip, home_rot, dt = np.array([0.4, 0.0, 0.3]), np.eye(3), 1e-3
    uh = np.array([-0.137, 0.167, -0.06, 0.0, 0.0, 0.0])

    class Kin:
        cup_rot = pin.utils.rpyToMatrix(1.2, 0.0, 0.0) @ home_rot

    def run(hold: bool) -> float:
        shared = SharedControl(HoldGains(2.0, 3.0, 0.1, 6.0, 8.0), home_lip, home_rot, dt)
        Kin.lip_pos = home_lip.copy()
        for _ in range(3000):
            ur = shared.step(np.zeros(6), uh, Kin, 1.2, None, hold)
            Kin.lip_pos = Kin.lip_pos + dt * (ur[:3] + uh[:3])
        return float(np.hypot(*(Kin.lip_pos - home_lip)[:2]))

    assert run(True) <= LIP_FREE_M + LIP_BAND_M
    assert run(True) <= 0.05                                        # the documented 5 cm, not a wider band
    assert run(False) > 0.15


def test_the_holds_pass_a_real_hands_off_axis_push_and_a_nan_untouched():
    """Only the tilt rate of a push past the pour tilt is cancelled (a real hand's "more" has sideways, lift
    and roll parts: population 0.2.2 person 41's push), and only the horizontal outward part of a push that
    carries the lip off: a lip below its pour point but over it is not held. A NaN push is never held: the
    holds add nothing non-finite (the tick's NaN guards are upstream, in the wrench estimator).
    (Mutations caught: cancelling the whole push or all its rotation past the pour tilt; a 3-D lip distance;
    'uh <= 0' guards, which let a NaN through.)"""
    uh = np.array([-0.009, -0.043, -0.008, 0.19, 0.037, 0.088])
    out = hold_against_more(uh, 1.2 + 2 * PUSH_BAND_RAD, 1.2)
    np.testing.assert_array_equal(np.flatnonzero(out), [TILT])
    home = np.array([0.4, 0.0, 0.3])
    below = home + [0.02, 0.0, -0.1]                  # 2 cm out horizontally (free), 10 cm below its pour point
    np.testing.assert_array_equal(hold_lip_near(np.array([0.2, 0.0, -0.2, 0.0, 0.0, 0.0]), below, home), np.zeros(6))
    nan = np.full(6, np.nan)
    assert np.all(hold_against_more(nan, 1.5, 1.2) == 0.0)
    assert np.all(hold_lip_near(nan, home + [0.0, 0.1, 0.0], home) == 0.0)


@pytest.mark.parametrize("policy, hold_lip", [("belief_mpc", True), ("point_estimate", False)])
def test_the_robots_tick_hands_its_holds_to_the_shared_control(monkeypatch, policy, hold_lip):
    """The wiring in scenarios.robot.RobotStack.tick: the resolved hold_lip reaches SharedControl.step_plan on
    every tick, and a pour tilt only with hold_pour_tilt on, then the plan's (contents included); the plan,
    the time, the contents and the tilt are the tick's own (the plan client's plan, the observer's effective
    contents, the sensed tilt). (Mutations caught: hold_lip passed as a constant; pour_tilt passed with
    hold_pour_tilt off; the contents without the volume scale (cup_g / 1000, review of session 26); the tilt
    and the contents swapped.)"""
    from scenarios import command
    from scenarios.runner import EpisodeHooks, run_episode
    from scenarios.schema import default_scenario_path, load

    seen: list[tuple] = []
    robots: list = []
    scaled = [0]
    step_plan = command.SharedControl.step_plan

    def spy(self, plan, t, cup_kg, uh, kin, tilt, pour_tilt=None, hold_lip=False):
        robot = robots[-1]
        assert plan is robot.plan_client.plan and tilt == robot._last_tilt
        assert cup_kg == robot.observer.effective_cup_kg and type(cup_kg) is float
        scaled[0] += robot.observer.volume_scale != 1.0 and robot.observer.cup_g > 0.0
        seen.append((pour_tilt, hold_lip))
        return step_plan(self, plan, t, cup_kg, uh, kin, tilt, pour_tilt, hold_lip)

    monkeypatch.setattr(command.SharedControl, "step_plan", spy)
    hooks = EpisodeHooks(on_build=lambda world, robot, person: robots.append(robot))
    s = load(default_scenario_path()).replace("", duration_s=4.5).replace("robot", policy=policy, particles=100)
    run_episode(s, hooks=hooks)
    assert seen and {h for _, h in seen} == {hold_lip}
    if policy == "belief_mpc":               # its volume scale moves off 1 at ~4.1 s: a contents without it differs
        assert scaled[0] > 100
    assert all(p is None for p, _ in seen)
    seen.clear()
    run_episode(s.replace("robot", hold_pour_tilt=True), hooks=hooks)
    tilts = [p for p, _ in seen if p is not None]
    assert tilts and all(0.5 < p < 2.5 for p in tilts)              # a pour tilt (rad) while a tilt-pour pours


@pytest.mark.parametrize("compiled", [False, True])
def test_new_gains_bring_their_slew_limits(compiled):
    """SharedControl's slew step follows its gains when they are replaced (it was computed once from the
    first gains: found by review, session 26). A plan twist far past both sets of limits from rest moves u_r
    by exactly the new gains' slew times dt on each axis. Mutation caught: the step kept from construction."""
    from types import SimpleNamespace

    from scenarios.command import HoldGains, SharedControl

    dt = 1e-3
    home_lip, home_rot = np.array([0.5, 0.0, 0.3]), np.eye(3)
    shared = SharedControl(HoldGains(lin=2.0, rot=2.0, speed_max=0.1, slew_lin=4.0, slew_rot=8.0), home_lip,
                           home_rot, dt, compiled=compiled)
    shared.gains = HoldGains(lin=2.0, rot=2.0, speed_max=0.1, slew_lin=1.0, slew_rot=3.0)
    kin = SimpleNamespace(lip_pos=home_lip.copy(), cup_rot=home_rot.copy())
    ur = shared.step(np.full(6, 100.0), np.zeros(6), kin, 0.0)
    assert np.array_equal(ur, np.array([1.0] * 3 + [3.0] * 3) * dt)
