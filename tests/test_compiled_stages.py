"""The tick's compiled stages (control/compiled_stages.py) against their readable definitions, bit for bit.

Each twin must give the same numbers as the Python it replaces, not close ones: a closed loop amplifies a
last-bit difference into a different run, and every shipped figure and study ledger was made with the
Python. Mutations these tests catch (tried): a hand-written 3-term dot product in place of np.dot (rounds
differently from BLAS's fused multiply-adds: test_wrench_estimator..., test_admittance...); the bias not
subtracted, or learnt over one sample too many; the deadband's shrink left out; the rest snap (|u| < 1e-5)
dropped; the yield applied on every axis, not only the opposing ones; the lip hold's sign flipped; the slew
clip's bounds swapped; q_ref's band clip before the step instead of after; the speed guard's common case
taken when a part is over its limit (test_joint_command...).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from control import compiled_stages
from control.admittance import Admittance, AdmittanceParams, Payload, WrenchEstimator
from control.reflex import OverloadReflex
from scenarios.command import HoldGains, SharedControl
from scenarios.runner import EpisodeHooks, build, run_episode
from scenarios.schema import default_scenario_path, load

# The twins are exact only where SciPy's OpenBLAS (numba's np.dot) rounds as numpy's; elsewhere they are off by
# default (test_the_twins_are_off_where_blas_disagrees) and these comparisons would test nothing that runs.
exact_here = pytest.mark.skipif(not compiled_stages.agrees_with_numpy(),
                                reason="this machine's SciPy and numpy BLAS round differently: the twins are off")


def _pose(rng: np.random.Generator) -> np.ndarray:
    """A 4x4 pose as Pinocchio hands it over: rotation and position are strided views, not copies."""
    h = np.eye(4)
    h[:3, :3] = pin.exp3(rng.normal(size=3))
    h[:3, 3] = rng.normal(size=3) * 0.3
    return h


@exact_here
def test_wrench_estimator_is_its_reference_bit_for_bit(rng):
    fast = WrenchEstimator(AdmittanceParams(bias_samples=40), compiled=True)
    slow = WrenchEstimator(AdmittanceParams(bias_samples=40), compiled=False)
    for k in range(1500):
        h = _pose(rng)
        raw = rng.normal(size=6) * np.array([8, 8, 8, 1, 1, 1])
        if k % 53 == 0:
            raw[k % 6] = np.nan
        if k % 71 == 0:
            raw[1] = np.inf
        if k % 61 == 0:
            raw[0] = 900.0            # a spike
        if k == 700:
            fast.rebias(), slow.rebias()
        payload = Payload(0.3 + rng.random(), rng.normal(size=3) * 0.03)
        accel, lip = rng.normal(size=3), rng.normal(size=3)
        a = fast.estimate(raw, h[:3, :3], h[:3, 3], lip, payload, accel)
        b = slow.estimate(raw, h[:3, :3], h[:3, 3], lip, payload, accel)
        assert np.array_equal(a, b), k
    assert fast.rejected == slow.rejected > 0
    assert np.array_equal(fast.bias, slow.bias) and np.array_equal(fast._last_good, slow._last_good)


@exact_here
@pytest.mark.parametrize("stiffness", [(0.0,) * 6, (200.0, 200.0, 200.0, 5.0, 5.0, 5.0)])
def test_admittance_is_its_reference_bit_for_bit(rng, stiffness):
    params = AdmittanceParams(stiffness=stiffness)
    fast, slow = Admittance(params, 0.001, compiled=True), Admittance(params, 0.001, compiled=False)
    pushed = rested = 0
    for k in range(8000):
        phase = k % 2000
        # a push near the deadband, a bump, then 1.2 s of rest: long enough for the exact-zero snap after them
        scale = 3.0 if phase < 400 else 60.0 if phase < 800 else 0.0
        w = rng.normal(size=6) * scale
        a, b = fast.step(w), slow.step(w)
        assert np.array_equal(a, b), k
        assert fast.disturbance == slow.disturbance
        pushed += bool(np.any(a))
        rested += not np.any(a)
    assert np.array_equal(fast.offset, slow.offset) and np.array_equal(fast.filtered, slow.filtered)
    assert pushed > 1000 and (rested > 100 or any(stiffness))     # the push and the rest snap both ran


@exact_here
def test_reflex_load_is_its_reference(rng):
    tau_max = np.array([87, 87, 87, 87, 12, 12, 12.0])
    fast, slow = OverloadReflex(tau_max, 0.001, compiled=True), OverloadReflex(tau_max, 0.001, compiled=False)
    for _ in range(500):
        jac, wrench = rng.normal(size=(6, 7)), rng.normal(size=6) * 20
        assert fast.load(jac, wrench) == slow.load(jac, wrench)
    wrench[2] = np.nan
    assert np.isnan(fast.load(jac, wrench)) and np.isnan(slow.load(jac, wrench))


@exact_here
@pytest.mark.parametrize("hold_lip", [False, True])
def test_shared_control_is_its_reference_bit_for_bit(rng, hold_lip):
    gains = HoldGains(lin=2.0, rot=2.0, speed_max=0.1, slew_lin=2.0, slew_rot=4.0)
    home = _pose(rng)
    fast = SharedControl(gains, home[:3, 3].copy(), home[:3, :3].copy(), 0.001, compiled=True)
    slow = SharedControl(gains, home[:3, 3].copy(), home[:3, :3].copy(), 0.001, compiled=False)
    for k in range(2000):
        h = home.copy()
        h[:3, 3] += rng.normal(size=3) * (0.06 if k % 2 else 0.01)      # inside and beyond the lip's free zone
        h[:3, :3] = pin.exp3(rng.normal(size=3) * 0.3) @ h[:3, :3]
        kin = _kin(h)
        plan = rng.normal(size=6) * 0.2
        uh = rng.normal(size=6) * 0.1 if k % 3 else np.zeros(6)
        tilt = float(rng.uniform(0.0, 1.5))
        a = fast.step(plan, uh, kin, tilt, None, hold_lip).copy()
        b = slow.step(plan, uh, kin, tilt, None, hold_lip).copy()
        assert np.array_equal(a, b), k


def _kin(h: np.ndarray):
    from control.robot_model import Kinematics

    return Kinematics(lip_pos=h[:3, 3], cup_rot=h[:3, :3], sensor_pos=h[:3, 3] + 0.01, jacobian=np.zeros((6, 7)))


@exact_here
def test_joint_command_is_its_reference_bit_for_bit(rng):
    """Two stacks, one with the compiled command and one without, driven alike: the same joint commands,
    feed-forward, q_ref and speed-guard counters, through twists that the guard must scale (a part over its
    limit) and ones it leaves alone."""
    scenario = load(default_scenario_path()).replace("robot", policy="admittance_only")
    _, fast, _ = build(scenario)
    _, slow, _ = build(scenario)
    fast.command.compiled, slow.command.compiled = True, False
    q = fast.command.q_ref.copy()
    dq = np.zeros(7)
    for k in range(1500):
        kin = fast.model.kinematics(q)
        big = 1.0 if (k // 100) % 2 else 0.05
        ur, uh = rng.normal(size=6) * big * 0.3, rng.normal(size=6) * big * 0.3
        a = fast.command.step(q, dq, kin, ur, uh, bool(k % 2))
        kin_slow = slow.model.kinematics(q)
        b = slow.command.step(q, dq, kin_slow, ur, uh, bool(k % 2))
        assert np.array_equal(a.dq_cmd, b.dq_cmd) and np.array_equal(a.tau_ff, b.tau_ff), k
        assert a.fallback == b.fallback and np.array_equal(fast.command.q_ref, slow.command.q_ref)
        dq = a.dq_cmd + rng.normal(size=7) * 0.4 * big                    # the servos' give (a pull)
        q = q + dq * 0.001
    assert dataclasses.asdict(fast.speed_guard.stats) == dataclasses.asdict(slow.speed_guard.stats)
    assert fast.speed_guard.stats.scaled_ticks > 0                           # the rare path ran too
    assert len(fast.tracking.qp_gap) == len(slow.tracking.qp_gap) > 0
    assert all(np.array_equal(x, y) for x, y in zip(fast.tracking.qp_gap, slow.tracking.qp_gap))
    fast.close(), slow.close()


def _all_python(world, robot, person) -> None:
    for stage in (robot.wrench_estimator, robot.admittance, robot.reflex, robot.sense, robot.shared, robot.command):
        stage.compiled = False


@exact_here
def test_a_closed_loop_run_is_the_same_with_every_twin_off():
    """The default scenario with a low target (pushes from ~5 s on), its first 7 s, compiled against
    all-Python: the same trace, every column, every tick."""
    scenario = (load(default_scenario_path()).replace("", duration_s=7.0).replace("session", pours=1)
                .replace("person", target_g=60.0))
    fast = run_episode(scenario)
    slow = run_episode(scenario, hooks=EpisodeHooks(on_build=_all_python))
    a, b = fast.trace.data[:fast.trace.n], slow.trace.data[:slow.trace.n]
    assert np.any(a[:, 22:28] != 0.0)                     # the person pushed (u_h), so every stage ran
    assert a.shape == b.shape and np.array_equal(a, b)


def test_the_twins_are_off_where_blas_disagrees(monkeypatch):
    """A machine whose two BLAS builds round differently keeps every stage's readable Python by default."""
    monkeypatch.setattr(compiled_stages, "_AGREES", False)
    assert not Admittance(AdmittanceParams(), 0.001).compiled and not WrenchEstimator(AdmittanceParams()).compiled
    assert not OverloadReflex(np.ones(7), 0.001).compiled
    _, robot, _ = build(load(default_scenario_path()).replace("robot", policy="admittance_only"))
    assert not (robot.sense.compiled or robot.shared.compiled or robot.command.compiled)
    robot.close()
