"""Cup geometry and the world's truth about where the material is.

``PourState`` is the world's ledger: every gram is in the cup, in flight, in
the bowl or spilled, and the four add up to the initial fill exactly (the
flows only move mass between them).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from sim import flow_laws as fl
from sim.agitation import Agitation
from sim.materials import Material
from sim.tilted_cylinder import head_table


@dataclass(frozen=True)
class CupGeometry:
    """A cylindrical cup with a spout at the pour lip (m, kg)."""

    radius_m: float = 0.045
    height_m: float = 0.11
    empty_mass_kg: float = 0.15
    head_model: str = "exact"       # exact: sim.tilted_cylinder | side_wall: flow_laws.head_over_lip

    @property
    def volume_m3(self) -> float:
        return math.pi * self.radius_m ** 2 * self.height_m

    def lip_in_cup(self) -> np.ndarray:
        """Pour lip in the cup frame (origin at the cup centre, z along the axis, lip towards -y)."""
        return np.array([0.0, -self.radius_m, 0.5 * self.height_m])

    def contents_com_in_cup(self, volume_m3: float) -> np.ndarray:
        """Centre of mass of the contents in the cup frame (upright-cup approximation)."""
        h = float(fl.fill_height(volume_m3, self.radius_m))
        return np.array([0.0, 0.0, -0.5 * self.height_m + 0.5 * h])


@dataclass(frozen=True)
class FlowSample:
    """What the material did during one tick (kg/s, m)."""

    rate_kg_s: float
    head_m: float
    opening_m: float
    jammed: bool
    landing_xy: tuple[float, float]


@dataclass
class PourState:
    """The world's ledger of material (kg) and the granular jam state."""

    initial_kg: float
    cup_kg: float
    bowl_kg: float = 0.0
    spill_kg: float = 0.0
    jammed: bool = False
    flight: deque = field(default_factory=deque)   # (land_tick, mass_kg, lands_in_bowl)
    tick: int = 0
    agitation: Agitation | None = None             # shaking / knock detector (sim.agitation), per material
    jams: int = 0
    unjams: int = 0

    @property
    def flight_kg(self) -> float:
        return float(sum(m for _, m, _ in self.flight))

    def refill(self, fill_kg: float) -> None:
        """Start a new pour: the cup holds ``fill_kg``; the bowl is emptied; in-flight material lands first."""
        self.land_all()
        self.initial_kg = fill_kg
        self.cup_kg = fill_kg
        self.bowl_kg = 0.0
        self.spill_kg = 0.0
        self.jammed = False
        if self.agitation is not None:
            self.agitation.reset()

    def land_all(self) -> None:
        while self.flight:
            self._land(self.flight.popleft())

    def _land(self, item: tuple[int, float, bool]) -> None:
        _, m, in_bowl = item
        if in_bowl:
            self.bowl_kg += m
        else:
            self.spill_kg += m


def flow_rate(material: Material, cup: CupGeometry, cup_kg: float, tilt_rad: float,
              smooth: float = 0.0) -> tuple[float, float, float]:
    """(mass rate kg/s, head m, opening m) of an unjammed stream from the flow laws. The head is the
    side-wall closed form (the robot's model too) or the exact tilted cylinder (``cup.head_model``)."""
    volume = cup_kg / material.density_kg_m3
    if cup.head_model == "exact":
        head = head_table(cup.radius_m, cup.height_m)(volume, tilt_rad, material.repose_rad)
    else:
        head = float(fl.head_over_lip(volume, tilt_rad, cup.radius_m, cup.height_m, material.repose_rad))
    m = material
    rate = float(fl.outflow(head, m.granular, m.density_kg_m3, m.discharge_coeff, m.lip_width_m, m.beverloo_c,
                            m.beverloo_k, m.grain_diameter_m, smooth))
    return rate, head, max(head, 0.0)


def step_pour(state: PourState, material: Material, cup: CupGeometry, tilt_rad: float, dt: float,
              lip_pos: np.ndarray, lip_vel: np.ndarray, pour_dir_xy: np.ndarray, cup_accel: np.ndarray,
              bowl_center_xy: np.ndarray, bowl_radius_m: float, bowl_rim_z: float,
              rng: np.random.Generator) -> FlowSample:
    """Advance the material by one tick: outflow, jamming, flight and landing. ``cup_accel`` is the cup's
    acceleration vector (m/s^2, world): shaking and knocks are told apart from it (sim.agitation)."""
    state.tick += 1
    while state.flight and state.flight[0][0] <= state.tick:
        state._land(state.flight.popleft())

    rate, head, opening = flow_rate(material, cup, state.cup_kg, tilt_rad)

    if material.granular:
        if state.agitation is None:
            state.agitation = Agitation(material.shake_threshold_mps2, material.tap_threshold_mps2)
        shake, knock = state.agitation.update(cup_accel, dt)
        if head <= 0.0:
            state.jammed = False            # the material settles when the cup is brought back
        elif state.jammed:
            p = float(fl.unjam_probability_shake(shake, dt, material.shake_threshold_mps2,
                                                 material.shake_rate_per_s))
            if knock > 0.0:
                p = 1.0 - (1.0 - p) * (1.0 - float(fl.unjam_probability_taps(
                    knock, 1.0, material.tap_threshold_mps2, material.tap_probability)))
            if rng.random() < p:
                state.jammed = False
                state.unjams += 1
        elif rate > 0.0:
            hazard = float(fl.jam_rate(opening, material.grain_diameter_m, material.jam_rate_per_s,
                                       material.jam_scale))
            if rng.random() < 1.0 - math.exp(-hazard * dt):
                state.jammed = True
                state.jams += 1
    if state.jammed:
        rate = 0.0

    dm = min(rate * dt, state.cup_kg)
    landing = (float(lip_pos[0]), float(lip_pos[1]))
    if dm > 0.0:
        state.cup_kg -= dm
        fall = max(float(lip_pos[2]) - bowl_rim_z, 0.0)
        t_fall = math.sqrt(2.0 * fall / fl.G)
        v_exit = float(fl.stream_exit_speed(head))
        land = lip_pos[:2] + (pour_dir_xy * v_exit + lip_vel[:2]) * t_fall
        landing = (float(land[0]), float(land[1]))
        in_bowl = float(np.hypot(*(land - bowl_center_xy))) < bowl_radius_m
        state.flight.append((state.tick + max(1, int(round(t_fall / dt))), dm, in_bowl))
    return FlowSample(rate_kg_s=dm / dt, head_m=head, opening_m=opening, jammed=state.jammed,
                      landing_xy=landing)
