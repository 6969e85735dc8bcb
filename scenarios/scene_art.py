"""What the physics model does not draw: the stream, the bowl's contents and the cup's, as scene geoms.

The world models the pour with flow laws, not particles, so the renderer (``pour render``) and the live
viewer (``pour view``) draw the material themselves from the state: the stream as a capsule from the lip
straight down to the bowl's contents (its width grows with the outflow), the bowl's contents as a cylinder
whose height is their bulk volume over the bowl's floor area, the cup's as a cylinder along the cup's axis
(the upright fill height; the free surface of a tilted cup is not drawn level). Drawing only: nothing here
feeds back into a run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from sim.materials import material
from sim.scene import SceneLayout

# Display colours (RGBA) of the built-in materials; anything else is drawn grey.
MATERIAL_RGBA = {
    "rice": (0.96, 0.94, 0.86, 1.0), "beans": (0.45, 0.20, 0.12, 1.0), "water": (0.30, 0.55, 0.95, 0.55),
    "oil": (0.90, 0.75, 0.20, 0.7), "lentils": (0.80, 0.50, 0.20, 1.0), "sugar": (1.0, 1.0, 1.0, 1.0),
    "cereal": (0.85, 0.65, 0.30, 1.0),
}
MIN_STREAM_G_S = 0.5          # slower outflow is not drawn (a few grains)


@dataclass(frozen=True)
class PourArt:
    """Where and how to draw the material of one scene."""

    rgba: tuple[float, float, float, float]
    density_kg_m3: float
    bowl_xy: tuple[float, float]
    bowl_floor_z: float
    bowl_radius_m: float
    cup_radius_m: float
    cup_height_m: float

    @classmethod
    def for_scene(cls, material_name: str, layout: SceneLayout, bowl_xy, density_kg_m3: float | None = None
                  ) -> "PourArt":
        density = density_kg_m3 or material(material_name).density_kg_m3
        return cls(rgba=MATERIAL_RGBA.get(material_name, (0.6, 0.6, 0.6, 1.0)), density_kg_m3=density,
                   bowl_xy=(float(bowl_xy[0]), float(bowl_xy[1])),
                   bowl_floor_z=layout.table_z + layout.scale_height_m + 0.004,
                   bowl_radius_m=layout.bowl_radius_m, cup_radius_m=layout.cup.radius_m,
                   cup_height_m=layout.cup.height_m)

    def bowl_level_z(self, bowl_g: float) -> float:
        """Height of the bowl contents' surface (m, world)."""
        r = 0.95 * self.bowl_radius_m
        return self.bowl_floor_z + bowl_g / 1000.0 / self.density_kg_m3 / (math.pi * r * r)


def _next_geom(scn: mujoco.MjvScene):
    if scn.ngeom >= scn.maxgeom:
        return None
    g = scn.geoms[scn.ngeom]
    scn.ngeom += 1
    return g


def add_pour_geoms(scn: mujoco.MjvScene, art: PourArt, lip_pos: np.ndarray, cup_center: np.ndarray,
                   cup_rot: np.ndarray, bowl_g: float, cup_g: float, stream_g_s: float) -> int:
    """Append the stream, the bowl's contents and the cup's contents to ``scn``; returns geoms added."""
    added = 0
    rgba = np.array(art.rgba, dtype=np.float32)
    level = art.bowl_level_z(max(bowl_g, 0.0))
    if bowl_g > 0.5 and (g := _next_geom(scn)) is not None:
        r = 0.95 * art.bowl_radius_m
        half = max(0.5 * (level - art.bowl_floor_z), 2e-4)
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CYLINDER, np.array([r, half, 0.0]),
                            np.array([art.bowl_xy[0], art.bowl_xy[1], art.bowl_floor_z + half]),
                            np.eye(3).flatten(), rgba)
        added += 1
    if cup_g > 0.5 and (g := _next_geom(scn)) is not None:
        r = 0.92 * art.cup_radius_m
        h = min(cup_g / 1000.0 / art.density_kg_m3 / (math.pi * art.cup_radius_m ** 2), art.cup_height_m)
        centre = cup_center + cup_rot @ np.array([0.0, 0.0, -0.5 * art.cup_height_m + 0.5 * h])
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CYLINDER, np.array([r, max(0.5 * h, 2e-4), 0.0]), centre,
                            np.asarray(cup_rot, float).flatten(), rgba)
        added += 1
    if stream_g_s > MIN_STREAM_G_S and (g := _next_geom(scn)) is not None:
        width = float(np.clip(0.003 * math.sqrt(stream_g_s / 10.0), 0.002, 0.008))
        top = np.asarray(lip_pos, float)
        bottom = np.array([top[0], top[1], min(top[2] - 0.005, max(level, art.bowl_floor_z))])
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).flatten(),
                            rgba)
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, width, top, bottom)
        added += 1
    return added
