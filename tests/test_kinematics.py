"""Pinocchio (robot side) and MuJoCo (world) agree on the lip pose and Jacobian: the same URDF."""

from __future__ import annotations

import math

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


def test_mass_matrix_is_whole_and_agrees_with_inverse_dynamics(urdf, layout, rng):
    """M(q) comes back whole, bit-symmetric (Pinocchio's Python crba mirrors its upper triangle; the model no
    longer does), and M(q) a = RNEA(q, 0, a) - RNEA(q, 0, 0), a second algorithm, armature included.
    and the armature adds to the diagonal alone. Catches: a crba that fills the upper triangle only (np.triu of
    it: 1e-1 off), set_armature not reaching the model."""
    import pinocchio as pin

    from control.robot_model import RobotModel, ToolMount

    robot_model = RobotModel(urdf, ToolMount(layout.mount_rotation, layout.cup.lip_in_cup()))   # its own: the
    bare = RobotModel(urdf, ToolMount(layout.mount_rotation, layout.cup.lip_in_cup()))           # fixture is shared
    armature = np.linspace(0.05, 0.3, 7)
    robot_model.set_armature(armature)
    data = robot_model.model.createData()
    for _ in range(50):
        q = robot_model.q_min + (robot_model.q_max - robot_model.q_min) * rng.uniform(0.02, 0.98, 7)
        mass = robot_model.mass_matrix(q)
        assert np.array_equal(mass, mass.T)
        a = rng.normal(size=7)
        zero = np.zeros(7)
        inverse = pin.rnea(robot_model.model, data, q, zero, a) - pin.rnea(robot_model.model, data, q, zero, zero)
        np.testing.assert_allclose(mass @ a, inverse, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(mass - bare.mass_matrix(q), np.diag(armature), atol=1e-12)


def test_kinematics_hands_out_its_arrays_laid_out(robot_model, rng):
    """RobotModel.kinematics builds its Kinematics without the layout checks (Kinematics.laid_out): what it
    hands out must be what the checked constructor makes of Pinocchio's raw outputs (the pose's strided view
    of the rotation, the Jacobian, M(q)), values and memory order (the compiled stages round by the order).
    Catches: the rotation passed as the pose's view, or copied in the other order (np.asfortranarray)."""
    import pinocchio as pin

    from control.robot_model import Kinematics

    q = robot_model.q_min + (robot_model.q_max - robot_model.q_min) * rng.uniform(0.1, 0.9, 7)
    kin = robot_model.kinematics(q, mass=True)
    model, data = robot_model.model, robot_model.data
    pin.computeJointJacobians(model, data, q)      # (the compiled kinematics leaves Pinocchio's data as it was)
    cup = pin.updateFramePlacement(model, data, robot_model.cup_frame).homogeneous
    lip = pin.updateFramePlacement(model, data, robot_model.lip_frame).homogeneous
    jac = pin.getFrameJacobian(model, data, robot_model.lip_frame, pin.LOCAL_WORLD_ALIGNED)
    checked = Kinematics(lip[:3, 3], cup[:3, :3], cup[:3, 3], jac, robot_model.mass_matrix(q))
    for name in ("lip_pos", "cup_rot", "sensor_pos", "jacobian", "mass"):
        got, want = getattr(kin, name), getattr(checked, name)
        assert np.array_equal(got, want), name
        assert (got.flags.c_contiguous, got.flags.f_contiguous, got.strides) == (want.flags.c_contiguous,
                                                                                  want.flags.f_contiguous,
                                                                                  want.strides), name
    assert robot_model.kinematics(q).mass is None
    robot_model._contiguous = False            # a build handing out other layouts: the checked constructor
    try:
        slow = robot_model.kinematics(q, mass=True)
    finally:
        robot_model._contiguous = True
    for name in ("lip_pos", "cup_rot", "sensor_pos", "jacobian", "mass"):
        got, want = getattr(slow, name), getattr(kin, name)
        assert np.array_equal(got, want) and got.flags.c_contiguous == want.flags.c_contiguous, name


def test_tilt_angle_is_numpys_arctan2_to_one_ulp(rng):
    """math.atan2 on the two entries against np.arctan2 (the tilt's former definition) on random rotations'
    entries and the signed zeros: bit for bit where numpy's float64 arctan2 is libm's (AVX2 machines, this
    project's AMD VM: 2.2 M pairs, none differed), within one ulp where numpy dispatches it to SVML (AVX-512).
    Catches a lost sign, swapped arguments, and another formula for the angle (asin of the y entry: equal
    for a unit axis, not on these entries)."""
    from control.robot_model import tilt_angle

    entries = np.vstack([rng.uniform(-1.0, 1.0, (20000, 2)), [[0.0, -0.0], [-0.0, 0.0], [0.0, 0.0], [-0.0, -0.0]]])
    for y, z in entries:
        rot = np.eye(3)
        rot[1, 2], rot[2, 2] = y, z
        got, want = tilt_angle(rot), float(np.arctan2(-rot[:, 2][1], rot[:, 2][2]))
        assert abs(got - want) <= np.spacing(abs(want)) and math.copysign(1.0, got) == math.copysign(1.0, want), (y, z)


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).tobytes()


def test_the_compiled_kinematics_is_pinocchios_bit_for_bit(robot_model, rng):
    """control.compiled_kinematics against Pinocchio's computeJointJacobians + updateFramePlacement +
    getFrameJacobian, every bit (the sign of a zero too), on 3000 configurations: inside the limits, far
    outside them, near zero, on multiples of pi/2 (exact zeros in the rotations). Catches (tried): row 2 of a
    3x3 product summed left to right as rows 0 and 1 are (1-2 ulp apart on most configurations)."""
    assert robot_model.compiled            # this build: the call is used (else the test below is moot)
    draws = [robot_model.q_min + (robot_model.q_max - robot_model.q_min) * rng.uniform(size=7) for _ in range(1000)]
    draws += [rng.uniform(-20.0, 20.0, 7) for _ in range(1000)]
    draws += [rng.normal(scale=1e-9, size=7) for _ in range(500)]
    draws += [rng.integers(-4, 5, 7) * (math.pi / 2) for _ in range(500)]
    for q in draws:
        mine, theirs = robot_model._compiled_poses(q), robot_model._pinocchio_poses(q)
        assert all(_bits(a) == _bits(b) for a, b in zip(mine, theirs)), q


def test_the_robot_model_hands_out_the_same_kinematics_either_way(urdf, layout, robot_model, rng):
    """RobotModel(compiled=False) (Pinocchio's calls) and the compiled default: the same Kinematics, values
    and memory layout, and the same last cup pose (``cup_rotation``, which the trace and the end-of-pour
    check read: Pinocchio's data.oMf is not updated by the compiled call). Catches: cup_rotation left at the
    pose before the last call; the cup's rotation handed out as the pose's strided view."""
    from control.robot_model import RobotModel, ToolMount

    readable = RobotModel(urdf, ToolMount(layout.mount_rotation, layout.cup.lip_in_cup()), compiled=False)
    assert not readable.compiled
    for _ in range(50):
        q = robot_model.q_min + (robot_model.q_max - robot_model.q_min) * rng.uniform(size=7)
        fast, slow = robot_model.kinematics(q, mass=True), readable.kinematics(q, mass=True)
        for name in ("lip_pos", "cup_rot", "sensor_pos", "jacobian", "mass"):
            a, b = getattr(fast, name), getattr(slow, name)
            assert _bits(a) == _bits(b) and a.strides == b.strides, name
        oMf = readable.data.oMf[readable.cup_frame].rotation
        for model in (robot_model, readable):
            rot = model.cup_rotation
            assert _bits(rot) == _bits(oMf) and rot.flags.f_contiguous == oMf.flags.f_contiguous


def test_the_exactness_probe_refuses_a_rounding_pinocchio_does_not_share(urdf, layout):
    """agrees_with_pinocchio is what lets RobotModel use the compiled call: a table a hair off (one placement's
    2.2e-16 entry set to 0, as a build rounding another way would differ) must fail it, and a model that is
    not a serial revolute-z chain gets no call at all. Catches: a probe that always passes."""
    from control.robot_model import RobotModel, ToolMount

    model = RobotModel(urdf, ToolMount(layout.mount_rotation, layout.cup.lip_in_cup()))
    assert model.agrees_with_pinocchio()
    joints = model._tables[0]
    k = np.argwhere((np.abs(joints[:, :, :3]) > 0) & (np.abs(joints[:, :, :3]) < 1e-15))[0]
    joints[tuple(k)] = 0.0
    assert not model.agrees_with_pinocchio()
    model._tables = None
    assert not model.agrees_with_pinocchio()
