"""The planner beside the tick (planner.service) and paced runs (scenarios.pacing): the planner process
answers with the plan the same planner computes in-process (independent truth: a second Planner on the
same observation and belief), a plan made for a state that is gone is dropped, a dead or hung planner
process leaves the robot a counted stop (never an exception) for this pour and the next, the pacer counts
exactly the ticks that end past their deadline (a scripted clock), the deadline is the command's (work after
it counts only where it makes the next command late), the collector is held during a paced pour and given
back, a request to a planner process goes out after the tick with the tick's observation, and a paced run
with the planner in its own process takes plans and reports its deadlines. Mutations caught (each tried): the epoch check removed
(the dropped plan is taken); EOF on the pipe not caught (take() raises after the process died mid-solve);
a broken pipe on send not caught (submit raises); no reply deadline (a stopped process is waited on for
ever); the pacer's deadline counted from the tick's start instead of the pour's (misses 1, not 3)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import planner.service as service_mod

from belief.particles import GridBelief
from planner.api import Observation, Planner
from planner.mpc import MPCParams
from planner.service import ProcessPlanner
from scenarios.pacing import Pacer
from scenarios.runner import EpisodeHooks, build, robot_pour_model, run_episode
from scenarios.schema import default_scenario_path, load
from sim.cup import CupGeometry

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def model():
    return robot_pour_model(load(default_scenario_path()), CupGeometry())


@pytest.fixture(scope="module")
def service(model):
    home = Planner(model, MPCParams())
    proc = ProcessPlanner(model, MPCParams(), 0.3, home.mpc.K, home)
    yield proc, home
    proc.close()


def _belief(centre: float) -> GridBelief:
    b = GridBelief(50.0, 350.0, 601)
    b.logw = -0.5 * ((b.beta - centre) / 12.0) ** 2
    b.logw -= np.log(np.exp(b.logw).sum())
    return b


def _params(primitive) -> dict[str, float]:
    return {k: v for k, v in vars(primitive).items() if isinstance(v, (int, float))}


def _wait(proc: ProcessPlanner, t: float, timeout_s: float = 30.0):
    """Poll like the tick does (never blocking) until the process has answered."""
    end = time.perf_counter() + timeout_s
    while time.perf_counter() < end:
        plan = proc.take(t)
        if plan is not None or not proc.busy:
            return plan
        time.sleep(1e-3)
    raise AssertionError("the planner process did not answer")


@pytest.mark.parametrize("centre, poured, tilt", [(150.0, 0.0, 0.0), (220.0, 80.0, 1.2), (90.0, 85.0, 1.4)])
def test_the_process_plans_what_the_same_planner_plans_in_process(service, model, centre, poured, tilt):
    proc, home = service
    proc.new_pour()                         # forget the last plan, as the in-process twin starts fresh
    twin = Planner(model, MPCParams())
    b = _belief(centre)
    obs = Observation(t=3.0, poured_g=poured, cup_g=400.0 - poured, tilt=tilt)
    proc.submit(obs, b)
    assert proc.busy
    got = _wait(proc, 3.05)
    want = twin.plan(b, obs)
    assert got is not None and got.name == want.name
    # to the solver's tolerance: the process's NLP is warm-started from its previous solve, the twin's is not
    assert _params(got.primitive) == pytest.approx(_params(want.primitive), rel=1e-6, abs=1e-9)
    assert got.cost == pytest.approx(want.cost, rel=1e-6)
    assert got.t0 == obs.t and got.observation == obs
    assert home.stats.plans >= 1            # the process's counts reach the robot's planner (the summary's)


def test_the_joint_sample_goes_to_the_process_and_not_back(service, model):
    """With joint_stream_cap the observation carries a ~6 kB sample of the joint posterior: the process plans
    with it (the twin's plan with the same sample) and strips it from the plan's observation it answers with
    (the robot side has the belief it came from; answers stay small)."""
    proc, _ = service
    proc.new_pour()
    twin = Planner(model, MPCParams())
    b = _belief(150.0)
    sample = np.vstack([np.linspace(120.0, 200.0, 256), np.full(256, 6.0), np.full(256, 3.0)])
    obs = Observation(t=4.0, poured_g=60.0, cup_g=340.0, tilt=1.3, pace_sample=sample)
    proc.submit(obs, b)
    got = _wait(proc, 4.05)
    want = twin.plan(b, obs)
    assert got is not None and got.name == want.name and got.cost == pytest.approx(want.cost, rel=1e-6)
    assert got.observation.pace_sample is None and got.observation == obs


def test_a_plan_made_before_a_reflex_is_dropped_when_it_arrives(service):
    proc, _ = service
    before = proc.times.dropped
    proc.submit(Observation(t=1.0, poured_g=0.0, cup_g=400.0, tilt=0.0), _belief(150.0))
    proc.drop_pending()
    assert proc.busy                        # one planner: no new solve while the old one is out
    assert _wait(proc, 1.1) is None
    assert proc.times.dropped == before + 1 and not proc.busy


@pytest.mark.parametrize("dies", ["before the request", "while it solves"])
def test_a_dead_planner_process_leaves_a_counted_stop(model, dies):
    home = Planner(model, MPCParams())
    proc = ProcessPlanner(model, MPCParams(), 0.3, home.mpc.K, home)
    obs = Observation(t=2.0, poured_g=10.0, cup_g=390.0, tilt=1.0)
    try:
        if dies == "while it solves":
            proc.submit(obs, _belief(150.0))
        proc._proc.kill()
        proc._proc.join(5.0)
        if dies == "before the request":
            proc.submit(obs, _belief(150.0))
        plan = _wait(proc, 3.2)
        if dies == "while it solves" and not plan.fallback:
            pytest.skip("the process answered before it was killed (a solve takes milliseconds; rare)")
        assert plan is not None and plan.name == "stop" and plan.fallback
        assert proc.times.lost == 1 and home.stats.fallbacks == 1
        proc.submit(Observation(t=3.3, poured_g=10.0, cup_g=390.0, tilt=1.0), _belief(150.0))
        assert not proc.busy and proc.take(3.4) is None      # no more solves asked of a dead process
    finally:
        proc.close()


def test_a_hung_planner_process_is_killed_and_leaves_a_counted_stop(model, monkeypatch):
    monkeypatch.setattr(service_mod, "HUNG_AFTER_S", 0.3)
    home = Planner(model, MPCParams())
    proc = ProcessPlanner(model, MPCParams(), 0.3, home.mpc.K, home)
    try:
        os.kill(proc._proc.pid, signal.SIGSTOP)          # alive, never answers
        proc.submit(Observation(t=2.0, poured_g=10.0, cup_g=390.0, tilt=1.0), _belief(150.0))
        assert proc.take(2.001) is None                   # not yet: the tick does not wait
        plan = _wait(proc, 2.5)
        assert plan is not None and plan.name == "stop" and plan.fallback and proc.lost
        proc._proc.join(5.0)
        assert proc._proc.exitcode is not None            # killed
    finally:
        proc.close()


def test_a_robot_whose_planner_died_stops_this_pour_and_the_next():
    s = load(default_scenario_path()).replace("robot", planner="async")
    world, robot, _ = build(s)
    try:
        robot.plans._proc.kill()
        robot.plans._proc.join(5.0)
        robot.plans.submit(Observation(t=1.0, poured_g=0.0, cup_g=400.0, tilt=0.0), robot.belief)
        assert robot.plans.take(1.0).name == "stop"
        robot.new_pour(5.0, 400.0, world.q)
        assert robot.plan.name == "stop" and robot.plans.lost
    finally:
        robot.close()


def _scripted_pacer(dt: float = 1.0) -> tuple[Pacer, list[float]]:
    now = [0.0]

    def clock() -> float:                 # a spinning wait reads the clock: each read moves it on 1 us
        now[0] += 1e-6
        return now[0]

    def sleep(seconds: float) -> None:
        now[0] += seconds

    return Pacer(dt, clock=clock, sleep=sleep, hold_gc=False, hold_blas=False), now


def test_the_pacer_counts_the_ticks_that_end_past_their_deadline():
    """Scripted clock, dt = 1. The run's first tick is start-up (7.0 of set-up): no deadline, reported apart,
    the clock starts at its end (7). Then tick k is due by 7 + k: every tick computes 0.5 except the fourth
    (2.4). Tick 4 ends at 12.4 > 11, tick 5 at 12.9 > 12, tick 6 at 13.4 > 13; tick 7 ends at 13.9 < 14:
    caught up, it waits. Mutation caught: counting the start-up tick as a deadline makes all 10 ticks late
    (the first by 6 s, the rest catching up)."""
    pacer, now = _scripted_pacer()
    for work in [7.0, 0.5, 0.5, 0.5, 2.4, 0.5, 0.5, 0.5, 0.5, 0.5]:
        pacer.begin()
        now[0] += work
        pacer.robot_took(work / 2)
        pacer.end()
    assert pacer.ticks == 10 and pacer.misses == 3
    assert pacer.startup_s == pytest.approx(7.0, abs=1e-4) and pacer.summary()["startup_ms"] == 7000.0
    assert pacer.max_late_s == pytest.approx(1.4, abs=1e-4)
    assert now[0] == pytest.approx(16.0, abs=1e-4)         # the last tick waited for its deadline
    assert len(pacer.loop_s) == 9 and max(pacer.loop_s) < 2.5        # the start-up is not a loop tick,
    assert len(pacer.robot_s) == 9 and max(pacer.robot_s) < 1.3      # nor its robot share
    assert pacer.summary()["miss_share"] == pytest.approx(3 / 9)
    pacer.new_pour()                                      # a refill between pours is not a deadline
    now[0] += 50.0
    pacer.begin()
    now[0] += 0.5
    pacer.end()
    assert pacer.misses == 3 and len(pacer.loop_s) == 10      # and a new pour's first tick is no start-up
    assert pacer.startup_s == pytest.approx(7.0, abs=1e-4)


def test_a_paced_run_with_the_planner_in_its_own_process_takes_plans_and_reports_deadlines():
    s = load(default_scenario_path()).replace("", duration_s=2.5).replace("robot", planner="async")
    res = run_episode(s, realtime=True)
    rt = res.extra["realtime"]
    assert rt["paced"] and rt["ticks"] == res.trace.n
    assert rt["robot_tick_median_us"] <= rt["loop_median_us"]     # the robot's share of the loop
    # the deadline is read when the command is out, before the trace and the world's step (not at the loop's
    # end), and the request to the planner goes out after every tick's command, never in the next tick
    assert rt["command_median_us"] < 0.9 * rt["loop_median_us"] and len(res.extra["realtime_command_s"]) == rt["ticks"] - 1
    assert res.robot.late_background == 0
    assert res.wall_s >= 2.5 * 0.99          # paced: never faster than the wall clock
    assert res.robot.counters.replans > 3 and len(res.robot.plans.times.waits_s) >= 1
    assert res.robot.plans._proc.exitcode is not None       # closed with the run


def test_the_deadline_is_the_command_and_work_after_it_counts_only_when_it_delays_the_next_command():
    """Scripted clock, dt = 1, start-up 2.0 (the clock starts at 2). Tick k's command is due by 2 + k + 1.
    Tick 0 commands at 0.3 and ends at 1.6 (its bookkeeping ran 0.6 past the deadline 3): no miss, one late
    loop end. Tick 1 starts at once (3.6), commands at 3.9 < 4: no miss, ends at 3.95 and waits. Tick 2
    (starts 4) commands at 4.3, then ends at 6.2 (late loop end); tick 3 starts at 6.2 and commands at
    6.5 > 6: a miss, 0.5 late, and ends late too. Mutations caught: counting at the loop end (3 misses, tick
    0's among them); the command's deadline one period later (no miss)."""
    pacer, now = _scripted_pacer()
    for command_at, end_at in [(1.0, 2.0), (0.3, 1.6), (0.3, 0.35), (0.3, 2.2), (0.3, 0.35)]:
        pacer.begin()
        now[0] += command_at
        pacer.commanded()
        now[0] += end_at - command_at
        pacer.end()
    assert pacer.misses == 1 and pacer.late_loop_ends == 3
    assert pacer.max_late_s == pytest.approx(0.5, abs=1e-4)
    assert len(pacer.command_s) == 4 and max(pacer.command_s) == pytest.approx(0.3, abs=1e-4)
    s = pacer.summary()
    assert s["deadline_misses"] == 1 and s["late_loop_ends"] == 3 and s["miss_share"] == pytest.approx(1 / 4)


def test_the_collector_is_held_while_a_pour_is_paced_and_given_back():
    """During a paced pour gc is disabled (a full collection took ~50 ms here); cyclic garbage made then is
    collected between pours and counted; release() gives the collector back, unfreezes and collects.
    Mutations caught: no release (the collector stays off after the run); no collection between pours (the
    cycle survives); no unfreeze in release; no collection in release."""
    import gc
    import weakref

    class Node:
        pass

    assert gc.isenabled()
    pacer = Pacer(1e-3)
    try:
        pacer.begin()
        pacer.end()                           # start-up: the collector is held from here
        assert not gc.isenabled() and pacer.summary()["gc"] == "held"
        a, b = Node(), Node()
        a.other, b.other = b, a               # a cycle: only the collector frees it
        alive = weakref.ref(a)
        del a, b
        pacer.begin()
        pacer.end()
        assert alive() is not None            # not collected during the pour
        before = pacer.gc_collected
        pacer.new_pour()                      # between pours: collected
        assert alive() is None and pacer.gc_collected >= before + 2
        c, d = Node(), Node()
        c.other, d.other = d, c
        alive = weakref.ref(c)
        del c, d
    finally:
        pacer.release()
    assert gc.isenabled() and gc.get_freeze_count() == 0     # given back, start-up's objects unfrozen
    assert alive() is None                                    # and the end of the run collected


def test_blas_is_held_to_one_thread_while_a_run_is_paced_and_given_back():
    """From the paced run's start-up tick on, every BLAS pool of the process runs one thread (two stalled a
    paced tick 2.4-3.9 ms with the planner process on the other core, session 27); release() restores what
    the library had. Independent truth: threadpoolctl's report of the pools' threads. Mutations caught: no
    limit (the pool keeps its threads); no restore in release (one thread after the run)."""
    from threadpoolctl import threadpool_info

    def blas_threads():
        return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]

    before = blas_threads()
    assert before                                 # numpy's BLAS is there to hold
    pacer = Pacer(1e-3)
    try:
        pacer.begin()
        pacer.end()                               # start-up: held from here
        assert blas_threads() == [1] * len(before) and pacer.summary()["blas_threads"] == "one"
    finally:
        pacer.release()
    assert blas_threads() == before


class _SendingSource:
    """A planner source that only sends (as the planner process): records what it was asked, never answers."""

    deferred = True

    def __init__(self) -> None:
        self.sent: list[Observation] = []
        self.times = service_mod.PlanTimes()
        self.lost = False

    @property
    def busy(self) -> bool:
        return bool(self.sent)

    def submit(self, obs, belief) -> None:
        self.sent.append(obs)

    def poll(self) -> None: ...

    def take(self, t, receive=True):
        return None

    def drop_pending(self) -> None: ...
    def new_pour(self) -> None: ...
    def close(self) -> None: ...


def _observation_fields(obs: Observation) -> dict:
    return {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in vars(obs).items()}


@pytest.mark.parametrize("driver_calls_after_tick", [True, False])
def test_a_request_to_a_planner_process_is_sent_after_the_tick_with_what_the_tick_saw(driver_calls_after_tick):
    """A tick that asks a sending source for a plan does not send in the tick (its command goes first): the
    request goes out in after_tick, or first thing in the next tick if the driver never calls after_tick
    (counted in late_background), and carries the observation of the tick that asked. Independent truth:
    the observation built at once where the tick asks (PlanClient.submit wrapped to call it eagerly).
    Mutations caught: sending inside the tick (sent before after_tick); the next tick not sending a
    forgotten request (never sent); the observation built from the next tick's state."""
    s = load(default_scenario_path())
    world, robot, _ = build(s)
    source = _SendingSource()
    robot.plan_client.source = source
    eager = []
    submit = robot.plan_client.submit

    def eager_submit(t, observe, belief):
        eager.append(_observation_fields(observe()))
        submit(t, observe, belief)

    robot.plan_client.submit = eager_submit
    q_ref, dq_ref, tau_ff, brake = world.q, np.zeros(7), np.zeros(7), False
    try:
        for i in range(3000):
            rd = world.step(q_ref, dq_ref, tau_ff, brake)
            t = (i + 1) * world.dt
            before = robot.counters.replans
            info = robot.tick(t, rd.q, rd.dq, rd.ft, rd.scale_g)
            q_ref, dq_ref, tau_ff, brake = robot.q_ref, info.dq_cmd, info.tau_ff, info.brake
            if robot.counters.replans > before:
                break
        else:
            pytest.fail("the stack never asked for a plan")
        assert source.sent == [] and len(eager) == 1    # not in the tick
        late = robot.late_background
        if driver_calls_after_tick:
            robot.after_tick()
        else:
            rd = world.step(q_ref, dq_ref, tau_ff, brake)
            robot.tick(t + world.dt, rd.q, rd.dq, rd.ft, rd.scale_g)
        assert len(source.sent) == 1 and robot.late_background == late + (not driver_calls_after_tick)
        assert _observation_fields(source.sent[0]) == eager[0] and source.sent[0].t == t
    finally:
        robot.close()


@pytest.mark.parametrize("files, quota", [
    ({"cpu.max": "max 100000"}, None), ({"cpu.max": "100000 100000"}, 1), ({"cpu.max": "150000 100000"}, 2),
    ({"cpu.max": "50000 100000"}, 1), ({"cpu/cpu.cfs_quota_us": "-1", "cpu/cpu.cfs_period_us": "100000"}, None),
    ({"cpu/cpu.cfs_quota_us": "100000", "cpu/cpu.cfs_period_us": "100000"}, 1), ({}, None),
    ({"cpu.max": "garbage"}, None)])
def test_the_cpu_count_is_capped_by_a_cgroup_quota(tmp_path, files, quota):
    """A container given one CPU's time by a cgroup quota (v2 cpu.max, v1 cfs_quota_us / cfs_period_us) counts
    as one CPU, so the paced loop sleeps instead of spinning the planner process off its only CPU; half a CPU
    is still one, 1.5 CPUs two; no quota ("max", -1), no file or an unreadable one: the affinity alone.
    Fake cgroup folders. Mutations caught: the quota ignored, the ratio inverted, the quota rounded down
    (1.5 CPUs as one)."""
    from scenarios.pacing import _cpus

    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text + "\n")
    affinity = len(os.sched_getaffinity(0))
    assert _cpus(str(tmp_path)) == (affinity if quota is None else min(affinity, quota))


@pytest.mark.parametrize("spin", [True, False])
def test_the_wait_spins_with_a_cpu_to_spare_and_sleeps_on_one(spin):
    """A 1 kHz tick that leaves 0.6 ms to its deadline: spinning, the wait never sleeps (a VM's sleep woke up
    to 2-5 ms late); on one CPU (spin off, so the planner process is not starved) it sleeps to within 0.2 ms.
    Scripted clock. Mutations caught: the spin flag ignored (a sleep while spinning); no sleep on one CPU."""
    pacer, now = _scripted_pacer(1e-3)
    pacer.spin = spin
    slept = []
    pacer.sleep = lambda s: (slept.append(s), now.__setitem__(0, now[0] + s))
    for _ in range(3):                        # start-up, then two paced ticks of 0.4 ms
        pacer.begin()
        now[0] += 4e-4
        pacer.end()
    assert pacer.misses == 0 and pacer.summary()["wait"] == ("spin" if spin else "sleep")
    if spin:
        assert slept == []
    else:
        assert len(slept) == 2 and all(s == pytest.approx(4e-4, abs=2e-5) for s in slept)


def test_a_plan_request_reaches_the_planner_process_as_it_was_sent():
    """The request's wire form (planner.service.request_bytes: the observation's fields and the compressed
    belief as plain floats) read back as the process reads it (a Connection's recv is pickle.loads): the same
    observation, every field set off its default, and the same belief bit for bit. Catches: fields paired with
    the wrong names (an order of its own), betas and weights swapped, floats rounded on the way."""
    import pickle

    from planner.service import BeliefSnapshot, read_request, request_bytes

    rng = np.random.default_rng(3)
    obs = Observation(t=1.25, poured_g=41.0 + 1e-13, cup_g=359.0, tilt=1.1, stalled=True,
                      skill_prior={"pour": 0.7, "shake": 0.2, "tap": 0.1}, flow_gain=1.07, approach_s=6.5,
                      slowest_g_s=3.25, volume_scale=0.93, watch=0.9, pace_sample=rng.normal(size=(3, 256)),
                      stream_ceiling_g_s=12.5)
    belief = BeliefSnapshot(np.sort(rng.uniform(50.0, 350.0, 12)), rng.dirichlet(np.ones(12)))
    epoch, got, got_belief = read_request(pickle.loads(request_bytes(7, obs, belief)))
    assert epoch == 7 and got == obs
    assert got.pace_sample.tobytes() == obs.pace_sample.tobytes()       # compare=False in the dataclass
    assert got_belief.betas.tobytes() == belief.betas.tobytes()
    assert got_belief.weights.tobytes() == belief.weights.tobytes()


def _exit_leaving_the_pipe_open(pid_file: str):
    """Unpickled in the planner process (as its pour model): fork a grandchild that holds the process's
    end of the pipe for a minute, then exit with code 3 before serving."""
    if os.fork() == 0:
        with open(pid_file, "w") as f:
            f.write(str(os.getpid()))
        time.sleep(60.0)
        os._exit(0)
    os._exit(3)


class _DiesAtStart:
    def __init__(self, pid_file: str) -> None:
        self.pid_file = pid_file

    def __reduce__(self):
        return _exit_leaving_the_pipe_open, (self.pid_file,)


def test_a_planner_process_that_dies_at_start_is_reported_at_once(model, tmp_path, monkeypatch):
    """A planner process that exits before it answers is reported when it exits, with its exit code, not
    when the start-up timeout runs out: its pipe can stay open after it (here a grandchild holds it).
    Mutation caught (tried): waiting on the pipe alone (as before session 23: the whole timeout)."""
    monkeypatch.setattr(service_mod, "READY_TIMEOUT_S", 45.0)
    pid_file = tmp_path / "grandchild.pid"
    t0 = time.monotonic()
    try:
        with pytest.raises(RuntimeError, match="exited with code 3"):
            ProcessPlanner(_DiesAtStart(str(pid_file)), MPCParams(), 0.3, 4, Planner(model, MPCParams()))
        assert time.monotonic() - t0 < 30.0
    finally:
        for _ in range(100):                      # the grandchild, once it has written its pid
            if pid_file.exists() and pid_file.read_text():
                os.kill(int(pid_file.read_text()), signal.SIGKILL)
                break
            time.sleep(0.05)


class _DeferredLockstep(service_mod.LockstepPlanner):
    """A lockstep planner asked as a planner process is: after the tick's command (``deferred``), solving
    there at once; so the robot stack holds its learning for after_tick, and the run stays reproducible."""

    deferred = True


def _run_until(s, seconds: float, deferred: bool, after_tick: bool = True):
    """The scenario's first ``seconds``: every command, the belief then, and what the deferral held."""
    commands, held = [], []

    def on_build(world, robot, person):
        if deferred:
            src = robot.plan_client.source
            robot.plan_client.source = _DeferredLockstep(src.planner, src.latency_s, src.dt)
        if not after_tick:
            robot.after_tick = lambda: None       # the driver never calls it: the next tick does its work first
        tick = robot.tick

        def held_tick(*args):
            late = bool(robot.learn.pending)       # the last tick's, applied by this one's late path first
            before = (robot.belief.beta.copy(), robot.belief.weights.copy())
            info = tick(*args)
            if robot.learn.pending and not late:   # held: the belief is as it was before the tick
                held.append(len(robot.learn.pending))
                assert np.array_equal(robot.belief.beta, before[0])
                assert np.array_equal(robot.belief.weights, before[1])
            return info

        robot.tick = held_tick

    def on_tick(world, robot, rd, info):
        commands.append(np.concatenate([info.dq_cmd, info.tau_ff, info.ur, info.uh]))
        return len(commands) < round(seconds / world.dt)

    res = run_episode(s, hooks=EpisodeHooks(on_build=on_build, on_tick=on_tick))
    b = res.robot.belief
    return np.array(commands), (b.beta.copy(), b.weights.copy(), b.resamples), held, res.robot


# each configuration's settings and how long it runs: to the first "less" readings falling due (~10.6 s: a
# resample) with the joint pace; with the grid pace too, to its third update and the belief's second resample
_CONFIGS = {"joint pace": ({}, 11.0), "grid pace": ({"learn_pace": True, "pace_model": "gap"}, 14.5)}
_REFERENCES: dict = {}


def _lockstep_reference(config: str):
    """The default scenario's first seconds (``_CONFIGS``), the planner asked in the tick, 30 ms plan
    latency (once per configuration)."""
    if config not in _REFERENCES:
        settings, seconds = _CONFIGS[config]
        s = load(default_scenario_path()).replace("robot", plan_latency_s=0.03, **settings)
        _REFERENCES[config] = (s, seconds, _run_until(s, seconds, deferred=False))
    return _REFERENCES[config]


@pytest.mark.parametrize("config, driver_calls_after_tick",
                         [("joint pace", True), ("joint pace", False), ("grid pace", True)])
def test_learning_held_for_after_tick_changes_no_command(config, driver_calls_after_tick):
    """Where the planner is asked after the command (a process), the belief's updates on a push wait for
    after_tick too (LearnStage.step(defer=True), apply_pending; ~0.3-0.9 ms for 5000 particles, off the 1 kHz
    deadline). Independent truth: the same run with the planner asked in the tick and the learning done
    there (plain lockstep, 30 ms plan latency in both): every command, u_r and u_h the same bit for bit
    through the default scenario's first pushes (11-14.5 s), resamples among them, and the same belief after. Mutations
    caught: the held updates applied after the request went out (the plan is made from the belief before the
    push: commands differ); the late path (a driver that never calls after_tick) not applying them (the
    next request, and every later one, misses the evidence); nothing held at all (``held`` empty); with the
    grid pace learnt too (learn_pace, "gap"), its update run after the push's goal update (the gap it reads
    is then the belief's after the push: review, session 27). The grid pace's posterior is compared too."""
    s, seconds, (ref_cmds, ref_belief, ref_held, ref_robot) = _lockstep_reference(config)
    cmds, belief, held, robot = _run_until(s, seconds, deferred=True, after_tick=driver_calls_after_tick)
    assert ref_held == [] and len(held) >= 3                 # lockstep holds nothing; the process case does
    assert robot.late_background == (0 if driver_calls_after_tick else len(cmds) - 1)
    assert ref_robot.counters.replans == robot.counters.replans and len(robot.learn.evidence) >= 3
    assert belief[2] >= 1 and belief[2] == ref_belief[2]     # a held update resampled
    assert cmds.shape == ref_cmds.shape and np.array_equal(cmds, ref_cmds)
    assert np.array_equal(belief[0], ref_belief[0]) and np.array_equal(belief[1], ref_belief[1])
    if robot.pace is not None:
        assert robot.pace.updates >= 1 and np.array_equal(robot.pace.weights, ref_robot.pace.weights)


_LATE_LOADS = """
import json
from numba.core import dispatcher
from scenarios.runner import EpisodeHooks, run_episode
from scenarios.schema import default_scenario_path, load
ticks, late = [0], []
compile_ = dispatcher.Dispatcher.compile
def watched(self, sig):
    had = len(self.overloads)
    out = compile_(self, sig)
    if ticks[0] >= 1 and len(self.overloads) > had:      # compiled or loaded from the disk cache, after tick 1
        late.append((ticks[0], self.py_func.__module__ + "." + self.py_func.__qualname__))
    return out
dispatcher.Dispatcher.compile = watched
def on_tick(world, robot, rd, info):
    ticks[0] += 1
    return ticks[0] < 5500
run_episode(load(default_scenario_path()), hooks=EpisodeHooks(on_tick=on_tick))
print(json.dumps(late))
"""


def test_no_compiled_function_loads_after_the_first_tick():
    """A 1 kHz loop must not pay numba's first call of a signature (its load from the disk cache took ~5 ms
    here; a paced run then missed ~15 deadlines in a row): in a fresh process, nothing compiles or loads
    after the start-up tick through the default scenario's first 5.5 s, which include the volume scale's
    first samples of a stream (~4.1 s, the law's twin called from Python for the first time). Mutation
    caught: VolumeScaleEstimator's start-up call of its law removed (planner.compiled_flow.mass_rate_exact
    loaded at ~4.1 s)."""
    run = subprocess.run([sys.executable, "-c", _LATE_LOADS], cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert json.loads(run.stdout.strip().splitlines()[-1]) == []
