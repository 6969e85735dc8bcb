"""The world: MuJoCo arm + cup + material + bowl on a scale + the person's hand.

``World.step`` takes the robot's joint command, lets the person push, steps
MuJoCo one control tick, moves the material, and returns what the robot's
sensors read (joint states, the wrist F/T in its own frame, the scale) next
to the truth (kept for metrics and traces, never handed to the robot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from sim import flow_laws as fl
from sim.cup import FlowSample, PourState, step_pour
from sim.materials import Material
from sim.person import Perception, Person
from sim.scale import Scale, ScaleParams
from sim.scene import ARM_JOINTS, BRAKE_TORQUE_NM, SceneLayout, build_model


@dataclass(frozen=True)
class SensorFaults:
    """Injected F/T faults: a NaN sample or a 1 kN spike at the given times (s)."""

    nan_at_s: tuple[float, ...] = ()
    spike_at_s: tuple[float, ...] = ()
    spike_n: float = 1000.0


@dataclass(frozen=True)
class FTParams:
    bias_n: float = 1.0          # scale of the constant sensor offset (drawn once per run)
    noise_n: float = 0.05
    noise_nm: float = 0.005


@dataclass
class Readout:
    """One tick of sensor readings (robot side) and truth (metrics side)."""

    t: float
    q: np.ndarray
    dq: np.ndarray
    ft: np.ndarray               # [f; tau] in the sensor frame, as the sensor reports it
    scale_g: float
    bowl_g: float
    cup_g: float
    spill_g: float
    tilt: float
    person_wrench: np.ndarray
    flow: FlowSample
    lip_vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    cup_twist: np.ndarray = field(default_factory=lambda: np.zeros(6))   # [v; w] of the cup centre, world axes


def cup_tilt(cup_rot: np.ndarray) -> float:
    """Signed tilt (rad) of the cup axis about world x (positive tips the -y lip down)."""
    return math.atan2(-cup_rot[1, 2], cup_rot[2, 2])


class World:
    """Everything the robot does not own."""

    def __init__(self, urdf_path: str | Path, layout: SceneLayout, material: Material, fill_g: float,
                 person: Person, rng: np.random.Generator, scale: ScaleParams | None = None,
                 ft: FTParams | None = None, faults: SensorFaults | None = None) -> None:
        self.layout = layout
        self.model = build_model(urdf_path, layout)
        self.data = mujoco.MjData(self.model)
        self.material = material
        self.person = person
        self.rng = rng
        self.dt = float(self.model.opt.timestep)
        self.scale = Scale(scale or ScaleParams(), rng)
        self.ft = ft or FTParams()
        self.faults = faults or SensorFaults()
        self.ft_bias = self.ft.bias_n * rng.uniform(-1, 1, 6) * np.array([1, 1, 1, 0.1, 0.1, 0.1])
        m = self.model
        self._qadr = np.array([m.joint(n).qposadr[0] for n in ARM_JOINTS])
        self._vadr = np.array([m.joint(n).dofadr[0] for n in ARM_JOINTS])
        self._cup = m.body("cup").id
        self._contents = m.body("contents").id
        self._lip = m.site("cup_lip").id
        self._center = m.site("cup_center").id
        self._f_adr = m.sensor("ft_force").adr[0]
        self._t_adr = m.sensor("ft_torque").adr[0]
        rim = m.site("bowl_rim").id
        mujoco.mj_resetDataKeyframe(m, self.data, 0)
        mujoco.mj_forward(m, self.data)
        self.bowl_center = self.data.site_xpos[rim][:2].copy()
        self.bowl_rim_z = float(self.data.site_xpos[rim][2])
        self.pour = PourState(initial_kg=fill_g / 1000.0, cup_kg=fill_g / 1000.0)
        self._set_contents()
        mujoco.mj_forward(m, self.data)
        self._prev_center_vel = np.zeros(3)
        self._vel6 = np.zeros(6)
        self._last_flow = FlowSample(0.0, -1.0, 0.0, False, (0.0, 0.0))
        self._tilt = cup_tilt(self.cup_rotation())
        self._ft_noise = np.array([self.ft.noise_n] * 3 + [self.ft.noise_nm] * 3)
        self.t = 0.0
        self._fault_ticks = {round(s / self.dt) for s in self.faults.nan_at_s}
        self._spike_ticks = {round(s / self.dt) for s in self.faults.spike_at_s}
        self.tick = 0
        self.braked = False

    # ------------------------------------------------------------------ state
    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    @property
    def dq(self) -> np.ndarray:
        return self.data.qvel[self._vadr].copy()

    def cup_rotation(self) -> np.ndarray:
        return self.data.site_xmat[self._center].reshape(3, 3).copy()

    def _set_contents(self) -> None:
        """The contents body carries the cup's material: mass and centre of mass follow the fill."""
        cup = self.layout.cup
        kg = max(self.pour.cup_kg, 1e-6)
        volume = self.pour.cup_kg / self.material.density_kg_m3
        self.model.body_mass[self._contents] = kg
        self.model.body_ipos[self._contents] = cup.contents_com_in_cup(volume)
        h = max(float(fl.fill_height(volume, cup.radius_m)), 1e-3)
        i_xx = kg * (3 * cup.radius_m ** 2 + h ** 2) / 12.0
        self.model.body_inertia[self._contents] = [i_xx, i_xx, 0.5 * kg * cup.radius_m ** 2]

    def refill(self, fill_g: float) -> None:
        """Between the pours of a session: the cup is brought back upright to the start pose, at rest, and
        refilled there. Nobody refills a tipped cup held wherever the last pour left it (a refill at the
        last pose spilled the whole next pour when a timed-out pour ended tilted off the bowl)."""
        m, d = self.model, self.data
        d.qpos[self._qadr] = m.key_qpos[0][self._qadr]
        d.qvel[self._vadr] = 0.0
        d.qacc[self._vadr] = 0.0
        d.xfrc_applied[:] = 0.0
        self.pour.refill(fill_g / 1000.0)
        self.scale.reset()
        self._set_contents()
        mujoco.mj_forward(m, d)
        self._prev_center_vel = np.zeros(3)
        self._tilt = cup_tilt(self.cup_rotation())
        self._last_flow = FlowSample(0.0, -1.0, 0.0, False, (0.0, 0.0))   # the person sees an idle cup

    # ------------------------------------------------------------------- step
    def step(self, q_ref: np.ndarray, dq_ref: np.ndarray, tau_ff: np.ndarray | None = None,
             brake: bool = False) -> Readout:
        """One tick. ``brake``: the arm's joint brakes are engaged (the robot's reflex output)."""
        m, d = self.model, self.data
        if brake != self.braked:
            self.braked = brake
            m.dof_frictionloss[self._vadr] = BRAKE_TORQUE_NM if brake else 0.0
        last = self._last_flow                  # the person sees the state the last tick left
        seen = Perception(t=self.t, bowl_g=1000.0 * self.pour.bowl_kg, rate_g_s=1000.0 * last.rate_kg_s,
                          tilt=self._tilt, jammed=last.jammed, head_m=last.head_m)
        wrench = self.person.wrench(seen, self.material.granular)
        d.xfrc_applied[self._cup, :] = wrench
        d.ctrl[:7] = q_ref
        d.ctrl[7:14] = dq_ref
        d.ctrl[14:21] = 0.0 if tau_ff is None else tau_ff
        mujoco.mj_step(m, d)
        self.t += self.dt
        self.tick += 1

        cup_rot = self.cup_rotation()
        tilt = cup_tilt(cup_rot)
        self._tilt = tilt
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, self._center, self._vel6, 0)
        center_vel = self._vel6[3:].copy()
        cup_twist = np.concatenate([center_vel, self._vel6[:3]])
        accel = (center_vel - self._prev_center_vel) / self.dt
        self._prev_center_vel = center_vel
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, self._lip, self._vel6, 0)
        lip_vel = self._vel6[3:].copy()
        lip_pos = d.site_xpos[self._lip].copy()
        pour_dir = np.array([0.0, -1.0])        # the lip faces -y: the stream leaves towards the bowl
        flow = step_pour(self.pour, self.material, self.layout.cup, tilt, self.dt, lip_pos, lip_vel, pour_dir,
                         accel, self.bowl_center, self.layout.bowl_radius_m, self.bowl_rim_z, self.rng)
        self._last_flow = flow
        self._set_contents()

        ft = np.concatenate([d.sensordata[self._f_adr:self._f_adr + 3], d.sensordata[self._t_adr:self._t_adr + 3]])
        ft = ft + self.ft_bias + self.rng.standard_normal(6) * self._ft_noise
        if self.tick in self._fault_ticks:
            ft[:] = np.nan
        if self.tick in self._spike_ticks:
            ft[:3] += self.faults.spike_n
        scale_g = self.scale.read(self.pour.bowl_kg, self.dt)
        return Readout(t=self.t, q=self.q, dq=self.dq, ft=ft, scale_g=scale_g, bowl_g=1000.0 * self.pour.bowl_kg,
                       cup_g=1000.0 * self.pour.cup_kg, spill_g=1000.0 * self.pour.spill_kg,
                       tilt=tilt, person_wrench=wrench, flow=flow, lip_vel=lip_vel, cup_twist=cup_twist)
