"""The robot's pour model on floats as compiled code (numba): ``planner.pour_model.mass_rate`` for the tick.

The 1 kHz tick asks the nominal law for the stream a few times a tick (the scale's observer, the volume
scale's 21 grid values every 20 ms), each a chain of small Python calls (the exact cup's head table, the
hinge, Beverloo's or the weir's law: ~10 us). This is their compiled twin for the exact head model, the same
operations in the same order (Python's min/max, numpy's maximum, IEEE square roots), equal bit for bit
(tests/test_compiled_flow.py); the readable definitions stay in sim/flow_laws.py, sim/tilted_cylinder.py and
planner/pour_model.py, and the NLP's symbolic path never comes here. One file, no calls into other files'
compiled functions (numba's disk cache checks only the file a function is defined in).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from planner import cup_model
from sim import flow_laws as fl


@njit(cache=True)
def _py_clamp(x, lo, hi) -> float:
    """Python's min(max(x, lo), hi): max keeps x unless lo > x, min keeps that unless hi < it."""
    m = lo if lo > x else x
    return hi if hi < m else m


@njit(cache=True)
def _maximum0(x) -> float:
    """numpy's maximum(x, 0.0) on a float: a NaN passes through, and a tie gives the second operand
    (np.maximum(-0.0, 0.0) is +0.0 on numpy 2.4)."""
    return x if (x > 0.0 or x != x) else 0.0


@njit(cache=True)
def _hinge(x, smooth) -> float:
    if smooth <= 0.0:
        return _maximum0(x)
    return 0.5 * (x + math.sqrt(x * x + smooth * smooth))


@njit(cache=True)
def _table_head(values, t0, t1, capacity, d_fill, d_tilt, volume, eff_tilt) -> float:
    """sim.tilted_cylinder.HeadTable.__call__ (repose 0: the caller passes the effective tilt)."""
    eff = _py_clamp(eff_tilt, t0, t1)               # HeadTable's tilt - repose with repose 0 (x - 0.0 is x)
    f = _py_clamp(volume / capacity, 0.0, 1.0)
    u = f / d_fill
    w = (eff - t0) / d_tilt
    i = min(int(u), values.shape[0] - 2)
    j = min(int(w), values.shape[1] - 2)
    fu, fw = u - i, w - j
    return ((1 - fu) * ((1 - fw) * values[i, j] + fw * values[i, j + 1])
            + fu * ((1 - fw) * values[i + 1, j] + fw * values[i + 1, j + 1]))


@njit(cache=True)
def mass_rate_exact(values, t0, t1, capacity, d_fill, d_tilt, density, repose, granular, discharge_coeff,
                    lip_width, beverloo_c, beverloo_k, grain_d, g, cup_kg, tilt, smooth, gain) -> float:
    """``pour_model.mass_rate`` with the exact head model, on floats (kg/s)."""
    head = _table_head(values, t0, t1, capacity, d_fill, d_tilt, cup_kg / density, tilt - repose)
    if granular:                                   # fl.beverloo_mass_rate(fl.hinge(head), ...)
        free = _hinge(_hinge(head, smooth) - beverloo_k * grain_d, smooth)
        out = beverloo_c * density * math.sqrt(g) * free * free * math.sqrt(_maximum0(free))
    else:                                          # fl.weir_mass_rate
        h = _hinge(head, smooth)
        root = math.sqrt(_maximum0(h))
        out = density * (2.0 / 3.0) * discharge_coeff * lip_width * math.sqrt(2.0 * g) * h * root
    return gain * out


class FloatPourModel:
    """One pour model's compiled float law: the exact cup's head table and the material's constants bound
    once. Only for ``head_model = "exact"`` (``supports``); the side-wall closed form stays Python."""

    def __init__(self, p) -> None:
        table = cup_model.exact_cup_model(p.cup_radius_m, p.cup_height_m)._table
        self._args = (np.ascontiguousarray(table.values, float), float(table.t0), float(table.t1),
                      float(table.capacity), float(table._df), float(table._dt), float(p.density_kg_m3),
                      float(p.repose_rad), bool(p.granular), float(p.discharge_coeff), float(p.lip_width_m),
                      float(p.beverloo_c), float(p.beverloo_k), float(p.grain_diameter_m), float(fl.G))
        self.smooth = float(p.smooth_m)

    @property
    def args(self) -> tuple:
        """``mass_rate_exact``'s arguments before the contents, the tilt, the smoothing and the gain."""
        return self._args

    @staticmethod
    def supports(p) -> bool:
        return p.head_model == "exact"

    def mass_rate(self, cup_kg: float, tilt: float, smooth: float | None = None, gain: float = 1.0) -> float | None:
        """The law's stream (kg/s); None for a non-finite mass or tilt (the caller's reference path then does
        what it does with them: the head table's int() of a NaN raises there)."""
        if not (math.isfinite(cup_kg) and math.isfinite(tilt)):
            return None
        return mass_rate_exact(*self._args, float(cup_kg), float(tilt), self.smooth if smooth is None else
                               float(smooth), float(gain))
