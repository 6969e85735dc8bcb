"""The baselines beside belief_mpc: the fixed guess and the Bajcsy/Losey point estimate."""

from __future__ import annotations

import json

import pytest

from belief.observation import SigmoidGapModel
from belief.point import FixedGuess, PointEstimate
from scenarios.runner import run_episode
from scenarios.schema import default_scenario_path, load, shipped_scenarios
from scenarios.summary import summarise

MODEL = SigmoidGapModel()


def test_point_estimate_update_rule():
    """The documented rule, step 5 % of the 300 g range = 15 g (belief/point.py)."""
    b = PointEstimate(50.0, 350.0)
    assert b.mean() == 200.0 and b.step == pytest.approx(15.0)
    b.update(MODEL, "more", 120.0)
    assert b.mean() == pytest.approx(215.0)           # max(200, 120) + 15
    b.update(MODEL, "resume", 230.0)
    assert b.mean() == pytest.approx(245.0)           # poured past the estimate: max(215, 230) + 15
    b.update(MODEL, "less", 200.0)
    assert b.mean() == pytest.approx(237.5)           # down half a step
    b.update(MODEL, "less", 236.0)
    assert b.mean() == pytest.approx(236.0)           # never below what is poured
    b.update(MODEL, "stop", 180.0)
    assert b.mean() == pytest.approx(180.0)
    b.update(MODEL, "shake", 340.0)                   # "it is stuck": resume
    assert b.mean() == pytest.approx(350.0)           # clipped to the prior range
    b.update(MODEL, "none", 10.0)
    assert b.mean() == pytest.approx(350.0)
    assert b.compressed(12)[0].tolist() == [350.0] and b.mass_within(340.0, 0.05) == 1.0


def test_fixed_guess_never_learns():
    b = FixedGuess(100.0, 200.0)
    for action in ("more", "less", "stop", "resume"):
        b.update(MODEL, action, 120.0)
    assert b.mean() == 150.0 and b.quantile(0.05) == b.quantile(0.95) == 150.0


@pytest.mark.parametrize("policy", ["fixed", "point_estimate"])
@pytest.mark.parametrize("path", shipped_scenarios(), ids=lambda p: p.stem)
def test_baselines_run_in_every_shipped_scenario(path, policy):
    s = load(path).replace("", duration_s=2.0).replace("session", pours=1)
    summary = summarise(run_episode(s.replace("robot", policy=policy, particles=100)))
    assert summary["policy"] == policy and summary["solver"]["planner_errors"] == 0


def test_fixed_pours_its_prior_mean_whatever_the_person_wants():
    s = (load(default_scenario_path()).replace("", duration_s=40.0)
         .replace("person", model="passive", target_g=250.0)
         .replace("robot", policy="fixed", prior_min_g=100.0, prior_max_g=200.0))
    summary = summarise(run_episode(s))
    assert summary["poured_g"] == pytest.approx(150.0, rel=0.03)
    assert summary["belief"]["final_mean_g"] == 150.0


def test_point_estimate_learns_from_pushes():
    s = load(default_scenario_path()).replace("robot", policy="point_estimate")
    summary = summarise(run_episode(s))
    assert summary["belief"]["updates"] >= 1
    assert summary["rel_error"] < 0.05
    assert summary["belief"]["final_mean_g"] != 200.0                    # moved off the prior's mean


@pytest.mark.parametrize("policy, latch, pause, pace", [("belief_mpc", True, 2.5, "joint"),
                                                        ("point_estimate", False, 0.0, "gap")])
def test_summary_records_the_settings_that_ran_with_the_policys_defaults_resolved(policy, latch, pause, pace):
    """summary.json's "robot" holds the resolved RobotConfig, so a run says which defaults it ran with (the
    scenario leaves stop_latch, stop_pause_s and pace_model to the policy: None / "auto")."""
    s = load(default_scenario_path()).replace("", duration_s=1.0).replace("robot", policy=policy, particles=100)
    robot = summarise(run_episode(s))["robot"]
    assert (robot["policy"], robot["stop_latch"], robot["stop_pause_s"], robot["pace_model"]) == \
        (policy, latch, pause, pace)
    ours = policy == "belief_mpc"     # 0.4.3: the push price and the volume scale; 0.4.4: the lip held; 0.4.5: expect_stop
    assert (robot["push_weight"], robot["adapt_volume"], robot["hold_lip"], robot["hold_pour_tilt"],
            robot["expect_stop"]) == ((4e-3, True, True, False, 0.9) if ours else (0.0, False, False, False, 0.0))
    assert robot["particles"] == 100 and json.dumps(robot)            # JSON as it is written


def test_oracle_is_ours_told_what_the_person_wants_the_scale_to_show():
    """The oracle's prior is +-0.2 % around target - reading bias, whatever the scenario's prior says, with
    ours' defaults; ours keeps the scenario's prior (mutations caught: the bias added instead of taken off,
    the band applied to every policy, the oracle left with the baseline defaults)."""
    s = (load(default_scenario_path()).replace("", duration_s=1.0)
         .replace("person", target_g=210.0, scale_bias_g=4.0).replace("robot", particles=100))
    oracle = summarise(run_episode(s.replace("robot", policy="oracle")))
    assert oracle["robot"]["prior_min_g"] == pytest.approx(206.0 * 0.998)
    assert oracle["robot"]["prior_max_g"] == pytest.approx(206.0 * 1.002)
    assert (oracle["robot"]["stop_latch"], oracle["robot"]["pace_model"]) == (True, "joint")
    assert oracle["belief"]["final_mean_g"] == pytest.approx(206.0, abs=0.5)
    ours = summarise(run_episode(s))["robot"]
    assert (ours["prior_min_g"], ours["prior_max_g"]) == (s["robot"]["prior_min_g"], s["robot"]["prior_max_g"])


def test_the_schema_offers_exactly_the_robots_policies():
    """The scenario schema keeps its own list of policies (it must not import the robot stack, which pulls in
    CasADi and Pinocchio): the two lists must stay one (mutation caught: a policy added to one list only, as
    "oracle" had to be added twice)."""
    from scenarios.robot import POLICIES
    from scenarios.schema import SCHEMA

    assert tuple(SCHEMA["robot"]["policy"].choices) == POLICIES
