"""Pinocchio (robot side) and MuJoCo (world) agree on the lip pose and Jacobian: the same URDF."""

from __future__ import annotations

import mujoco
import numpy as np

from control.robot_model import tilt_angle
from sim.scene import build_model
from sim.world import cup_tilt


def test_pose_and_jacobian_agree_on_random_configurations(urdf, layout, robot_model, rng):
    model = build_model(urdf, layout)
    data = mujoco.MjData(model)
    lip = model.site("cup_lip").id
    center = model.site("cup_center").id
    for _ in range(25):
        q = robot_model.q_min + (robot_model.q_max - robot_model.q_min) * rng.uniform(0.05, 0.95, 7)
        data.qpos[:7] = q
        mujoco.mj_forward(model, data)
        kin = robot_model.kinematics(q)
        jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jp, jr, lip)
        np.testing.assert_allclose(kin.lip_pos, data.site_xpos[lip], atol=1e-6)
        np.testing.assert_allclose(kin.cup_rot, data.site_xmat[center].reshape(3, 3), atol=1e-6)
        np.testing.assert_allclose(kin.jacobian, np.vstack([jp, jr]), atol=1e-6)
        assert abs(tilt_angle(kin.cup_rot) - cup_tilt(data.site_xmat[center].reshape(3, 3))) < 1e-9


def test_jacobian_matches_finite_differences(robot_model, rng):
    q = robot_model.q_min + (robot_model.q_max - robot_model.q_min) * rng.uniform(0.2, 0.8, 7)
    kin = robot_model.kinematics(q)
    eps = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = eps
        plus, minus = robot_model.kinematics(q + dq), robot_model.kinematics(q - dq)
        np.testing.assert_allclose((plus.lip_pos - minus.lip_pos) / (2 * eps), kin.jacobian[:3, j], atol=1e-6)
        # Angular column: the rotation change R+ R-^T is a small rotation about J_w dq.
        drot = plus.cup_rot @ minus.cup_rot.T
        w = np.array([drot[2, 1] - drot[1, 2], drot[0, 2] - drot[2, 0], drot[1, 0] - drot[0, 1]]) / 2
        np.testing.assert_allclose(w / (2 * eps), kin.jacobian[3:, j], atol=1e-6)


def test_home_cup_is_upright_and_lip_faces_the_bowl(robot_model, layout):
    kin = robot_model.kinematics(np.array(layout.home_q))
    np.testing.assert_allclose(kin.cup_rot[:, 2], [0, 0, 1], atol=2e-3)
    assert kin.lip_pos[1] < kin.sensor_pos[1]        # the lip is on the -y side, towards the bowl
