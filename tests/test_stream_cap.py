"""The planner's stream cap read from the joint (beta, pace) posterior (planner.mpc.wanted_stream) and bounded by
a "less" (scenarios.learn LearnStage.bound_stream); both 0.4.6, both off by default.

Independent truths: the median of the person's wanted stream max((beta - x)^+ / tau, slowest) worked out by
hand on a three-particle sample; a known target and pace, where the joint cap and the marginal formula
(mean gap over the approach time) must agree in closed form; the weights a deterministic sample must
reproduce (a particle holding half the mass is half the sample).
"""

from __future__ import annotations

import numpy as np
import pytest

from belief.observation import SigmoidGapModel
from belief.pace import JointPaceParams
from belief.particles import ParticleBelief
from planner.api import Observation, Planner
from planner.mpc import MPCParams, expected_left, wanted_stream
from scenarios.robot import PACE_SAMPLE, RobotConfig, resolved
from scenarios.runner import build, robot_pour_model
from scenarios.schema import default_scenario_path, load
from sim.cup import CupGeometry


@pytest.fixture(scope="module")
def planner():
    return Planner(robot_pour_model(load(default_scenario_path()), CupGeometry()), MPCParams(min_rate_g_s=2.0))


def test_the_wanted_stream_is_the_samples_median_by_hand():
    """Mutations caught: the mean instead of the median (31.9 g/s, not 33.3), the passed targets counted (as
    wanting their slowest stream: 3 g/s at x = 180, not 5), the slowest stream ignored (1.25 g/s at x = 195)."""
    sample = np.array([[100.0, 150.0, 200.0], [2.0, 3.0, 4.0], [3.0, 3.0, 3.0]])
    # x = 50: gaps 50, 100, 150 over 2, 3, 4 s: 25, 33.3, 37.5 g/s
    assert wanted_stream(sample, 50.0) == pytest.approx(100.0 / 3.0)
    # x = 120: the first target passed; 30 g / 3 s and 80 g / 4 s ahead: the median of two, 15 g/s
    # x = 180: only the third ahead, 20 g / 4 s = 5 g/s; x = 195: its 1.25 g/s is under its slowest, 3 g/s
    # x = 250: none ahead: the median slowest stream
    got = wanted_stream(sample, np.array([50.0, 120.0, 180.0, 195.0, 250.0]))
    assert got == pytest.approx([100.0 / 3.0, 15.0, 5.0, 3.0, 3.0])


def _joint_belief(n: int = 5000, seed: int = 0) -> ParticleBelief:
    return ParticleBelief(30.0, 380.0, n, np.random.default_rng(seed), pace=JointPaceParams())


def test_the_pace_sample_follows_the_weights_and_draws_nothing():
    """pace_sample: equal-weight positions on the weights' cumulative sum (mutations caught: uniform indices,
    which ignore the weights; a random draw, which makes lockstep runs depend on a generator's state)."""
    b = _joint_belief(2000)
    heavy = 700
    b._w[:] = 1.0
    b._w[heavy] = b._w.sum() - 1.0           # this particle holds half the mass
    b._total = float(b._w.sum())
    state = b.rng.bit_generator.state
    sample = b.pace_sample(PACE_SAMPLE)
    assert b.rng.bit_generator.state == state
    assert np.array_equal(sample, b.pace_sample(PACE_SAMPLE))
    mine = np.all(sample == np.array([[b.beta[heavy]], [b.tau[heavy]], [b.slowest[heavy]]]), axis=0)
    assert abs(int(mine.sum()) - PACE_SAMPLE // 2) <= 1
    assert _joint_belief(2000).pace_sample(8) is not None
    assert ParticleBelief(30.0, 380.0, 100, np.random.default_rng(0)).pace_sample(8) is None


def test_a_known_target_and_pace_give_the_marginal_cap(planner):
    """With beta, tau and the slowest stream known the joint cap is the marginal formula's, gap / tau, and so
    are the arrival caps (closed form: 30 g over 3 s = 10 g/s; at beta itself, the slowest stream)."""
    sample = np.array([[150.0] * 4, [3.0] * 4, [4.0] * 4])
    betas, weights = np.full(12, 150.0), np.full(12, 1.0 / 12)
    joint = planner.mpc.tilt_parameters(120.0, 200.0, 1.0, betas, weights, 1.0, 3.0, 4.0, pace_sample=sample)
    marginal = planner.mpc.tilt_parameters(120.0, 200.0, 1.0, betas, weights, 1.0, 3.0, 4.0)
    assert joint[4] == pytest.approx(10.0) and marginal[4] == pytest.approx(10.0)
    assert np.allclose(joint, marginal)


def test_a_less_at_a_fast_stream_lowers_the_joint_cap_and_silence_does_not(planner):
    """The case the joint cap is for (population-0.4.5 person 12): a "less" at 20 g/s with 50 g in the bowl,
    from the wide prior. The marginal cap (the mean gap over the median tau) stays at the stream the person
    just called too fast; the joint posterior's wanted stream falls under it. Before any push both caps are
    the robot's fastest stream: the change acts on evidence only. (Seeds 0-2: 33-35 vs 21-24 g/s after one
    push, 18 vs 9-10 g/s after two.)"""
    b = _joint_belief()

    def caps(x: float) -> tuple[float, float]:
        betas, weights = b.compressed(12)
        return expected_left(betas, weights, x) / b.pace_quantiles(0.5)[0], float(wanted_stream(b.pace_sample(
            PACE_SAMPLE), x))

    assert min(caps(50.0)) > 25.0                     # silence: both above MPCParams.max_rate_g_s
    b.update(SigmoidGapModel(), "less", 50.0, rate_g_s=20.0)
    marginal, joint = caps(50.0)
    assert marginal > 25.0 > joint                    # the joint cap binds; the marginal one does not
    b.update(SigmoidGapModel(), "less", 52.0, rate_g_s=20.0)       # the push held on (evidence_repeat_s)
    marginal, joint = caps(50.0)
    assert joint < 20.0 / JointPaceParams().tolerance < marginal
    # and it is the NLP's cap (mutation caught: tilt_parameters ignoring the sample)
    betas, weights = b.compressed(12)
    tau, slowest = b.pace_quantiles(0.5)
    p = planner.mpc.tilt_parameters(50.0, 300.0, 1.5, betas, weights, 1.0, tau, slowest,
                                    pace_sample=b.pace_sample(PACE_SAMPLE))
    assert p[4] == pytest.approx(max(joint, slowest, 2.0))


def test_the_joint_cap_is_opt_in_and_reaches_the_planner():
    """Off by default (measured: more pushing, README); on, the observation carries the joint sample (mutation
    caught: the robot never passing it)."""
    assert resolved(RobotConfig()).joint_stream_cap is False
    s = load(default_scenario_path())
    _, robot, _ = build(s)
    assert robot._observation(0.0, 0.0).pace_sample is None
    robot.close()
    _, robot, _ = build(s.replace("robot", joint_stream_cap=True))
    assert robot._observation(0.0, 0.0).pace_sample.shape == (3, PACE_SAMPLE)
    robot.close()


# ---------------------------------------------------------------------------------------------- less_ceiling


@pytest.fixture
def ceiling_robot():
    _, robot, _ = build(load(default_scenario_path()).replace("robot", less_ceiling=True))
    yield robot
    robot.close()


@pytest.fixture
def learn(ceiling_robot, monkeypatch):
    """The learn stage of a robot with less_ceiling, its scale's stream held at 12 g/s."""
    monkeypatch.setattr(type(ceiling_robot.learn.observer), "rate_g_s", property(lambda self: 12.0))
    return ceiling_robot.learn


def test_a_less_bounds_the_pours_stream_and_a_more_or_a_new_pour_lifts_it(ceiling_robot):
    """LearnStage.bound_stream: a "less" at r bounds the stream at r / a (a = 1.5, belief.pace's tolerance);
    the bound only falls within a pour (the stream a person wants shrinks as the bowl fills); a "more" at a
    flowing stream lifts it; pushes without a stream say nothing (mutations caught: the bound kept across
    pours, a later faster "less" raising it, a resume read as a "more")."""
    robot = ceiling_robot
    learn = robot.learn
    assert learn.less_ceiling_g_s == float("inf")
    learn.bound_stream(1.0, "less", 12.0)
    assert learn.less_ceiling_g_s == pytest.approx(8.0)
    learn.bound_stream(1.0, "less", 15.0)
    assert learn.less_ceiling_g_s == pytest.approx(8.0)
    learn.bound_stream(1.0, "more", 0.5)                      # no stream: a resume, not "faster"
    assert learn.less_ceiling_g_s == pytest.approx(8.0)
    learn.bound_stream(1.0, "stop", 9.0)
    assert learn.less_ceiling_g_s == pytest.approx(8.0)
    learn.bound_stream(1.0, "more", 6.0)
    assert learn.less_ceiling_g_s == float("inf")
    learn.bound_stream(1.0, "less", 9.0)
    # a waiting "less" read at its peak bounds too (the first reading of a less goes this way)
    learn.apply_less([(40.0, 6.0)], t=5.0)
    assert learn.less_ceiling_g_s == pytest.approx(4.0)
    learn.new_pour()
    assert learn.less_ceiling_g_s == float("inf")
    assert robot._observation(0.0, 0.0).stream_ceiling_g_s == float("inf")


def test_the_ceiling_caps_the_plan_and_the_arrival_streams_but_not_under_the_floor(planner):
    """tilt_parameters: min(cap, ceiling), never under MPCParams.min_rate_g_s (2 g/s here); the arrival caps
    too (mutations caught: the ceiling ignored; the ceiling allowed under the physical floor)."""
    betas, weights = np.linspace(150.0, 300.0, 12), np.full(12, 1.0 / 12)
    free = planner.mpc.tilt_parameters(50.0, 300.0, 1.5, betas, weights, 1.0, 3.0, 4.0)
    k = planner.mpc.K
    arrive = slice(6 + 2 * k + 1, 6 + 3 * k + 1)
    assert free[4] == pytest.approx(25.0)                 # far from a wide belief: the fastest stream
    bound = planner.mpc.tilt_parameters(50.0, 300.0, 1.5, betas, weights, 1.0, 3.0, 4.0, ceiling_g_s=7.0)
    assert bound[4] == pytest.approx(7.0)
    assert np.all(bound[arrive] <= 7.0 + 1e-12) and np.allclose(np.minimum(free[arrive], 7.0), bound[arrive])
    low = planner.mpc.tilt_parameters(50.0, 300.0, 1.5, betas, weights, 1.0, 3.0, 4.0, ceiling_g_s=0.5)
    assert low[4] == pytest.approx(2.0) and np.all(low[arrive] >= 2.0)
    same = planner.mpc.tilt_parameters(50.0, 300.0, 1.5, betas, weights, 1.0, 3.0, 4.0, ceiling_g_s=float("inf"))
    assert np.array_equal(same, free)


def test_the_ceiling_is_opt_in():
    _, robot, _ = build(load(default_scenario_path()))
    robot.learn.bound_stream(1.0, "less", 12.0)
    assert robot._observation(0.0, 0.0).stream_ceiling_g_s is None
    robot.close()


# ------------------------------------------------------------------- review (edges the tests above missed)


def test_none_ahead_gives_the_median_slowest_and_a_reached_target_is_not_ahead():
    """Mutations caught: the max or the first slowest stream when none is ahead; beta >= x counted ahead."""
    s = np.array([[100.0, 200.0, 300.0], [2.0, 4.0, 4.0], [2.0, 5.0, 9.0]])
    assert wanted_stream(s, 400.0) == pytest.approx(5.0)
    assert wanted_stream(s, 100.0) == pytest.approx(37.5)          # (25 + 50) / 2: beta = x is not ahead


def test_the_sample_sits_at_the_middles_of_equal_mass_slices():
    """Weights (0, 1, 2), two draws: positions 0.75 and 2.25 of 3 pick particles 1 and 2 (mutations caught:
    positions j / m or (j + 1) / m)."""
    b = ParticleBelief(30.0, 380.0, 3, np.random.default_rng(0), pace=JointPaceParams())
    b._w[:] = [0.0, 1.0, 2.0]
    b._total = 3.0
    assert list(np.searchsorted(b.beta, b.pace_sample(2)[0])) == [1, 2]


def test_the_joint_cap_keeps_the_persons_floor_and_the_ceiling_binds_it_too(planner):
    k = planner.mpc.K
    arrive = slice(6 + 2 * k + 1, 6 + 3 * k + 1)
    weights = np.full(k, 1.0 / k)
    near = np.array([[60.0] * 4, [3.0] * 4, [2.0] * 4])
    p = planner.mpc.tilt_parameters(57.0, 300.0, 1.5, np.full(k, 60.0), weights, 1.0, 3.0, 4.0, pace_sample=near)
    assert p[4] == pytest.approx(4.0) and np.allclose(p[arrive], 4.0)       # the learnt slowest, not min_rate
    wide = np.array([np.linspace(100, 300, 8), [3.0] * 8, [4.0] * 8])
    betas = np.linspace(150.0, 300.0, k)
    p = planner.mpc.tilt_parameters(50.0, 300.0, 1.5, betas, weights, 1.0, 3.0, 4.0, pace_sample=wide, ceiling_g_s=7.0)
    assert p[4] == pytest.approx(7.0) and np.all(p[arrive] <= 7.0)
    low = planner.mpc.tilt_parameters(50.0, 300.0, 1.5, betas, weights, 1.0, 3.0, 4.0, ceiling_g_s=0.5)
    assert np.allclose(low[arrive], 2.0)                                      # min_rate_g_s, not the floor


def test_the_planner_hands_the_sample_and_the_ceiling_to_its_parameters(planner, monkeypatch):
    """planner.api wiring (mutation caught: Planner._plan dropping either, so the key would do nothing)."""
    seen = {}
    real = planner.mpc.tilt_parameters

    def spy(*a, **kw):
        seen["args"] = a
        return real(*a, **kw)

    monkeypatch.setattr(planner.mpc, "tilt_parameters", spy)
    b = ParticleBelief(30.0, 380.0, 500, np.random.default_rng(0), pace=JointPaceParams())
    sample = b.pace_sample(16)
    planner.plan(b, Observation(0.0, 20.0, 380.0, 1.0, pace_sample=sample, stream_ceiling_g_s=3.0))
    assert seen["args"][-2] is sample and seen["args"][-1] == 3.0


def test_the_bound_starts_at_belief_paces_slowest_flowing_stream(learn):
    """Mutations caught: a threshold above 1 g/s (JointPaceParams.min_rate_g_s), or > instead of >=."""
    learn.bound_stream(1.0, "less", 3.0)
    assert learn.less_ceiling_g_s == pytest.approx(2.0)
    learn.bound_stream(1.0, "less", 1.0)
    assert learn.less_ceiling_g_s == pytest.approx(1.0 / 1.5)


def test_a_held_less_bounds_through_joint_evidence(learn):
    learn.joint_evidence(1.0, "less", 50.0, False)
    assert learn.less_ceiling_g_s == pytest.approx(8.0)


def test_a_new_pour_drops_the_bound_of_a_less_it_flushes(learn):
    learn.less_readings.onset(0.0, 12.0)
    learn.joint_evidence(0.1, "less", 50.0, True)                    # waits
    assert learn.new_pour() and learn.less_ceiling_g_s == float("inf")


def test_a_more_after_a_waiting_less_wins(learn):
    """Found by review: a first "less" waits wait_s (0.45 s) to be read; a "more" pushed meanwhile lifted the
    bound, and the older "less", falling due later, set it again (mutation caught: apply_less bounding
    regardless of the last lift). A "less" pushed after the lift still bounds."""
    learn.less_readings.onset(0.0, 12.0)
    learn.joint_evidence(0.1, "less", 50.0, True)                    # waits until 0.45 s
    learn.less_readings.onset(0.3, 12.0)
    learn.joint_evidence(0.3, "more", 51.0, True)
    assert learn.apply_less(learn.less_readings.see(0.5, 12.0), 0.5)
    assert learn.less_ceiling_g_s == float("inf")
    learn.less_readings.onset(1.0, 12.0)
    learn.joint_evidence(1.0, "less", 52.0, True)
    assert learn.apply_less(learn.less_readings.see(1.5, 12.0), 1.5)
    assert learn.less_ceiling_g_s == pytest.approx(8.0)
