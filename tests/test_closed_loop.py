"""The whole loop on the simulated Panda: acceptance figures of the foundation issue and run-time faults."""

from __future__ import annotations

import numpy as np
import pytest

from scenarios.runner import build, run_episode
from scenarios.schema import default_scenario_path, load
from scenarios.summary import summarise


@pytest.fixture(scope="module")
def episodes():
    s = load(default_scenario_path())
    return run_episode(s), run_episode(s, policy="admittance_only")


@pytest.fixture(scope="module")
def default_runs(episodes):
    return tuple(summarise(e) for e in episodes)


def test_belief_mpc_pours_the_target_and_learns_it(default_runs):
    ours, _ = default_runs
    assert ours["rel_error"] <= 0.05
    assert ours["interaction_s"] > 0
    assert ours["convergence_s"] is not None
    assert ours["safety"]["joint_limit_hits"] == 0
    assert ours["safety"]["max_ee_speed_mps"] <= 0.25
    assert ours["safety"]["overload_reflexes"] == 0          # a person's pushes never trip the reflex
    assert ours["solver"]["fallbacks"] == 0


def test_admittance_only_finishes_with_more_interaction(default_runs):
    ours, baseline = default_runs
    assert baseline["pours"][0]["finished"]
    assert baseline["interaction_s"] > ours["interaction_s"]


def test_ft_nan_and_spike_never_reach_the_joints():
    s = load(default_scenario_path()).replace("", duration_s=4.0).replace(
        "faults", ft_nan_at_s=[1.0, 1.5], ft_spike_at_s=[2.0, 2.5])
    world, robot, _ = build(s)
    q_ref, dq_ref = world.q, np.zeros(7)
    dq_max = robot.model.dq_max
    for _ in range(4000):
        rd = world.step(q_ref, dq_ref)
        info = robot.tick(rd.t, rd.q, rd.dq, rd.ft, rd.scale_g)
        q_ref, dq_ref = robot.q_ref, info.dq_cmd
        assert np.all(np.isfinite(q_ref)) and np.all(np.isfinite(dq_ref))
        assert np.all(np.abs(dq_ref) <= dq_max)
        assert np.all(np.abs(info.uh) < 0.05)        # a fault sample never turns into a push
    assert robot.wrench_estimator.rejected == 4


def test_no_push_keeps_uh_exactly_zero_while_pouring():
    s = load(default_scenario_path()).replace("", duration_s=12.0).replace("person", model="passive")
    world, robot, _ = build(s)
    q_ref, dq_ref = world.q, np.zeros(7)
    for _ in range(12000):
        rd = world.step(q_ref, dq_ref)
        info = robot.tick(rd.t, rd.q, rd.dq, rd.ft, rd.scale_g)
        q_ref, dq_ref = robot.q_ref, info.dq_cmd
        assert not np.any(info.uh), f"u_h={info.uh} at t={rd.t:.3f} with nobody touching"
    assert world.pour.bowl_kg > 0.02                 # it did pour meanwhile (the payload changed)


def test_reference_twist_has_no_jumps_across_replans(episodes):
    ours, _ = episodes
    ur = np.column_stack([ours.trace.column(f"ur_{a}") for a in ("vx", "vy", "vz", "wx", "wy", "wz")])
    steps = np.abs(np.diff(ur, axis=0))
    cfg = ours.robot.cfg
    dt = ours.world.dt
    assert np.max(steps[:, :3]) <= cfg.slew_lin * dt + 1e-12
    assert np.max(steps[:, 3:]) <= cfg.slew_rot * dt + 1e-12
    assert ours.robot.counters.replans > 100          # it did replan, many times


def test_the_world_takes_one_step_per_robot_tick(episodes):
    """The runner steps its world right after each command (SimIO.advance) and never after a pour's last
    tick: the world's step count is the trace's tick count. The default run's pour ends by the robot's own
    finish (the guard's first half); tests/test_replay.py's pours end at their time limit (its second).
    Mutation caught: advance() after a finished pour's last tick (one step too many)."""
    ours = episodes[0]
    assert ours.pours[0].finished
    for e in episodes:
        assert e.world.tick == e.trace.n


def test_mass_is_conserved_in_the_full_loop(episodes):
    for e in episodes:
        p = e.world.pour
        assert abs(p.cup_kg + p.flight_kg + p.bowl_kg + p.spill_kg - p.initial_kg) <= 1e-9 * p.initial_kg


def test_passive_person_narrow_prior_pours_within_two_percent():
    from scenarios.schema import shipped_scenarios

    path = next(p for p in shipped_scenarios() if p.name == "rice_passive_narrow_prior.toml")
    out = summarise(run_episode(load(path)))
    assert out["interaction_s"] == 0.0
    assert out["rel_error"] <= 0.02, out["poured_g"]
    assert out["pours"][0]["finished"]


def test_robot_learns_to_shake_from_a_person_who_shakes():
    """Shipped scenario: the robot's prior favours tapping and taps do not free this rice. Until the person
    first shakes a stall the robot taps; on a later stall the robot shakes before the person does."""
    from pathlib import Path

    res = run_episode(load(Path(__file__).resolve().parents[1] / "scenarios" / "rice_shaker_person.toml"))
    stalls = [e for e in res.extra["stalls"] if e.robot_first_s is None or e.robot_first_s > 0.05]
    shown = next(i for i, e in enumerate(stalls) if e.person_shake_s is not None)   # the person's first shake
    assert all(e.robot_first in ("tap", None) for e in stalls[:shown + 1])       # until then: the robot's prior
    first = stalls[shown]
    assert first.robot_first == "tap" and first.person_shake_s < first.end_s - first.start_s
    later = stalls[shown + 1:]
    assert any(e.robot_before_person for e in later)                              # learnt: it shakes first
    assert all(e.robot_first != "tap" for e in later)
    assert abs(summarise(res)["rel_error"]) <= 0.05


def test_ft_sensor_reads_the_removed_weight_while_uh_stays_zero():
    """Push-free pour of about 300 g: the wrist sensor's force (bias removed, world frame, averaged at
    rest before and after) changes by the weight of what left the cup, to 1 %, while the admittance
    output stays exactly zero throughout."""
    from sim.flow_laws import G

    s = (load(default_scenario_path()).replace("", duration_s=40.0).replace("person", model="passive")
         .replace("robot", prior_min_g=295.0, prior_max_g=305.0))
    world, robot, _ = build(s)
    site = world.model.site("ft_sensor").id

    def vertical_force(rd) -> float:
        return float((world.data.site_xmat[site].reshape(3, 3) @ (rd.ft[:3] - world.ft_bias[:3]))[2])

    q_ref, dq_ref, tau_ff = world.q, np.zeros(7), np.zeros(7)
    before = [vertical_force(world.step(q_ref, dq_ref, tau_ff)) for _ in range(1000)][-600:]  # at rest
    cup0 = world.pour.cup_kg
    after, finished_at = [], None
    for _ in range(40000):
        rd = world.step(q_ref, dq_ref, tau_ff)
        info = robot.tick(rd.t, rd.q, rd.dq, rd.ft, rd.scale_g)
        q_ref, dq_ref, tau_ff = robot.q_ref, info.dq_cmd, info.tau_ff
        assert not np.any(info.uh)
        if finished_at is None and robot.pour_finished(rd.t, 1.5):
            finished_at = rd.t
        if finished_at is not None and rd.t > finished_at + 0.9:
            assert np.linalg.norm(rd.dq) < 0.02           # resting upright
            after.append(vertical_force(rd))
            if len(after) == 600:
                break
    world.pour.land_all()
    removed_n = (cup0 - world.pour.cup_kg) * G
    assert removed_n > 0.28 * G and len(after) == 600    # about 300 g left the cup
    change = np.mean(before) - np.mean(after)
    assert abs(change - removed_n) <= 0.01 * removed_n, (change, removed_n)


def test_free_motion_twist_tracking_is_reported_and_tight(default_runs):
    """Measured on MuJoCo joint velocities: the servo realises the QP's twist to within 10 % RMS."""
    tr = default_runs[0]["tracking_free_motion"]
    assert tr["ticks"] > 5000
    assert tr["servo_lin_rms"] < 0.1 * tr["cmd_lin_rms"] and tr["servo_ang_rms"] < 0.1 * tr["cmd_ang_rms"]
    assert tr["qp_ang_rms"] < 0.1 * tr["cmd_ang_rms"]
