"""The robot reads a push about the hand that holds the cup, at any tilt (scenarios.learn.LearnStage.read_push).

Independent truth: the push is applied where the world applies it (MuJoCo's cup body centre of mass,
``xipos``) and reaches the robot as the same wrench about its lip; the robot's own tick code turns it
into u_h and the classifier's action. Mutation caught: reading the admittance about the lip instead of
the grip (``shift_wrench(..., grip)`` removed) makes the real hand's stop pull at 0.8-1.4 rad read as "more"
with the cup tilting further (+0.06-0.08 rad/s) and fails ``test_a_stop_pull_reads_as_stop_and_tilts_back_at_any_tilt``."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from belief.actions import ClassifierParams, PushClassifier
from control.admittance import shift_wrench
from control.robot_model import tilt_angle
from scenarios import schema
from scenarios.runner import build

PUSHES = {  # the textbook pushes of sim/person.py, at the cup body's centre of mass (world axes)
    "stop": np.array([0.0, 0.0, 14.0, -2.2, 0.0, 0.0]),
    # The stop a realistic hand delivered in population study 0.2.2 (person 46, logged by the world).
    "stop_real": np.array([3.95, 2.88, 28.07, -2.21, 0.22, -0.71]),
    "more": np.array([1.5, -2.0, -1.0, 1.6, 0.0, 0.0]),     # with a few newtons of incidental force
    "less": np.array([-1.5, 2.0, 1.5, -1.6, 0.0, 0.0]),
}


def _tilted(tilt: float, pivot: str = "grip"):
    """World and robot with the arm at ``tilt`` (reached by the robot's own QP tracking a pure tilt)."""
    world, robot, _ = build(schema.load(schema.default_scenario_path()).replace("robot", push_pivot=pivot))
    q = world.q
    for _ in range(20000):
        kin = robot.model.kinematics(q)
        if tilt_angle(kin.cup_rot) >= tilt:
            break
        res = robot.qp.solve(q, kin.jacobian, np.array([0, 0, 0, 0.8, 0, 0.0]), robot.dt, cup_rot=kin.cup_rot)
        q = q + res.dq * robot.dt
    world.data.qpos[world._qadr] = q
    world.data.qvel[:] = 0.0
    mujoco.mj_forward(world.model, world.data)
    return world, robot, robot.model.kinematics(q)


def _read(robot, kin, wrench_at_lip: np.ndarray) -> tuple[list[str], np.ndarray]:
    classifier = PushClassifier(ClassifierParams(), robot.dt)
    robot.admittance.reset()
    actions, uh = [], np.zeros(6)
    for i in range(600):
        uh, uh_grip = robot.learn.read_push(kin, wrench_at_lip)
        ev = classifier.push(uh_grip, robot.admittance.disturbance)
        if ev is not None and i >= 300:
            actions.append(ev.action)
    return actions, uh


@pytest.mark.parametrize("tilt", [0.3, 0.8, 1.2, 1.4])
@pytest.mark.parametrize("push", ["stop", "stop_real"])
@pytest.mark.parametrize("pivot", ["grip", "lip"])
def test_a_stop_pull_reads_as_stop_and_tilts_back_at_any_tilt(tilt, push, pivot):
    world, robot, kin = _tilted(tilt, pivot)
    assert abs(tilt_angle(kin.cup_rot) - tilt) < 0.02
    com = world.data.xipos[world._cup].copy()
    actions, uh = _read(robot, kin, shift_wrench(PUSHES[push], com, kin.lip_pos))
    assert set(actions) == {"stop"}, actions
    assert uh[3] < -0.1 and uh[2] > 0.05            # tilts back and lifts: what the person pulls for


@pytest.mark.parametrize("tilt", [0.3, 0.8, 1.2])
@pytest.mark.parametrize("push", ["more", "less"])
def test_tilt_pushes_read_as_meant_at_any_tilt(tilt, push):
    world, robot, kin = _tilted(tilt)
    com = world.data.xipos[world._cup].copy()
    actions, uh = _read(robot, kin, shift_wrench(PUSHES[push], com, kin.lip_pos))
    assert set(actions) == {push}, actions
    assert np.sign(uh[3]) == (1.0 if push == "more" else -1.0)
