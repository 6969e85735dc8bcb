"""scenarios.compiled_sense: the sense stage as one compiled call is the readable stage bit for bit (the cup's
tilt, the scale's observer, the flow gain or the volume scale after it, the hand's motion, the wrench and its
joint load)."""

from __future__ import annotations

import collections
import copy
import dataclasses
import inspect

import numpy as np
import pytest
from numba.core.registry import CPUDispatcher

from control.reflex import ReflexParams
from planner import api
from scenarios import compiled_sense
from scenarios.runner import build
from scenarios.schema import default_scenario_path, load
from tests.test_compiled_stages import exact_here, same_bits

ADAPT = {"volume": {}, "flow": {"adapt_volume": False}, "none": {"adapt_volume": False, "adapt_flow": False}}


def _queued(obs: api.PourObserver) -> np.ndarray:
    """The observer's ring in its order, oldest first (the two stages' rings may differ in size)."""
    head, n, cap = int(obs.counts[api.HEAD]), int(obs.counts[api.QUEUED]), obs.queue.shape[0]
    return obs.queue[(head + np.arange(n)) % cap]


def _full_ring_turned(obs: api.PourObserver, head: int) -> None:
    """The observer's ring as it is, in an array just as long, its oldest entry at ``head``: full, so the
    next reading goes to the readable update, which grows it from there."""
    fifo = _queued(obs)
    ring = np.empty(len(fifo))
    ring[(head + np.arange(len(fifo))) % len(fifo)] = fifo
    obs.queue = ring
    obs.counts[api.HEAD] = head


def _scale_and_tilt(k: int, scale: float, rng) -> tuple[float, float]:
    """A pour as the scale sees it: upright, a stream while tilting, a jam (no stream at a pour tilt), a fast
    stream, then (after the refill at 3000) a small cup poured out."""
    if k < 300:
        tilt, rate = 0.2, 0.0
    elif k < 1500:
        tilt, rate = 0.2 + 1.55 * (k - 300) / 1200, 0.04
    elif k < 2600:
        tilt, rate = 1.75, 0.0
    elif k < 3000:
        tilt, rate = 1.75, 0.2
    else:
        tilt, rate = 2.1, 0.05
    return scale + rate + rng.normal(0.0, 0.01), tilt


def _spy_codes(monkeypatch) -> collections.Counter:
    codes: collections.Counter = collections.Counter()
    tick = compiled_sense.sense_tick

    def spy(*args):
        out = tick(*args)
        codes[out[0]] += 1
        return out

    monkeypatch.setattr(compiled_sense, "sense_tick", spy)
    return codes


def _nan_tilt(kinematics, now=lambda: True):
    """``sensed_kinematics`` handing over a cup rotation whose tilt is NaN whenever ``now()``."""
    def kin(q, dq, dq_bound):
        out = kinematics(q, dq, dq_bound)
        if out is not None and now():
            out.cup_rot = out.cup_rot.copy()
            out.cup_rot[1, 2] = np.nan
        return out
    return kin


# F/T torques (N m) added for the overload reflex in the side-by-side run, by hundreds of ticks: shoves
# that brake, a calm that releases, a steady lean that releases and then a harder one that brakes again
_REFLEX_PUSHES = {6: 9.0, 7: 4.0, 8: 4.0, 9: 4.0, 10: 4.0, 11: 4.0, 12: 4.0, 13: 8.0, 14: 8.0, 20: 12.0,
                  33: 9.0, 34: 9.0}


def _reflex_and_push(robot, sensed):
    """The tick's two steps after sensing, as RobotStack.tick takes them: the reflex (the sense call's answer
    where it ran it), and unless it brakes, the learn stage's push read (the call's where it read it). Returns
    (braked, u_h, u_h at the grip)."""
    if robot._braked(sensed):
        robot.learn.brake()
        return True, None, None
    learnt = robot.learn.step(sensed)
    return False, learnt.uh, learnt.uh_grip


@exact_here
@pytest.mark.parametrize("adapt", list(ADAPT))
def test_the_sense_call_is_the_readable_stage_bit_for_bit(rng, monkeypatch, adapt):
    """SenseStage.step through compiled_sense.sense_tick against the readable Python (twins off), robots with
    each learner after the observer: a pour with a jam, NaN scale readings, NaN tilts, NaN and spiking F/T
    samples, the gains set from outside (together and the flow gain alone), the observer's arrays rebound from
    outside, a refill and a cup poured out. The fused robot's ring starts too
    small, and mid-pour (21 ticks) is left full with its oldest entry mid-array, so the readable update takes
    readings and grows it, and the call binds again. Every tick: twist, wrench, its joint load, tilt, the hand's
    acceleration, the observer's arrays and ring in order, the learnt gains. Catches (tried): the ring's delay
    one tick short (>= for >); the volume scale's sample skipped (its due time ignored); a dropout not counted;
    the last twist not kept (the acceleration from zero); the contents' height without the volume scale, or at
    the cup's bottom; in sense_tail (another file: the call's cache is stamped with it) the wrench estimated
    before the hand's acceleration; the joint load from the raw reading; the held tilt not used for a NaN one;
    the ring grown from index 0 whatever its head; the learner skipped after the readable update; gains set
    from outside ignored by the volume learner's in-between ticks (either gain); the binding kept when the
    observer's state or counts are new arrays."""
    codes = _spy_codes(monkeypatch)
    scenario = load(default_scenario_path()).replace("robot", **ADAPT[adapt])
    fast, slow = (build(scenario)[1] for _ in range(2))
    slow.sense.compiled = slow.wrench_estimator.compiled = slow.reflex.compiled = slow.admittance.compiled = False
    clock = [0]
    for r in (fast, slow):
        r.model.sensed_kinematics = _nan_tilt(r.model.sensed_kinematics, lambda: clock[0] in (1210, 1777, 2345, 3333))
    fast.observer.queue = np.zeros(4)                    # too small a ring: the readable update grows it
    q0 = fast.q_ref.copy()
    scale, stalled, expected, loads = 0.0, 0, 0, 0
    for k in range(4500):
        clock[0] = k
        scale, tilt = _scale_and_tilt(k, scale, rng)
        q, dq = q0 + rng.normal(size=7) * 0.01, rng.normal(size=7) * 0.3
        q[6] += tilt
        ft = rng.normal(size=6) * np.array([6, 6, 6, 0.5, 0.5, 0.5]) + np.array([0, 0, -4.0, 0, 0, 0])
        if k % 89 == 0:
            ft[k % 6] = np.nan
        if k % 97 == 0:
            ft[2] = 800.0
        ft[3:5] += _REFLEX_PUSHES.get(k // 100, 0.0)
        if k == 1905 or 2800 <= k < 2820:          # mid-jam, and over a volume sample in the fast stream
            _full_ring_turned(fast.observer, head=123 + k % 50)
        if k == 2222:
            for r in (fast, slow):
                r.observer.flow_gain, r.observer.volume_scale = 1.3, 0.95
        if k == 2301:
            for r in (fast, slow):
                r.observer.flow_gain = 1.2
        if k == 2500:                                    # the observer's arrays rebound from outside
            for r in (fast, slow):
                r.observer.state, r.observer.counts = r.observer.state.copy(), r.observer.counts.copy()
        if k == 3000:
            for r in (fast, slow):
                r.sense.new_pour(60.0)
            scale = 0.0
        reading = np.nan if k % 113 == 0 else scale
        a, b = (r.sense.step(k * 0.001, q, dq, ft, reading) for r in (fast, slow))
        assert same_bits(a.twist, b.twist) and same_bits(a.wrench, b.wrench) and same_bits(a.tilt, b.tilt), k
        pushes = [_reflex_and_push(r, x) for r, x in ((fast, a), (slow, b))]
        assert pushes[0][0] is pushes[1][0] and same_bits(fast.reflex.state, slow.reflex.state), k
        assert same_bits(fast.reflex.counts, slow.reflex.counts), k
        if not pushes[0][0]:
            assert same_bits(pushes[0][1], pushes[1][1]) and same_bits(pushes[0][2], pushes[1][2]), k
        for name in ("filtered", "twist", "offset"):
            assert same_bits(getattr(fast.admittance, name), getattr(slow.admittance, name)), (k, name)
        assert fast.admittance.disturbance is slow.admittance.disturbance, k
        if a.load is not None:                               # the reflex's own number, compiled and readable
            assert same_bits(a.load, slow.reflex.load(b.kin.jacobian, b.wrench)), k
            loads += 1
        assert same_bits(fast.sense._accel, slow.sense._accel), k
        fo, so = fast.observer, slow.observer
        assert same_bits(fo.state, so.state) and same_bits(_queued(fo), _queued(so)), k
        assert fo.dropouts == so.dropouts and fo.flow_gain == so.flow_gain and fo.volume_scale == so.volume_scale, k
        stalled += fo.stalled
        expected += fo.expected_g_s > 0.0
    assert 0 < stalled < 4500 and expected > 1000 and fast.observer.dropouts > 30
    assert fast.observer.cup_g == 0.0                    # poured out: the law's stream is no longer asked for
    assert fast.wrench_estimator.rejected == slow.wrench_estimator.rejected > 0
    assert same_bits(fast.wrench_estimator.bias, slow.wrench_estimator.bias)
    reached = {compiled_sense.REFERENCE}
    reached |= {compiled_sense.OBSERVED} if adapt != "none" else set()
    reached |= {compiled_sense.PUSHED, compiled_sense.BRAKED} if adapt != "flow" else set()
    assert set(codes) == reached and codes[compiled_sense.REFERENCE] == 27, codes  # 4 -> 16 .. 512, 1 + 20 mid-pour
    assert loads == codes[compiled_sense.PUSHED] + codes[compiled_sense.BRAKED]
    assert fast.reflex.triggers >= 1 and fast.reflex.steady_releases >= 1, fast.reflex.counts
    assert codes[compiled_sense.PUSHED] > 300 or adapt == "flow", codes
    if adapt == "volume":
        assert fast.volume.samples > 0 and fast.observer.volume_scale != 0.95
    if adapt == "flow":
        assert fast.flow_gain.samples > 0 and fast.observer.flow_gain != 1.3
    for r in (fast, slow):
        r.close()


@exact_here
def test_readings_that_overflow_the_averages_are_followed_bit_for_bit(rng):
    """Scale readings of +-1.79e308 in turn drive the observer's averages to infinities and then NaN (Python's
    max(NaN, 0.0) is NaN, and a NaN contents asks the readable law, which takes no NaN: the fused call leaves
    those readings to it); the fused stage follows the readable one bit for bit throughout. Catches (tried):
    the fused call's max(x, 0) taking a NaN to 0."""
    fast, slow = (build(load(default_scenario_path()).replace("robot", adapt_volume=False))[1] for _ in range(2))
    slow.sense.compiled = slow.wrench_estimator.compiled = False
    q = fast.q_ref.copy()
    q[6] += 1.75
    ft, scale = np.array([0.0, 0.0, -4.0, 0.0, 0.0, 0.0]), 0.0
    for k in range(700):
        scale += 0.04
        reading = (1.79e308 if k % 2 else -1.79e308) if 400 <= k < 430 else scale
        try:
            a = fast.sense.step(k * 0.001, q, np.zeros(7), ft, reading)
        except ValueError:                   # the readable law's head table on a NaN contents
            with pytest.raises(ValueError):
                slow.sense.step(k * 0.001, q, np.zeros(7), ft, reading)
            break
        b = slow.sense.step(k * 0.001, q, np.zeros(7), ft, reading)
        assert same_bits(a.wrench, b.wrench) and same_bits(fast.observer.state, slow.observer.state), k
        assert same_bits(_queued(fast.observer), _queued(slow.observer)), k
    assert not np.all(np.isfinite(fast.observer.state))
    for r in (fast, slow):
        r.close()


@pytest.mark.parametrize("compiled", [True, False])
def test_a_joint_reading_that_is_not_finite_is_sensed_as_nothing_and_changes_nothing(compiled):
    """A NaN or an infinity in any joint of q or dq, or a joint speed past the plausible bound (1e306, or just
    past ten times the fastest joint's rated speed): SenseStage.step returns None and leaves the observer, the
    hand's filter, the wrench estimator and the robot model's last pose as they were (the tick then brakes,
    RobotStack._blind; the trace and the end-of-pour check read the last pose, RobotModel.cup_rotation), fused
    and readable alike; the next finite reading is sensed as if the bad one never came, and a speed just
    inside the bound is sensed. Catches (tried): the check after the kinematics (the model then holds the bad
    pose); the check of dq removed; dq checked for finiteness only (a finite 1e306 then filled the hand's
    acceleration filter with ~1e309); in the compiled kinematics' check (compiled_kinematics.plausible_readings,
    ``compiled`` True: the robot model's compiled call too), its q check removed, its dq check removed, dq
    checked there for finiteness only."""
    robot = build(load(default_scenario_path()))[1]
    twin = build(load(default_scenario_path()))[1]
    for r in (robot, twin):
        r.sense.compiled = r.wrench_estimator.compiled = r.model.compiled = compiled
    q0 = robot.q_ref.copy()
    ft = np.array([0.5, -0.3, -4.0, 0.02, 0.01, 0.0])
    step = 0
    for k in range(60):
        q, dq = q0 + 0.001 * k, np.full(7, 0.01 * k)
        good = [r.sense.step(step * 0.001, q, dq, ft, 1.0 + 0.1 * k) for r in (robot, twin)]
        step += 1
        assert same_bits(good[0].twist, good[1].twist) and same_bits(good[0].wrench, good[1].wrench), k
        bad_q, bad_dq = q.copy(), dq.copy()
        if k % 2:
            bad_q[k % 7] = (np.nan, np.inf, -np.inf)[k % 3]
        else:
            bad_dq[k % 7] = (np.nan, np.inf, -np.inf, 1e306, -1.001 * robot.sense.dq_plausible)[k % 5]
        before = (robot.observer.state.copy(), robot.observer.counts.copy(), robot.sense._accel.copy(),
                  robot.wrench_estimator.bias.copy(), robot.wrench_estimator._counts.copy(), robot.model.cup_rotation)
        assert robot.sense.step(step * 0.001, bad_q, bad_dq, ft, 1.0 + 0.1 * k) is None, k
        after = (robot.observer.state, robot.observer.counts, robot.sense._accel, robot.wrench_estimator.bias,
                 robot.wrench_estimator._counts, robot.model.cup_rotation)
        assert all(same_bits(x, y) for x, y in zip(before, after)), k
    fast = np.full(7, -0.999 * robot.sense.dq_plausible)
    assert all(r.sense.step(step * 0.001, q, fast, ft, 7.0) is not None for r in (robot, twin))
    for r in (robot, twin):
        r.close()


@exact_here
def test_a_run_binds_once_and_leaves_no_reading_to_the_readable_update(monkeypatch):
    """The default run's stage binds on its first tick and keeps that binding: its ring was reserved for its
    dt (no reading goes to the readable update); a stage whose cup model has no compiled law never binds and
    senses through the readable path. Catches (tried): the ring not reserved at construction; the law's
    check (FloatPourModel.supports) skipped (the side-wall cup then ran the exact cup's table)."""
    codes = _spy_codes(monkeypatch)
    robot = build(load(default_scenario_path()))[1]
    q, ft = robot.q_ref.copy(), np.array([0.0, 0.0, -4.0, 0.0, 0.0, 0.0])
    q[6] += 1.5
    robot.sense.step(0.0, q, np.zeros(7), ft, 0.0)
    fused = robot.sense._fused
    for k in range(1, 1500):
        robot.sense.step(k * 0.001, q, np.zeros(7), ft, 0.02 * k)
        assert robot.sense._fused is fused
    assert set(codes) == {compiled_sense.PUSHED, compiled_sense.OBSERVED} and robot.observer.expected_g_s > 0.0
    robot.close()
    side_wall = build(load(default_scenario_path()).replace("cup", head_model="side_wall"))[1]
    for k in range(50):
        assert side_wall.sense.step(k * 0.001, q, np.zeros(7), ft, 0.02 * k) is not None
    assert side_wall.sense._fused is None and sum(codes.values()) == 1500
    side_wall.close()


def _compiled_callee_files(dispatcher) -> set[str]:
    """The files of every compiled function ``dispatcher``'s code refers to, followed through this file's own
    uncached helpers (what the call inlines)."""
    files, seen, todo = set(), set(), [dispatcher]
    while todo:
        d = todo.pop()
        if id(d) in seen:
            continue
        seen.add(id(d))
        files.add(inspect.getfile(d.py_func))
        names = d.py_func.__code__.co_names
        todo += [v for k, v in d.py_func.__globals__.items() if k in names and isinstance(v, CPUDispatcher)]
    return files


def test_the_sense_calls_cache_is_stamped_with_every_file_it_inlines():
    """The disk cache's freshness covers every file whose compiled functions sense_tick calls, directly or
    through its helpers, and the file its slot numbers come from. Catches (tried): compiled_flow left out of
    the stamp."""
    stamped = set(compiled_sense.sense_tick._cache._impl.locator._paths)
    own = inspect.getfile(compiled_sense)
    callees = _compiled_callee_files(compiled_sense.sense_tick) - {own}
    assert callees and callees <= stamped and inspect.getfile(api) in stamped


@exact_here
def test_what_the_call_cannot_take_goes_the_readable_way(monkeypatch):
    """Readings as ints or float32 and a fill or gain set from outside as another type: the same outputs as the
    readable stage and no new compiled specialisation mid-run; a zero volume scale and a NaN held tilt raise
    as the readable observer does (the call leaves them to it); switching the twins off drops the binding;
    a deep copy of a bound stage steps as the stage does. Catches (tried): the readings not made floats (a
    second specialisation); the gains' type check removed (float32 arithmetic differs); the call's zero-scale
    and held-tilt checks removed (no error); the compiled switch keeping the binding; the copy keeping it (a
    numba structref does not copy)."""
    dispatcher = compiled_sense.sense_tick
    codes = _spy_codes(monkeypatch)
    fast, slow = (build(load(default_scenario_path()).replace("robot", adapt_volume=False))[1] for _ in range(2))
    slow.sense.compiled = slow.wrench_estimator.compiled = False
    q = fast.q_ref.copy()
    q[6] += 1.75
    ft = np.array([0.3, 0.0, -4.0, 0.0, 0.01, 0.0])
    readings = [0.5 * k for k in range(40)] + [np.float32(20.0 + 0.5 * k) for k in range(40)] + list(range(40, 80))
    for k, reading in enumerate(readings):
        if k == 60:
            for r in (fast, slow):
                r.observer.flow_gain = np.float32(1.1)
        a, b = (r.sense.step(k * 0.001, q, np.zeros(7), ft, reading) for r in (fast, slow))
        assert same_bits(a.wrench, b.wrench) and same_bits(fast.observer.state, slow.observer.state), k
        assert same_bits(_queued(fast.observer), _queued(slow.observer)), k
        signatures = signatures if k else len(dispatcher.signatures)
    assert len(dispatcher.signatures) == signatures and codes
    clone = copy.deepcopy(fast.sense)
    a, b = fast.sense.step(0.2, q, np.zeros(7), ft, 30.0), clone.step(0.2, q, np.zeros(7), ft, 30.0)
    assert same_bits(a.wrench, b.wrench) and clone._fused is not fast.sense._fused
    calls = sum(codes.values())
    fast.sense.compiled = False
    fast.sense.step(0.201, q, np.zeros(7), ft, 30.0)
    assert sum(codes.values()) == calls and fast.sense._fused is None
    fast.sense.compiled = True
    for r in (fast, slow):
        r.observer.volume_scale = 0.0
    for r in (fast, slow):
        with pytest.raises(ZeroDivisionError):
            r.sense.step(0.202, q, np.zeros(7), ft, 30.0)
    for r in (fast, slow):
        r.observer.volume_scale, r.observer.state[api.TILT] = 1.0, np.nan
        r.model.sensed_kinematics = _nan_tilt(r.model.sensed_kinematics)
    for r in (fast, slow):
        with pytest.raises(ValueError):
            r.sense.step(0.203, q, np.zeros(7), ft, 30.0)
    for r in (fast, slow):
        r.close()



class _Shover:
    """A person whose wrench at the hand follows a timetable (s, after the F/T bias is learnt): a twist over
    the reflex's trigger, calm, a steady twist the motors hold (braked, then yielded to), a harder one (braked
    again), calm, a bump (a short strong push: the admittance's disturbance flag), then a twist between the
    reflex's two triggers (the test changes its params first) and, after the admittance's params, a twist
    that its new speed limit saturates."""

    mode = "none"
    TABLE = ((0.5, 0.6, (0, 0, 0, -9.0, 0, 0)), (1.3, 2.3, (0, 0, 0, -7.0, 0, 0)), (2.3, 2.45, (0, 0, 0, -10.0, 0, 0)),
             (3.2, 3.3, (55.0, 0, 0, 0, 0, 0)), (3.6, 3.95, (0, 0, 0, 4.0, 0, 0)), (4.35, 4.8, (0, 0, 0, 2.0, 0, 0)))

    def wrench(self, seen, granular: bool) -> np.ndarray:
        for start, end, w in self.TABLE:
            if start <= seen.t < end:
                return np.array(w, float)
        return np.zeros(6)

    def target_g(self, t: float) -> float:
        return 150.0

    def new_pour(self) -> None:
        pass


def _edit_settings(robots, k: int) -> None:
    """Settings the call binds, replaced from outside mid-run on both robots (the ``edited`` case), each while
    the push is read or the reflex's timers run (_Shover's lean from 1.8 s, its calm from 2.45 s), so that the
    old setting kept would show before the next edit binds the call anew: the grip, the admittance's virtual
    mass, its filter constant, the pivot, the reflex's dt."""
    for r in robots:
        if k == 200:
            r.learn.cup_com = r.learn.cup_com + np.array([0.0, 0.004, 0.01])
        elif k == 1850:
            r.admittance.M = r.admittance.M * 1.5
        elif k == 2000:
            r.admittance.alpha = r.admittance.alpha * 0.5
        elif k == 2150:
            r.learn.push_pivot = "lip"
        elif k == 2600:
            r.reflex.dt = 0.0015


def _switch_twins(robot, k: int) -> None:
    """The fast robot's twins switched off and on mid-run (the ``switched`` case): the reflex's alone, then
    the admittance's alone, then the wrench estimator's (no compiled sense call at all), then all on."""
    switches = {900: ("reflex", False), 1300: ("reflex", True), 1700: ("admittance", False),
                2100: ("admittance", True), 2500: ("wrench_estimator", False), 2700: ("wrench_estimator", True)}
    if k in switches:
        name, on = switches[k]
        getattr(robot, name).compiled = on


@exact_here
@pytest.mark.parametrize("case", ["edited", "lip", "switched"])
def test_the_reflex_and_the_push_read_in_the_sense_call_are_the_ticks_own(monkeypatch, case):
    """Closed loop, the default robot against one with every twin off (its reflex and push read in Python,
    after a readable sense stage), a person who shoves, leans, bumps and pushes (``_Shover``), the reflex's
    and the admittance's params changed from outside mid-run, and the push read about the grip with the
    settings the call binds replaced from outside (``edited``, _edit_settings), about the lip, or
    (``switched``) with the fast robot's reflex, admittance and wrench estimator twins switched off and on
    again mid-run: every tick's command, feed-forward, u_h and brake, bit for bit, and the reflex's and the
    admittance's state. Catches (tried): the reflex's brake not returned by the call (the push read, the arm
    moved); the bump's force not handed to Admittance.flag_disturbance; the reflex's or the admittance's
    params set from outside ignored by the binding; the lip pivot ignored by the call; a sensed tick without
    the call's reflex taken as unbraked; a twin switched off and the call still running it, or the wrench
    estimator's switch ignored by the binding; the grip, the virtual mass, the filter constant or the pivot
    replaced from outside and kept by the binding. Assigning RobotStack.reflex or .admittance is refused."""
    from tests.test_compiled_stages import _all_python

    codes = _spy_codes(monkeypatch)
    scenario = (load(default_scenario_path()).replace("", duration_s=5.0).replace("session", pours=1)
                .replace("robot", push_pivot="lip" if case == "lip" else "grip"))
    pairs = [build(scenario)[:2] for _ in range(2)]
    _all_python(*pairs[1], None)
    loops = []
    for world, robot in pairs:
        world.person = _Shover()
        loops.append([world, robot, world.q, np.zeros(7), np.zeros(7), False])
    fast, slow = loops[0][1], loops[1][1]
    bumps, triggers_before, switched_codes, estimator_off_calls = 0, None, collections.Counter(), 0
    for k in range(4800):
        infos, before = [], collections.Counter(codes)
        for loop in loops:
            world, robot, q_ref, dq_ref, tau, brake = loop
            rd = world.step(q_ref, dq_ref, tau, brake)
            info = robot.tick(rd.t, rd.q, rd.dq, rd.ft, rd.scale_g)
            robot.after_tick()
            loop[2:] = robot.q_ref, info.dq_cmd, info.tau_ff, info.brake
            infos.append(info)
        a, b = infos
        assert same_bits(a.dq_cmd, b.dq_cmd) and same_bits(a.tau_ff, b.tau_ff), k
        assert same_bits(a.uh, b.uh) and a.brake is b.brake, k
        assert same_bits(fast.reflex.state, slow.reflex.state), k
        assert same_bits(fast.reflex.counts, slow.reflex.counts), k
        for name in ("filtered", "twist", "offset"):
            assert same_bits(getattr(fast.admittance, name), getattr(slow.admittance, name)), (k, name)
        assert fast.admittance.disturbance is slow.admittance.disturbance, k
        assert fast.admittance._strong_s == slow.admittance._strong_s, k
        bumps += fast.admittance.disturbance
        if case == "edited":
            _edit_settings((fast, slow), k)
        if case == "switched":
            if 900 < k <= 1300 or 1700 < k <= 2100:      # ticks with the reflex's or the admittance's twin off
                switched_codes.update(codes - before)
            if 2500 < k <= 2700:                          # the wrench estimator's off: no compiled sense call
                estimator_off_calls += sum((codes - before).values())
            _switch_twins(fast, k)
        # the params changed from outside one at a time, each followed by a push that tells old from new
        # (both at once, either change would rebind the call and so hide the other's identity check)
        if k == 3449:
            triggers_before = fast.reflex.triggers
        for r in (fast, slow) if k in (3450, 4300) else ():
            if k == 3450:
                r.reflex.p = ReflexParams(trigger_share=0.25, release_share=0.05, release_s=0.3, steady_share=0.5)
            else:
                r.admittance.p = dataclasses.replace(r.admittance.p, torque_deadband_nm=0.8, max_angular_speed=0.3)
    assert fast.reflex.triggers > triggers_before >= 2 and fast.reflex.steady_releases >= 1, fast.reflex.counts
    assert bumps > 0
    assert codes[compiled_sense.BRAKED] > 100 and codes[compiled_sense.PUSHED] > 1000, codes
    if case == "switched":      # with a twin off, the call senses and leaves the reflex and the push to Python
        assert switched_codes[compiled_sense.SENSED] > 500 and compiled_sense.PUSHED not in switched_codes, \
            switched_codes
        assert estimator_off_calls == 0
    with pytest.raises(AttributeError):
        fast.reflex = slow.reflex
    for world, robot in pairs:
        robot.close()
