"""Built-in materials and their flow parameters (SI units).

Each value carries a reason. Liquids use the weir law, granular materials the
Beverloo law with stochastic jamming (see ``sim.flow_laws``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Material:
    """Flow parameters of one material. ``kind`` is 'liquid' or 'granular'."""

    name: str
    kind: str
    density_kg_m3: float            # bulk density for granular material
    discharge_coeff: float = 0.6    # weir C_d (liquids)
    lip_width_m: float = 0.02       # width of the cup's spout (liquids)
    repose_deg: float = 0.0         # angle of repose (granular)
    beverloo_c: float = 0.58        # Beverloo C (granular)
    beverloo_k: float = 1.5         # Beverloo k (granular)
    grain_diameter_m: float = 0.0   # d (granular)
    jam_rate_per_s: float = 0.0     # hazard of a jam when the opening is 3 grains wide
    jam_scale: float = 2.0          # decay of the jam hazard with opening / grain (in grains)
    shake_threshold_mps2: float = 4.0   # cup acceleration amplitude below which shaking does nothing
    shake_rate_per_s: float = 3.0       # un-jam hazard per unit of (a / a_th - 1)
    tap_threshold_mps2: float = 8.0     # peak acceleration a knock must exceed
    tap_probability: float = 0.5        # probability that one knock above threshold un-jams

    @property
    def repose_rad(self) -> float:
        return math.radians(self.repose_deg)

    @property
    def granular(self) -> bool:
        return self.kind == "granular"


# Values and reasons (SI). Densities: handbook values (water 1000, vegetable oil ~920 kg/m^3) and
# bulk densities of loose-poured foods from grain-handling tables (rice 750-900, lentils ~800,
# dried beans ~750, granulated sugar ~850, corn flakes 100-150 kg/m^3). Weir C_d ~0.6 for a sharp
# crest (standard hydraulics); oil's viscosity lowers it at the small heads of a cup lip (0.45 is an
# estimate, not a measurement). Angles of repose: rice 30-35, lentils ~28, beans ~25, sugar ~35,
# flakes ~40 deg (typical published ranges). Beverloo C 0.55-0.65 and k 1.3-3 (Beverloo et al. 1961;
# Nedderman 1992); flakes get the low C and high k of non-spherical particles. Grain sizes are the
# typical smallest dimension. Jam hazards and shake/tap thresholds are this project's modelling choices
# (no source): large or flat grains arch more (beans, flakes), fine sugar hardly ever jams. What counts
# as shaking and as a knock is physics, in sim/agitation.py (with its sources): shaking is a sustained
# oscillation of the cup (its amplitude against ``shake_threshold_mps2``, 1.5-2 m/s^2, i.e. 0.15-0.2 g,
# below the ~1 g at which vibrated silos unjam within a few cycles, because a cup's arch spans only a few
# grains), a knock one short pulse (its peak against ``tap_threshold_mps2``, 2.5 x the shake threshold:
# one pulse must do what many cycles do). A steady push or a slow sway is neither.
BUILTIN: dict[str, Material] = {
    "water": Material(name="water", kind="liquid", density_kg_m3=1000.0, discharge_coeff=0.6, lip_width_m=0.02),
    "oil": Material(name="oil", kind="liquid", density_kg_m3=920.0, discharge_coeff=0.45, lip_width_m=0.02),
    "rice": Material(name="rice", kind="granular", density_kg_m3=850.0, repose_deg=32.0, beverloo_c=0.58,
                     beverloo_k=1.5, grain_diameter_m=0.0025, jam_rate_per_s=0.5, jam_scale=2.0,
                     shake_threshold_mps2=2.0, tap_threshold_mps2=5.0),
    "lentils": Material(name="lentils", kind="granular", density_kg_m3=800.0, repose_deg=28.0, beverloo_c=0.58,
                        beverloo_k=1.5, grain_diameter_m=0.005, jam_rate_per_s=0.4, jam_scale=1.8,
                        shake_threshold_mps2=1.8, tap_threshold_mps2=4.5),
    "beans": Material(name="beans", kind="granular", density_kg_m3=750.0, repose_deg=25.0, beverloo_c=0.58,
                      beverloo_k=1.4, grain_diameter_m=0.009, jam_rate_per_s=0.4, jam_scale=1.5,
                      shake_threshold_mps2=1.6, tap_threshold_mps2=4.0),
    "sugar": Material(name="sugar", kind="granular", density_kg_m3=850.0, repose_deg=35.0, beverloo_c=0.6,
                      beverloo_k=1.5, grain_diameter_m=0.0005, jam_rate_per_s=0.05, jam_scale=3.0,
                      shake_threshold_mps2=2.0, tap_threshold_mps2=5.0),
    "cereal": Material(name="cereal", kind="granular", density_kg_m3=130.0, repose_deg=40.0, beverloo_c=0.5,
                       beverloo_k=2.5, grain_diameter_m=0.004, jam_rate_per_s=1.0, jam_scale=1.0,
                       shake_threshold_mps2=1.5, tap_threshold_mps2=3.5),
}

FIELDS = {f.name: f.type for f in dataclasses.fields(Material)}


def material(name: str, **overrides: float | str) -> Material:
    """A built-in material by name, with any parameter overridden."""
    if name not in BUILTIN:
        raise KeyError(f"unknown material {name!r} (built-ins: {', '.join(sorted(BUILTIN))})")
    return dataclasses.replace(BUILTIN[name], **overrides)
