"""Pinocchio model of the Panda arm with the cup tool frames the controller works in.

The model is the example-robot-data Panda with the finger joints locked, so it
has the 7 arm joints only. Two frames are added below ``panda_hand_tcp``:
``cup`` (the F/T sensor and cup mount) and ``cup_lip`` (the pour lip: the
control point, so tilting rotates the cup about its lip and the stream stays
put). Twists and Jacobians are LOCAL_WORLD_ALIGNED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from control import compiled_kinematics
from control.compiled_stages import blas_layout
from control.vec3 import all_finite, all_within

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))


def panda_urdf_path() -> Path:
    """The example-robot-data Panda URDF with primitive collision shapes (no meshes needed)."""
    import example_robot_data

    return Path(example_robot_data.getModelPath("panda_description/urdf/panda_collision.urdf")) \
        / "panda_description/urdf/panda_collision.urdf"


@dataclass(frozen=True)
class ToolMount:
    """Pose of the cup frame in ``panda_hand_tcp`` and of the lip in the cup frame."""

    rotation: np.ndarray          # 3x3, cup axes as columns in the tcp frame
    lip_in_cup: np.ndarray        # (3,)


@dataclass(slots=True)
class Kinematics:
    """Quantities at one configuration (world frame, LOCAL_WORLD_ALIGNED Jacobians). The matrices are held in
    the memory order numpy's matmul hands BLAS for them (compiled_stages.blas_layout: the compiled stages take
    them so, and the same order rounds the same), laid out once here rather than by each stage."""

    lip_pos: np.ndarray
    cup_rot: np.ndarray
    sensor_pos: np.ndarray
    jacobian: np.ndarray          # 6x7 at the lip: [linear; angular]
    mass: np.ndarray | None = None    # M(q), where asked for (``kinematics(q, mass=True)``)

    def __post_init__(self) -> None:
        self.cup_rot = blas_layout(self.cup_rot)      # a pose's view of its rotation is strided
        self.jacobian = blas_layout(self.jacobian)
        if self.mass is not None:
            self.mass = blas_layout(self.mass)

    @classmethod
    def laid_out(cls, lip_pos: np.ndarray, cup_rot: np.ndarray, sensor_pos: np.ndarray, jacobian: np.ndarray,
                 mass: np.ndarray | None) -> "Kinematics":
        """One from arrays already in ``blas_layout`` (RobotModel.kinematics, where its Pinocchio build hands
        out contiguous Jacobians and M(q), the rotation laid out by it), without the checks (~2 us a tick)."""
        kin = cls.__new__(cls)
        kin.lip_pos, kin.cup_rot, kin.sensor_pos, kin.jacobian, kin.mass = lip_pos, cup_rot, sensor_pos, jacobian, mass
        return kin


class RobotModel:
    """Forward kinematics and Jacobians of the arm + cup."""

    def __init__(self, urdf_path: str | Path, mount: ToolMount, compiled: bool | None = None) -> None:
        """``compiled``: the tool frames' poses and the lip Jacobian by one compiled call
        (control.compiled_kinematics) rather than Pinocchio's four; None: where it rounds as this Pinocchio
        build does (``agrees_with_pinocchio``); False: Pinocchio's (the reference)."""
        full = pin.buildModelFromUrdf(str(urdf_path))
        locked = [full.getJointId(n) for n in full.names if "finger" in n]
        self.model = pin.buildReducedModel(full, locked, pin.neutral(full))
        tcp = self.model.frames[self.model.getFrameId("panda_hand_tcp")]
        cup_placement = tcp.placement * pin.SE3(np.asarray(mount.rotation, float), np.zeros(3))
        self.cup_frame = self.model.addFrame(
            pin.Frame("cup", tcp.parentJoint, cup_placement, pin.FrameType.OP_FRAME))
        lip_placement = cup_placement * pin.SE3(np.eye(3), np.asarray(mount.lip_in_cup, float))
        self.lip_frame = self.model.addFrame(
            pin.Frame("cup_lip", tcp.parentJoint, lip_placement, pin.FrameType.OP_FRAME))
        self.data = self.model.createData()
        self.q_min = self.model.lowerPositionLimit.copy()
        self.q_max = self.model.upperPositionLimit.copy()
        self.dq_max = self.model.velocityLimit.copy()
        # Franka Panda datasheet joint acceleration limits (rad/s^2).
        self.ddq_max = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
        self.tau_max = self.model.effortLimit.copy()
        self._contiguous = self._hands_out_contiguous()
        self._tables = self._serial_rz_tables()
        self._cup_pose = pin.updateFramePlacement(self.model, self.data, self.cup_frame).homogeneous
        if compiled and self._tables is None:
            raise ValueError("compiled kinematics: the model is not a serial chain of revolute-z joints")
        self.compiled = self._tables is not None and (self.agrees_with_pinocchio() if compiled is None else compiled)

    def _serial_rz_tables(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The placements ``compiled_kinematics.serial_rz_kinematics`` takes (each joint's in its parent, the
        cup's and the lip's in the last joint's), or None where the model is not what it computes: a serial
        chain of revolute-z joints, both tool frames on the last one."""
        m = self.model
        serial = all(m.parents[i] == i - 1 for i in range(1, m.njoints))
        rz = all(m.joints[i].shortname() == "JointModelRZ" for i in range(1, m.njoints))
        on_last = all(m.frames[f].parentJoint == m.njoints - 1 for f in (self.cup_frame, self.lip_frame))
        if not (serial and rz and on_last and m.nq == m.nv == m.njoints - 1):
            return None

        def table(placement: pin.SE3) -> np.ndarray:
            return np.hstack([placement.rotation, placement.translation[:, None]])

        joints = np.array([table(m.jointPlacements[i]) for i in range(1, m.njoints)])
        frames = np.array([table(m.frames[f].placement) for f in (self.cup_frame, self.lip_frame)])
        return joints, frames

    def agrees_with_pinocchio(self, draws: int = 64) -> bool:
        """Whether the compiled call gives this Pinocchio build's numbers bit for bit, on fixed random
        configurations inside and outside the joint limits (its rounding was read off one build: another
        compiler or SIMD width may sum in another order). Leaves Pinocchio's data at the neutral pose."""
        if self._tables is None:
            return False
        rng = np.random.default_rng(20261224)
        ok = True
        for k in range(draws):
            q = rng.uniform(self.q_min, self.q_max) if k % 2 else rng.uniform(-7.0, 7.0, self.model.nq)
            mine = self._compiled_poses(q)
            theirs = self._pinocchio_poses(q)
            ok &= all(a.shape == b.shape and a.tobytes() == np.ascontiguousarray(b).tobytes()
                      for a, b in zip(mine, theirs))
        self._pinocchio_poses(pin.neutral(self.model))
        return bool(ok)

    def _compiled_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(cup pose, lip pose, cup rotation, lip Jacobian) by the compiled call, in fresh arrays."""
        cup, lip, rot, jac = np.empty((4, 4)), np.empty((4, 4)), np.empty((3, 3)), np.empty((6, 7))
        compiled_kinematics.serial_rz_kinematics(q, self._tables[0], self._tables[1], cup, lip, rot, jac)
        return cup, lip, rot, jac

    def _pinocchio_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The same four by Pinocchio (one pass of computeJointJacobians; only the two tool frames are
        placed, each pose one fresh 4x4 array: ~2 us, a quarter of going through oMf)."""
        pin.computeJointJacobians(self.model, self.data, q)
        cup = pin.updateFramePlacement(self.model, self.data, self.cup_frame).homogeneous
        lip = pin.updateFramePlacement(self.model, self.data, self.lip_frame).homogeneous
        jac = pin.getFrameJacobian(self.model, self.data, self.lip_frame, pin.LOCAL_WORLD_ALIGNED)
        return cup, lip, blas_layout(cup[:3, :3]), jac

    @property
    def cup_rotation(self) -> np.ndarray:
        """The cup frame's rotation at the last ``kinematics`` call (column-ordered, as Pinocchio's
        ``data.oMf[cup_frame].rotation``, which the compiled call leaves as it was)."""
        return np.asfortranarray(self._cup_pose[:3, :3])

    def _hands_out_contiguous(self) -> bool:
        """Whether this Pinocchio build hands out its Jacobians and M(q) as contiguous arrays (eigenpy copies
        each into a fresh array, in one order per build): then ``kinematics`` needs no layout check for them
        (Kinematics.laid_out), only for the rotation it views in a pose."""
        q = pin.neutral(self.model)
        pin.computeJointJacobians(self.model, self.data, q)
        arrays = (pin.getFrameJacobian(self.model, self.data, self.lip_frame, pin.LOCAL_WORLD_ALIGNED),
                  self.mass_matrix(q))
        return all(a.dtype == np.float64 and (a.flags.c_contiguous or a.flags.f_contiguous) for a in arrays)

    def set_armature(self, armature: np.ndarray) -> None:
        """Reflected rotor inertia of each joint (it adds to the mass matrix diagonal)."""
        self.model.armature[:] = armature
        self.data = self.model.createData()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) of the arm, whole: Pinocchio's Python ``crba`` fills the lower triangle from the upper before it
        returns (its binding's crba_proxy has since 2016: the C++ crba fills the upper only), so there is
        nothing left to mirror here (tests/test_kinematics.py checks the symmetry bit for bit)."""
        return pin.crba(self.model, self.data, q)

    def feedforward_torque(self, q: np.ndarray, ddq: np.ndarray, payload_kg: float = 0.0) -> np.ndarray:
        """M(q) ddq of the arm (gravity is compensated elsewhere), clamped to the joint torque limits; never a
        NaN (a joint whose torque is NaN gets no feed-forward)."""
        tau = np.clip(self.mass_matrix(q) @ ddq, -self.tau_max, self.tau_max)
        return np.where(np.isnan(tau), 0.0, tau)

    @property
    def nv(self) -> int:
        return self.model.nv

    def sensed_kinematics(self, q: np.ndarray, dq: np.ndarray, dq_bound: float) -> Kinematics | None:
        """``kinematics(q, mass=True)`` of a joint reading, or None, with nothing changed, where the reading is
        not plausible: a q not finite, a dq not finite or past ``dq_bound`` in magnitude (the sense stage's
        check; in the compiled call where ``compiled``, else control.vec3's)."""
        if not self.compiled:
            if not (all_finite(q) and all_within(dq, dq_bound)):
                return None
            return self.kinematics(q, mass=True)
        cup, lip, rot, jac = np.empty((4, 4)), np.empty((4, 4)), np.empty((3, 3)), np.empty((6, 7))
        if not compiled_kinematics.checked_serial_rz_kinematics(q, dq, dq_bound, self._tables[0], self._tables[1],
                                                                cup, lip, rot, jac):
            return None
        return self._kinematics_of(q, True, cup, lip, rot, jac)

    def kinematics(self, q: np.ndarray, mass: bool = False) -> Kinematics:
        """FK and the lip Jacobian at ``q`` (the compiled call where ``compiled``, else Pinocchio's; the same
        numbers); with ``mass``, M(q) too (``mass_matrix``, the same numbers). Why here: CRBA straight after
        the kinematics finds Pinocchio's model and data in the cache; at the end of the tick it took ~24 us
        of the loop against ~5 us warm (session 20)."""
        cup, lip, rot, jac = self._compiled_poses(q) if self.compiled else self._pinocchio_poses(q)
        return self._kinematics_of(q, mass, cup, lip, rot, jac)

    def _kinematics_of(self, q: np.ndarray, mass: bool, cup: np.ndarray, lip: np.ndarray, rot: np.ndarray,
                       jac: np.ndarray) -> Kinematics:
        """The Kinematics of the poses just computed at ``q`` (the cup's pose kept for ``cup_rotation``)."""
        self._cup_pose = cup
        mass_q = self.mass_matrix(q) if mass else None
        if self._contiguous:
            return Kinematics.laid_out(lip[:3, 3], rot, cup[:3, 3], jac, mass_q)
        return Kinematics(lip_pos=lip[:3, 3], cup_rot=rot, sensor_pos=cup[:3, 3], jacobian=jac, mass=mass_q)


def tilt_angle(cup_rot: np.ndarray) -> float:
    """Signed tilt (rad) of the cup axis about world x; positive tips the lip (-y side) down. (math.atan2 is
    libm's atan2, as np.arctan2 is for float64: the same number, in a fifth of the time on two scalars.)"""
    return math.atan2(-cup_rot[1, 2], cup_rot[2, 2])
