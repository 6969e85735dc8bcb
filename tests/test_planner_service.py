"""The planner beside the tick (planner.service): the planner process answers with the plan the same
planner computes in-process (independent truth: a second Planner on the same observation and belief
snapshot), a plan made for a state that is gone is dropped, a dead planner process leaves the robot a
counted stop (never an exception), and a paced run with the planner in its own process pours and reports
its deadlines. Mutations caught (each tried): the epoch check removed (the dropped plan is taken); EOF on
the pipe not caught (take() raises after the process died mid-solve); a broken pipe on send not caught
(submit raises)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from belief.particles import GridBelief
from planner.api import Observation, Planner
from planner.mpc import MPCParams
from planner.service import BeliefSnapshot, LockstepPlanner, ProcessPlanner
from scenarios.runner import robot_pour_model, run_episode
from scenarios.schema import default_scenario_path, load
from sim.cup import CupGeometry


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
        assert plan is not None and plan.name == "stop" and plan.fallback
        assert proc.times.lost == 1 and home.stats.fallbacks == 1
        proc.submit(Observation(t=3.3, poured_g=10.0, cup_g=390.0, tilt=1.0), _belief(150.0))
        assert not proc.busy and proc.take(3.4) is None      # no more solves asked of a dead process
    finally:
        proc.close()


def test_the_snapshot_is_the_belief_the_lockstep_planner_reads(model):
    """The process is fed a K-point snapshot; the lockstep planner reads the belief itself: same plan."""
    b = _belief(180.0)
    obs = Observation(t=0.0, poured_g=30.0, cup_g=370.0, tilt=1.1)
    direct = LockstepPlanner(Planner(model, MPCParams()), 0.0, 1e-3)
    snap_planner = Planner(model, MPCParams())
    direct.submit(obs, b)
    want = direct.take(0.0)
    got = snap_planner.plan(BeliefSnapshot(*b.compressed(snap_planner.mpc.K)), obs)
    assert _params(got.primitive) == _params(want.primitive)


def test_a_paced_run_with_the_planner_in_its_own_process_pours_and_counts_deadlines():
    s = load(default_scenario_path()).replace("", duration_s=2.5).replace("robot", planner="async")
    res = run_episode(s, realtime=True)
    rt = res.extra["realtime"]
    assert rt["paced"] and rt["ticks"] == res.trace.n
    assert 0 <= rt["deadline_misses"] <= rt["ticks"]
    assert res.wall_s >= 2.5 * 0.99          # paced: never faster than the wall clock
    assert res.robot.counters.replans > 3 and len(res.robot.plans.times.waits_s) > 3
    assert res.robot.plans._proc.exitcode is not None       # closed with the run
