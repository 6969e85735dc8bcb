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


# Sources: water density and a sharp-crested weir C_d ~ 0.6 (standard hydraulics);
# rice bulk density 750-900 kg/m^3, repose 30-35 deg, grain ~2-3 mm (grain handling
# tables); Beverloo C 0.55-0.65 and k 1.3-3 (Beverloo 1961, Nedderman 1992);
# dry beans bulk density ~750 kg/m^3, grain ~10 mm, repose ~25 deg.
BUILTIN: dict[str, Material] = {
    "water": Material(name="water", kind="liquid", density_kg_m3=1000.0, discharge_coeff=0.6, lip_width_m=0.02),
    "rice": Material(name="rice", kind="granular", density_kg_m3=850.0, repose_deg=32.0, beverloo_c=0.58,
                     beverloo_k=1.5, grain_diameter_m=0.0025, jam_rate_per_s=0.5, jam_scale=2.0,
                     shake_threshold_mps2=2.0, tap_threshold_mps2=5.0),
    "beans": Material(name="beans", kind="granular", density_kg_m3=750.0, repose_deg=25.0, beverloo_c=0.58,
                      beverloo_k=1.4, grain_diameter_m=0.009, jam_rate_per_s=0.4, jam_scale=1.5,
                      shake_threshold_mps2=1.6, tap_threshold_mps2=4.0),
}

FIELDS = {f.name: f.type for f in dataclasses.fields(Material)}


def material(name: str, **overrides: float | str) -> Material:
    """A built-in material by name, with any parameter overridden."""
    if name not in BUILTIN:
        raise KeyError(f"unknown material {name!r} (built-ins: {', '.join(sorted(BUILTIN))})")
    return dataclasses.replace(BUILTIN[name], **overrides)
