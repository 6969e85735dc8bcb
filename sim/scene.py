"""MuJoCo scene: the example-robot-data Panda URDF plus cup, F/T sensor, table, scale and bowl.

The arm comes from the very URDF file Pinocchio loads (visual meshes dropped,
fixed links kept as bodies so the hand TCP frame exists, finger joints welded),
so both models share kinematics. The cup hangs below ``panda_hand_tcp``; a
force/torque sensor sits at the cup mount, so the person's push and the cup's
load are both measured there.

Joint execution: each arm joint has a position servo (kp), a velocity servo
(kv) and a torque input; the robot sends ``q_ref`` (integrated QP velocity),
``dq_ref`` and the feed-forward ``tau_ff = M(q) ddq_ref`` from its own model, so
the joint torque is ``kp (q_ref - q) + kv (dq_ref - dq) + tau_ff``. Arm links are
gravity-compensated (as the Franka controller does); the cup and contents are
not, so the F/T sensor sees their weight.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from sim.cup import CupGeometry

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
TIMESTEP_S = 0.001                                              # one MuJoCo step = one 1 kHz control tick
KP = (6000.0, 6000.0, 4500.0, 4500.0, 2000.0, 2000.0, 1500.0)  # N m / rad
KV = (300.0, 300.0, 200.0, 200.0, 120.0, 120.0, 100.0)         # N m s / rad
ARMATURE = (0.3, 0.3, 0.3, 0.3, 0.1, 0.1, 0.1)                   # kg m^2, reflected rotor inertia
# Joint brakes (engaged by the robot's overload reflex): Coulomb friction of twice the motor torque limit.
# An assumption (the Panda's brake holding torques are not published); with it a 100 N / 10 N m shove
# moves no joint faster than ~5 % of its velocity limit.
BRAKE_TORQUE_NM = (174.0, 174.0, 174.0, 174.0, 24.0, 24.0, 24.0)


@dataclass(frozen=True)
class SceneLayout:
    """Where things are (world frame, m). The robot side gets the mount from the runner, not from here."""

    home_q: tuple[float, ...] = (0.0, -0.6, 0.0, -2.2, 0.0, 3.17, 0.785)
    # Rotation of the cup frame in the panda_hand_tcp frame: cup z = hand x, cup x = hand z.
    mount_rot: tuple[tuple[float, ...], ...] = ((0.0, 0.0, 1.0), (0.0, -1.0, 0.0), (1.0, 0.0, 0.0))
    table_z: float = 0.45
    scale_height_m: float = 0.03
    bowl_radius_m: float = 0.09
    bowl_height_m: float = 0.07
    bowl_offset_y_m: float = -0.13     # bowl centre relative to the cup centre at home (towards the lip)
    cup: CupGeometry = field(default_factory=CupGeometry)

    @property
    def mount_rotation(self) -> np.ndarray:
        return np.array(self.mount_rot, dtype=float).T   # columns: cup axes in the hand frame


def _urdf_for_mujoco(urdf_path: Path) -> str:
    text = Path(urdf_path).read_text()
    text = re.sub(r"<visual>.*?</visual>", "", text, flags=re.S)
    return re.sub(r"(<robot[^>]*>)", r'\1<mujoco><compiler fusestatic="false" discardvisual="true"/></mujoco>',
                  text, count=1)


def build_spec(urdf_path: str | Path, layout: SceneLayout, home_cup_pos: np.ndarray) -> mujoco.MjSpec:
    """The full scene as an MjSpec (compile it with ``.compile()``)."""
    spec = mujoco.MjSpec.from_string(_urdf_for_mujoco(Path(urdf_path)))
    for joint in list(spec.joints):
        if "finger" in joint.name:
            spec.delete(joint)
    for eq in list(spec.equalities):
        spec.delete(eq)
    spec.option.timestep = TIMESTEP_S
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT

    for body in spec.bodies:
        if body.name.startswith("panda_"):
            body.gravcomp = 1.0
    for name, arm in zip(ARM_JOINTS, ARMATURE):
        spec.joint(name).armature = arm

    cup = layout.cup
    tcp = spec.body("panda_hand_tcp")
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, layout.mount_rotation.flatten())
    cup_body = tcp.add_body(name="cup", pos=[0, 0, 0], quat=quat, mass=cup.empty_mass_kg,
                            ipos=[0, 0, -0.3 * cup.height_m], inertia=[2e-4, 2e-4, 1.5e-4])
    cup_body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[cup.radius_m, 0.5 * cup.height_m, 0],
                      rgba=[0.8, 0.8, 0.9, 0.4], contype=0, conaffinity=0, mass=0)
    cup_body.add_site(name="ft_sensor", pos=[0, 0, 0])
    cup_body.add_site(name="cup_lip", pos=cup.lip_in_cup().tolist())
    cup_body.add_site(name="cup_center", pos=[0, 0, 0])
    contents = cup_body.add_body(name="contents", pos=[0, 0, 0], mass=1e-6, ipos=[0, 0, -0.5 * cup.height_m],
                                 inertia=[1e-8, 1e-8, 1e-8])
    contents.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.01, 0, 0], rgba=[0.9, 0.8, 0.5, 0.0],
                      contype=0, conaffinity=0, mass=0)

    world = spec.worldbody
    bowl_xy = home_cup_pos[:2] + np.array([0.0, layout.bowl_offset_y_m])
    world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[bowl_xy[0], bowl_xy[1], layout.table_z - 0.02],
                   size=[0.3, 0.3, 0.02], rgba=[0.6, 0.45, 0.3, 1])
    scale_top = layout.table_z + layout.scale_height_m
    world.add_geom(name="scale", type=mujoco.mjtGeom.mjGEOM_BOX,
                   pos=[bowl_xy[0], bowl_xy[1], layout.table_z + 0.5 * layout.scale_height_m],
                   size=[0.11, 0.11, 0.5 * layout.scale_height_m], rgba=[0.2, 0.2, 0.2, 1])
    world.add_geom(name="bowl", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                   pos=[bowl_xy[0], bowl_xy[1], scale_top + 0.5 * layout.bowl_height_m],
                   size=[layout.bowl_radius_m, 0.5 * layout.bowl_height_m, 0], rgba=[0.9, 0.9, 0.95, 0.6])
    world.add_site(name="bowl_rim", pos=[bowl_xy[0], bowl_xy[1], scale_top + layout.bowl_height_m])

    spec.add_sensor(name="ft_force", type=mujoco.mjtSensor.mjSENS_FORCE,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft_sensor")
    spec.add_sensor(name="ft_torque", type=mujoco.mjtSensor.mjSENS_TORQUE,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft_sensor")

    # ctrl[0:7] = q_ref (position servos), ctrl[7:14] = dq_ref (velocity servos),
    # ctrl[14:21] = feed-forward joint torque (the robot's M(q) ddq_ref). The joint's total actuator
    # torque is clamped by MuJoCo to the URDF effort limit (87 N m joints 1-4, 12 N m joints 5-7).
    for name, kp in zip(ARM_JOINTS, KP):
        spec.add_actuator(name=f"{name}_pos", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_position(kp=kp)
    for name, kv in zip(ARM_JOINTS, KV):
        spec.add_actuator(name=f"{name}_vel", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_velocity(kv=kv)
    for name in ARM_JOINTS:
        spec.add_actuator(name=f"{name}_ff", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_motor()
    spec.add_key(name="home", qpos=list(layout.home_q),
                 ctrl=list(layout.home_q) + [0.0] * 14)
    return spec


def home_cup_position(urdf_path: str | Path, layout: SceneLayout) -> np.ndarray:
    """Cup centre at the home configuration, from MuJoCo's own kinematics of the bare arm."""
    spec = mujoco.MjSpec.from_string(_urdf_for_mujoco(Path(urdf_path)))
    for joint in list(spec.joints):
        if "finger" in joint.name:
            spec.delete(joint)
    for eq in list(spec.equalities):
        spec.delete(eq)
    model = spec.compile()
    data = mujoco.MjData(model)
    for name, q in zip(ARM_JOINTS, layout.home_q):
        data.qpos[model.joint(name).qposadr[0]] = q
    mujoco.mj_kinematics(model, data)
    return data.xpos[model.body("panda_hand_tcp").id].copy()


def build_model(urdf_path: str | Path, layout: SceneLayout) -> mujoco.MjModel:
    """Compile the scene for a given layout."""
    return build_spec(urdf_path, layout, home_cup_position(urdf_path, layout)).compile()
