"""The tick's compiled stages (control/compiled_stages.py) against their readable definitions, bit for bit.

Each twin must give the same numbers as the Python it replaces, not close ones: a closed loop amplifies a
last-bit difference into a different run, and every shipped figure and study ledger was made with the
Python. Mutations these tests catch (tried, 21): a hand-written 3-term dot product in place of np.dot (rounds
differently from BLAS's fused multiply-adds); the bias not subtracted, learnt over one sample too many, or
divided by the sample target instead of the count; the torque spike check dropped; the deadband's shrink
left out; the rest snap dropped or made -0.0; the yield applied on every axis; the lip hold's sign flipped;
the slew clip's bounds swapped; q_ref's band clip before the step; q_ref's position limit or the
feed-forward's torque clamp dropped; the reading's finiteness flag always set; the speed guard's common case
taken when a part is over its limit, or the post-QP check always passing; no acceleration filter; the
payload's contents at the cup's centre; the reflex's load without abs or blind to a NaN joint; (session 20)
hold_rotation's rotation turned the other way, its diagonal as cos(tilt) and its products associated the
other way (both equal in exact arithmetic, a last bit apart here). Outputs are
compared with ``same_bits`` (the sign of a zero counts), rotations in the three layouts the tick can be
handed (review of 0.4.7: a column-ordered rotation copied to C order rounded differently).
"""

from __future__ import annotations

import collections
import dataclasses
import time

import numpy as np
import pinocchio as pin
import pytest

from control import compiled, compiled_stages
from control.admittance import Admittance, AdmittanceParams, Payload, WrenchEstimator
from control.reflex import OverloadReflex
from scenarios.command import HoldGains, SharedControl
from scenarios.runner import EpisodeHooks, build, run_episode
from scenarios.schema import default_scenario_path, load

# The twins are exact only where SciPy's OpenBLAS (numba's np.dot) rounds as numpy's; elsewhere they are off by
# default (test_the_twins_are_off_where_blas_disagrees) and these comparisons would test nothing that runs.
exact_here = pytest.mark.skipif(not compiled_stages.agrees_with_numpy(),
                                reason="this machine's SciPy and numpy BLAS round differently: the twins are off")


def same_bits(a, b) -> bool:
    """Equal bit for bit (the sign of a zero included); NaNs only need to be NaN in both (their payload bits
    are not the arithmetic's)."""
    a, b = np.atleast_1d(np.asarray(a, float)), np.atleast_1d(np.asarray(b, float))
    nan = np.isnan(a)
    return a.shape == b.shape and np.array_equal(nan, np.isnan(b)) and a[~nan].tobytes() == b[~nan].tobytes()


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
            raw[0] = 900.0            # a force spike
        if k % 67 == 0:
            raw[4] = 90.0             # a torque spike
        if k == 700:
            fast.rebias(), slow.rebias()
        payload = Payload(0.3 + rng.random(), rng.normal(size=3) * 0.03)
        accel, lip = rng.normal(size=3), rng.normal(size=3)
        # the rotation as the tick hands it over (a row-ordered view of a pose), column-ordered (Pinocchio's
        # SE3.rotation) and as a transposed view
        rot = (h[:3, :3], np.asfortranarray(h[:3, :3]), h.T[:3, :3].T)[k % 3]
        a = fast.estimate(raw, rot, h[:3, 3], lip, payload, accel)
        b = slow.estimate(raw, rot, h[:3, 3], lip, payload, accel)
        assert same_bits(a, b), k
        assert same_bits(fast.bias, slow.bias), k                     # during the calibration too
    assert fast.rejected == slow.rejected > 0
    assert np.array_equal(fast.bias, slow.bias) and np.array_equal(fast._last_good, slow._last_good)


def test_the_reflex_twin_is_its_reference_bit_for_bit(rng):
    """OverloadReflex.update through compiled_stages.reflex_update against update_reference, on loads that
    cross every threshold: shoves, calm spells long and short, steady pushes that release the brakes and then
    brake again above the steady share, NaN loads; the state arrays and the answer every tick. Catches
    (tried): the twin's steady timer not restarted on a trigger; its release on calm > for >= (a dt whose
    sums land on release_s); a NaN load taken as the peak."""
    tau_max, dt = np.array([87, 87, 87, 87, 12, 12, 12.0]), 2.0 ** -10   # (dt: the timers reach 0.5 s exactly)
    fast, slow = OverloadReflex(tau_max, dt, compiled=True), OverloadReflex(tau_max, dt, compiled=False)
    jac, wrench = np.zeros((6, 7)), np.zeros(6)
    level, seen, next_spell = 0.0, collections.Counter(), 0
    for k in range(40000):
        if k == next_spell:             # a new spell: calm, between the shares, shove, exactly on a share
            level = rng.choice([0.05, 0.05, 0.05, 0.1, 0.2, 0.35, 0.5, 0.6, 0.75, 0.9, 2.0])
            next_spell += int(rng.integers(50, 900))
        share = np.nan if k % 1013 == 0 else level + (0.0 if k % 5 else rng.normal(0.0, 0.02))
        a, b = fast.update(jac, wrench, share), slow.update(jac, wrench, share)
        assert a is b and same_bits(fast.state, slow.state) and same_bits(fast.counts, slow.counts), k
        seen["braked" if a else "free"] += 1
    assert seen["braked"] > 1000 and seen["free"] > 1000, seen
    assert fast.triggers > 10 and fast.steady_releases > 3 and fast.peak_share >= 2.0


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
        if k == 7990:
            w[2] = np.nan                              # a non-finite wrench (the estimator never gives one)
        a, b = fast.step(w), slow.step(w)
        assert same_bits(a, b), k
        assert fast.disturbance == slow.disturbance
        pushed += bool(np.any(a))
        rested += not np.any(a)
    assert same_bits(fast.offset, slow.offset) and same_bits(fast.filtered, slow.filtered)
    assert pushed > 1000 and (rested > 100 or any(stiffness))     # the push and the rest snap both ran


@exact_here
def test_reflex_load_is_its_reference(rng):
    tau_max = np.array([87, 87, 87, 87, 12, 12, 12.0])
    fast, slow = OverloadReflex(tau_max, 0.001, compiled=True), OverloadReflex(tau_max, 0.001, compiled=False)
    for k in range(500):
        wide, wrench = rng.normal(size=(6, 9)), rng.normal(size=6) * 20
        jac = (wide[:, :7].copy(), wide[:, :7], np.asfortranarray(wide[:, :7]))[k % 3]   # sliced: not contiguous
        assert same_bits(fast.load(jac, wrench), slow.load(jac, wrench)), k
    jac = jac.copy()
    jac[:, 5] = np.nan                                   # NaN on one joint only
    assert np.isnan(fast.load(jac, wrench)) and np.isnan(slow.load(jac, wrench))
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
        tilt = float(rng.uniform(-0.5, 2.5)) if k % 50 else (0.0, -0.0)[k % 100 // 50]   # signs of tilt, exact zeros
        a = fast.step(plan, uh, kin, tilt, None, hold_lip).copy()
        b = slow.step(plan, uh, kin, tilt, None, hold_lip).copy()
        assert same_bits(a, b), k


def _kin(h: np.ndarray):
    from control.robot_model import Kinematics

    return Kinematics(lip_pos=h[:3, 3], cup_rot=h[:3, :3], sensor_pos=h[:3, 3] + 0.01, jacobian=np.zeros((6, 7)))


def _stage_spy(monkeypatch) -> list[tuple[int, tuple]]:
    """compiled.command_tick, spied on: (stage, argument types) of each call, the binding's loading call
    (a q of NaNs only) marked with stage -1."""
    calls: list[tuple[int, tuple]] = []
    real = compiled.command_tick

    def spy(*args):
        out = real(*args)
        loading = bool(np.all(np.isnan(args[2])))
        calls.append((-1 if loading else int(out[0]), tuple(real.typeof_pyval(a) for a in args)))
        return out

    monkeypatch.setattr(compiled, "command_tick", spy)
    return calls


def _drive_alike(fast, slow, steps: int, rng, phases) -> None:
    """Step two stacks' joint commands alike (``phases(k, q, a)`` may override the twists and the give) and
    compare every output bit for bit."""
    q = fast.command.q_ref.copy()
    dq = np.zeros(7)
    for k in range(steps):
        kin, kin_slow = fast.model.kinematics(q, mass=True), slow.model.kinematics(q, mass=True)
        big = 1.0 if (k // 100) % 2 else 0.05
        ur, uh = rng.normal(size=6) * big * 0.3, rng.normal(size=6) * big * 0.3
        q_in, give_of = q, None
        over = phases(k, kin, kin_slow)
        if over is not None:
            ur, uh, q_in, give_of = over.get("ur", ur), over.get("uh", uh), over.get("q", q), over.get("give")
        a = fast.command.step(q_in, dq, kin, ur, uh, bool(k % 2))
        b = slow.command.step(q_in, dq, kin_slow, ur, uh, bool(k % 2))
        assert same_bits(a.dq_cmd, b.dq_cmd) and same_bits(a.tau_ff, b.tau_ff), k
        assert a.fallback == b.fallback and same_bits(fast.command.q_ref, slow.command.q_ref), k
        # the servos' give: a random pull, or the phase's
        dq = a.dq_cmd * give_of if give_of is not None else a.dq_cmd + rng.normal(size=7) * 0.4 * big
        q = q + dq * 0.001


def _same_counters(fast, slow) -> None:
    assert dataclasses.asdict(fast.speed_guard.stats) == dataclasses.asdict(slow.speed_guard.stats)
    qp_fast, qp_slow = dataclasses.asdict(fast.qp.stats), dataclasses.asdict(slow.qp.stats)
    assert len(qp_fast.pop("solve_us")) == len(qp_slow.pop("solve_us")) and qp_fast == qp_slow
    assert len(fast.tracking.qp_gap) == len(slow.tracking.qp_gap) > 0
    assert all(np.array_equal(x, y) for x, y in zip(fast.tracking.qp_gap, slow.tracking.qp_gap))


@exact_here
def test_joint_command_is_its_reference_bit_for_bit(rng, monkeypatch):
    """Two stacks, one with the compiled command and one without, driven alike: the same joint commands,
    feed-forward, q_ref, speed-guard and QP counters and tracking log, through twists the guard must scale
    (a part over its limit) and ones it leaves alone, a pull along a motion the robot is asked to stop (the
    guard slows the QP's answer), a give against a fast twist (within the limit with the give, the QP's
    answer at the speed polytope), a sustained yaw into the pour-plane band, torque limits small enough to clamp the feed-forward,
    a NaN Jacobian (the QP's brake), a NaN in each joint of q in turn, and a stretch with the QP's problems
    read back (the step-by-step path). Every stage of the fused call (compiled.command_tick) is reached by
    the tick's own calls. Mutations caught (tried): command_tick going on to command_post where the guard
    must slow the QP's answer (GUARD_LIMIT); command_tick's check of q skipping the last joint; the band left out of the fused call (has_band False); the QP's
    post-check speeds 5 % over; the torque limits 10x; the fused path taken while the QP's problems are
    read back."""
    scenario = load(default_scenario_path()).replace("robot", policy="admittance_only")
    _, fast, _ = build(scenario)
    _, slow, _ = build(scenario)
    fast.command.compiled, slow.command.compiled = True, False
    for robot in (fast, slow):
        robot.model.tau_max *= 0.02                  # in place: the command's struct binds this array
    calls = _stage_spy(monkeypatch)
    direction = np.array([0.6, -0.5, 0.62, 0.0, 0.0, 0.0]) / np.linalg.norm([0.6, -0.5, 0.62])
    zero = np.zeros(6)

    def phases(k, kin, kin_slow):
        if k % 97 == 50:                                                  # the QP cannot take it: brake
            kin.jacobian[2, 3] = kin_slow.jacobian[2, 3] = np.nan
        elif k % 97 == 70:                                                # a NaN joint reading
            q_nan = fast.command.q_ref.copy()
            q_nan[(k // 97) % 7] = np.nan
            return {"q": q_nan}
        if 1100 <= k < 1400:          # 0.2 m/s asked for 250 ticks, then a stop, with a pull along the motion
            return {"ur": direction * 0.2 if k < 1350 else zero, "uh": zero, "give": 1.6 if k >= 1349 else 1.0}
        if 1500 <= k < 1700:          # 0.3 m/s asked, the give against it: within the limit, the QP's answer not
            return {"ur": direction * 0.3, "uh": zero, "give": 0.5}
        if 1700 <= k < 1900:          # a sustained yaw: the cup leans out of the pour plane into the band
            return {"ur": np.array([0, 0, 0, 0, 0, 0.6]), "uh": zero, "give": 1.0}
        if 1950 < k <= 1990:                    # every tick of the stretch solved step by step, its problem kept
            assert fast.qp.last_problem is not None, k
        fast.qp.keep_problem = slow.qp.keep_problem = 1950 <= k < 1990
        if 1950 <= k < 1990:
            fast.qp.last_problem = None
            return {"ur": direction * 0.05, "uh": zero, "give": 1.0}
        return None

    _drive_alike(fast, slow, 2100, rng, phases)
    _same_counters(fast, slow)
    assert fast.speed_guard.stats.scaled_ticks > 0 and fast.qp.stats.fallbacks > 0   # the rare paths ran too
    stages = {stage for stage, _ in calls if stage >= 0}
    assert stages == {compiled.GUARD_TARGET, compiled.QP_FAILED, compiled.GUARD_LIMIT, compiled.SENT,
                      compiled.BLIND}
    assert fast.command._fused is not None
    fast.close(), slow.close()


def test_the_fused_calls_outcomes_are_counted_as_the_qps_own():
    """WholeBodyQP.conclude_fused / accept_fused (the QP run inside the joint command's fused call) count as
    its own fused tick does: a solve each, the speed clamps, a failure for a solver that failed but not for
    inputs that were not finite, a fallback for both, and the command kept as the last one on OK. (The
    inscribed speed polytope makes a clamp rare in a run, and the default run's QP never fails: counted
    here.) Mutations caught (tried): accept_fused without its clamp count; conclude_fused counting every
    code as a failure / none."""
    _, robot, _ = build(load(default_scenario_path()).replace("robot", policy="admittance_only"))
    qp, t0, dq = robot.qp, time.perf_counter(), np.full(7, 0.01)
    qp.accept_fused(dq, 2, t0)
    assert (qp.stats.solves, qp.stats.speed_clamps, qp.stats.failures) == (1, 2, 0) and qp.dq_prev is dq
    res = qp.conclude_fused(compiled.OK, 1, dq * 2, t0, 0.001)
    assert not res.fallback and (qp.stats.solves, qp.stats.speed_clamps) == (2, 3)
    res = qp.conclude_fused(compiled.NOT_SOLVED, 0, np.full(7, np.nan), t0, 0.001)
    assert res.fallback and np.all(np.isfinite(res.dq)) and (qp.stats.failures, qp.stats.fallbacks) == (1, 1)
    qp.conclude_fused(compiled.NOT_FINITE, 0, np.full(7, np.nan), t0, 0.001)
    assert (qp.stats.failures, qp.stats.fallbacks, qp.stats.solves) == (1, 2, 4)
    robot.close()


def _all_python(world, robot, person) -> None:
    for stage in (robot.model, robot.wrench_estimator, robot.admittance, robot.reflex, robot.sense, robot.shared,
                  robot.command):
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
    assert a.shape == b.shape and a.tobytes() == b.tobytes()


def test_the_twins_are_off_where_blas_disagrees(monkeypatch):
    """A machine whose two BLAS builds round differently keeps every stage's readable Python by default."""
    monkeypatch.setattr(compiled_stages, "_AGREES", False)
    assert not Admittance(AdmittanceParams(), 0.001).compiled and not WrenchEstimator(AdmittanceParams()).compiled
    assert not OverloadReflex(np.ones(7), 0.001).compiled
    _, robot, _ = build(load(default_scenario_path()).replace("robot", policy="admittance_only"))
    assert not (robot.sense.compiled or robot.shared.compiled or robot.command.compiled)
    robot.close()


@exact_here
def test_the_grip_shift_is_the_readable_one_for_any_rotation_layout(rng):
    from control.admittance import shift_twist, shift_wrench

    for k in range(600):
        h = _pose(rng)
        rot = (h[:3, :3], np.asfortranarray(h[:3, :3]), h.T[:3, :3].T)[k % 3]
        wrench, com, lip = rng.normal(size=6) * 10, rng.normal(size=3) * 0.05, h[:3, 3] + rng.normal(size=3) * 0.1
        grip_ref = h[:3, 3] + rot @ com
        grip, at_grip = np.empty(3), np.empty(6)
        compiled_stages.shift_to_grip(wrench, h[:3, 3], compiled_stages.blas_layout(rot), com, lip, at_grip, grip)
        assert same_bits(grip, grip_ref) and same_bits(at_grip, shift_wrench(wrench, lip, grip_ref)), k
        twist, out = rng.normal(size=6), np.empty(6)
        compiled_stages.twist_at(twist, grip, lip, out)
        assert same_bits(out, shift_twist(twist, grip_ref, lip)), k


@exact_here
def test_the_commands_ends_are_the_readable_ones_on_any_numbers(rng):
    """command_post (q_ref within its band and the position limit, the clamped feed-forward) and command_pre
    against the lines of JointCommand.step_reference, with commands far over the limits, q outside them,
    a NaN joint reading, a NaN velocity and a NaN row of M(q). Mutation caught (tried): command_post without
    its NaN-torque guard (a NaN M(q) row sent a NaN torque)."""
    lo, hi, tau_max, band, dt = -np.ones(7), np.ones(7), np.array([87, 87, 87, 87, 12, 12, 12.0]), 0.02, 0.001
    clamped = limited = 0
    for k in range(800):
        q, q_ref, dq_cmd, dq_last = (rng.normal(size=7) * 1.5 for _ in range(4))
        mass = rng.normal(size=(7, 7))
        mass = mass @ mass.T
        if k % 50 == 0:
            q[k % 7] = np.nan
        if k % 60 == 30:                      # a NaN M(q) row: no feed-forward on that joint, never a NaN torque
            mass[k % 7] = np.nan
        ref_q = np.clip(np.clip(q_ref + dq_cmd * dt, q - band, q + band), lo, hi)
        ref_tau = np.clip(mass @ ((dq_cmd - dq_last) / dt), -tau_max, tau_max)
        ref_tau = np.where(np.isnan(ref_tau), 0.0, ref_tau)       # RobotModel.feedforward_torque's
        out_q, out_tau = q_ref.copy(), np.empty(7)
        compiled.command_post(q, dq_cmd, dq_last, dt, band, lo, hi, mass, tau_max, out_q, out_tau)
        assert same_bits(out_q, ref_q) and same_bits(out_tau, ref_tau) and np.all(np.isfinite(out_tau)), k
        clamped += bool(np.any(np.abs(ref_tau) == tau_max))
        limited += bool(np.any((ref_q == lo) | (ref_q == hi)))
        jac, dq = rng.normal(size=(6, 7)), rng.normal(size=7)
        if k % 40 == 0:
            dq[3] = np.nan
        reading, give, asked = np.empty(6), np.empty(6), np.empty(6)
        ur, uh, last = rng.normal(size=6) * 0.2, rng.normal(size=6) * 0.2, rng.normal(size=6) * 0.01
        flags = compiled.command_pre(jac, dq, dq_last, last, k % 2 == 1, ur, uh, 0.25, 1.0, reading, give,
                                            asked)
        ref_reading = jac @ (dq - dq_last)
        ref_give = ref_reading if k % 2 == 0 else 2.0 * ref_reading - last
        assert same_bits(reading, ref_reading) and same_bits(give, ref_give) and same_bits(asked, ur + uh), k
        assert bool(flags & 1) == bool(np.isfinite(ref_reading.sum())), k
    assert clamped > 100 and limited > 100            # the torque clamp and the position limit both acted


@pytest.mark.parametrize("product", ["matrix-vector", "matrix-matrix"])
def test_the_blas_check_fails_when_the_products_differ(monkeypatch, product):
    """agrees_with_numpy compares, it does not assume: a probe whose matrix-vector products (the stages') or
    matrix-matrix ones (hold_rotation's) round differently makes it False."""
    real = compiled_stages._blas_probe

    def off_by_one_bit(*args):
        real(*args)
        out = args[-2].reshape(-1) if product == "matrix-vector" else args[-1].reshape(-1)
        out[4] = np.nextafter(out[4], np.inf)

    monkeypatch.setattr(compiled_stages, "_blas_probe", off_by_one_bit)
    monkeypatch.setattr(compiled_stages, "_AGREES", None)
    assert compiled_stages.agrees_with_numpy() is False


@pytest.mark.parametrize("compiled", [True, False])
def test_a_nan_joint_reading_sends_no_nan(compiled):
    """A non-finite q: the brake fallback, q_ref held, no feed-forward, in both paths. Mutation caught
    (tried): JointCommand.step without its finiteness check (q_ref and the torque become NaN)."""
    if compiled and not compiled_stages.agrees_with_numpy():
        pytest.skip("the twins are off on this machine")
    _, robot, _ = build(load(default_scenario_path()).replace("robot", policy="admittance_only"))
    cmd = robot.command
    cmd.compiled = compiled
    q = cmd.q_ref.copy()
    cmd.step(q, np.zeros(7), robot.model.kinematics(q), np.zeros(6), np.zeros(6), False)
    held = cmd.q_ref.copy()
    bad = q.copy()
    bad[2] = np.nan
    out = cmd.step(bad, np.zeros(7), robot.model.kinematics(bad), np.zeros(6), np.zeros(6), False)
    assert out.fallback and np.all(np.isfinite(out.dq_cmd)) and np.array_equal(out.tau_ff, np.zeros(7))
    assert np.array_equal(cmd.q_ref, held)
    robot.close()


@exact_here
@pytest.mark.parametrize("about_lip", [False, True])
def test_the_push_read_in_one_call_is_the_readable_one(rng, about_lip):
    """Admittance.step_at_grip (compiled_stages.push_at_grip: the grip shift, the admittance and the shift
    back to the lip in one call) against the readable chain learn.read_push runs without the twins. Catches
    (tried): the twist shifted back from the lip instead of the grip; the grip's wrench for the grip's twist."""
    from control.admittance import shift_twist, shift_wrench

    fast, slow = Admittance(AdmittanceParams(), 0.001, compiled=True), Admittance(AdmittanceParams(), 0.001,
                                                                                   compiled=False)
    pushed = 0
    for k in range(3000):
        h = _pose(rng)
        rot = (h[:3, :3], np.asfortranarray(h[:3, :3]), h.T[:3, :3].T)[k % 3]
        scale = 6.0 if k % 1000 < 600 else 0.0                      # pushes, then rest (the exact-zero snap)
        wrench, com = rng.normal(size=6) * scale, rng.normal(size=3) * 0.05
        lip = h[:3, 3] + rng.normal(size=3) * 0.1
        uh, uh_grip = fast.step_at_grip(wrench, h[:3, 3], compiled_stages.blas_layout(rot), com, lip, about_lip)
        grip = h[:3, 3] + rot @ com
        ref_grip = slow.step(shift_wrench(wrench, lip, grip))
        ref = ref_grip if about_lip else shift_twist(ref_grip, grip, lip)
        assert same_bits(uh_grip, ref_grip) and same_bits(uh, ref), k
        assert fast.disturbance == slow.disturbance, k
        pushed += bool(np.any(uh))
    assert 1000 < pushed < 3000


@pytest.mark.parametrize("bad", ["q", "dq"])
def test_a_nan_joint_reading_in_the_loop_brakes_once_and_the_robot_still_reads_pushes(bad):
    """The whole stack, closed loop, the default run with a low target (the person pushes from ~5 s on): one
    NaN joint position or speed at 2 s. That tick brakes (counted as a QP fallback and a blind tick) with a
    finite command, nothing raises, and the rest of the run reads the person's pushes as the run without the
    fault does. Catches (tried): the stack's blind-tick check removed (the NaN pose or twist poisons the F/T
    estimate and the admittance, and every later tick falls back; before the scale observer held its last
    tilt, a NaN q raised in its law)."""
    scenario = (load(default_scenario_path()).replace("", duration_s=7.0).replace("session", pours=1)
                .replace("person", target_g=60.0))
    pushed = {}
    for fault in (False, True):
        world, robot, _ = build(scenario)
        q_ref, dq_ref, tau_ff, brake = world.q, np.zeros(7), np.zeros(7), False
        pushed[fault] = 0
        for i in range(7000):
            rd = world.step(q_ref, dq_ref, tau_ff, brake)
            q, dq = rd.q.copy(), rd.dq.copy()
            if fault and i == 2000:
                (q if bad == "q" else dq)[3] = np.nan
            info = robot.tick((i + 1) * world.dt, q, dq, rd.ft, rd.scale_g)
            robot.after_tick()
            assert np.all(np.isfinite(info.dq_cmd)) and np.all(np.isfinite(info.tau_ff)), i
            assert info.fallback == (fault and i == 2000), i
            pushed[fault] += bool(np.any(info.uh))
            q_ref, dq_ref, tau_ff, brake = robot.q_ref, info.dq_cmd, info.tau_ff, info.brake
        assert robot.counters.blind_ticks == int(fault) and robot.qp.stats.fallbacks == int(fault)
        robot.close()
    assert pushed[False] > 200 and pushed[True] > 0.8 * pushed[False]


@exact_here
def test_the_fused_command_is_ready_after_the_first_tick(monkeypatch):
    """The joint command's compiled call is bound and loaded once the run's first tick is done, for the
    layouts the second tick calls it with: a paced run's deadlines start after the first tick
    (scenarios.pacing), and the struct's constructor (~0.2 s, not cached by numba) and the load of
    command_tick from numba's cache (~35-80 ms) made the second tick's command 212 / 34 ms late
    (`pour bench realtime`, session 23). Mutations caught (tried): the bind at the end of the step-by-step
    path removed; the bind without its loading call."""
    calls = _stage_spy(monkeypatch)
    world, robot, _ = build(load(default_scenario_path()))
    assert robot.command._fused is None
    readings = world.step(world.q, np.zeros(7), np.zeros(7), False)
    robot.tick(world.dt, readings.q, readings.dq, readings.ft, readings.scale_g)
    assert robot.qp.fused() is not None and robot.command._fused is not None
    assert [stage for stage, _ in calls] == [-1]                      # tick 1: the loading call only
    readings = world.step(robot.q_ref, np.zeros(7), np.zeros(7), False)
    robot.tick(2 * world.dt, readings.q, readings.dq, readings.ft, readings.scale_g)
    assert len(calls) == 2 and calls[1][0] == compiled.SENT and calls[1][1] == calls[0][1]
    robot.close()
