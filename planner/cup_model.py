"""The robot's model of its cup's geometry: head over the lip and onset tilt, on floats or CasADi symbols.

``side_wall`` is the closed form of ``sim.flow_laws`` (exact only while the free surface meets the side
wall). ``exact`` is the exact tilted cylinder of ``sim.tilted_cylinder``: for the NLP a cubic B-spline
(CasADi ``interpolant``) of the exact head over (fill fraction, effective tilt) and of the exact onset
over the fill; for floats (the 1 kHz tick) the bilinear table and a linear interpolation of the same
functions. The robot knows its own cup's shape; what it does not know is the material's true parameters.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from sim import flow_laws as fl
from sim.tilted_cylinder import exact_head_over_lip, exact_onset, head_table

_TILT_RANGE = (-0.8, 2.4)   # effective tilt (rad) covered by the spline; inputs are clamped to it


def _symbolic(x: Any) -> bool:
    return type(x).__module__.startswith("casadi")


def interp_float(x: float, xp: list[float], fp: list[float]) -> float:
    """``np.interp(x, xp, fp)`` for one float and increasing knots, in plain Python: the same number, without
    numpy's ~3 us of dispatch on one value (the tick asks once a tick). The steps of numpy's arr_interp: NaN
    stays NaN; the end values outside the knots and at the last one; a knot's own value on a knot; else
    slope * (x - xp[j]) + fp[j] on the bracketing interval, retried from its right end if that is NaN."""
    if x != x:
        return x
    if x > xp[-1]:
        return fp[-1]
    if x < xp[0]:
        return fp[0]
    j = bisect_right(xp, x) - 1              # xp[j] <= x < xp[j + 1]
    if j == len(xp) - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    y = slope * (x - xp[j]) + fp[j]
    if y != y:
        y = slope * (x - xp[j + 1]) + fp[j + 1]
        if y != y and fp[j] == fp[j + 1]:
            y = fp[j]
    return y


class ExactCupModel:
    """Exact head and onset for one cup (radius, height)."""

    def __init__(self, radius_m: float, height_m: float, n_fill: int = 41, n_tilt: int = 81) -> None:
        self.r, self.h = radius_m, height_m
        self.capacity = math.pi * radius_m * radius_m * height_m
        fill = np.linspace(0.0, 1.0, n_fill)
        tilt = np.linspace(*_TILT_RANGE, n_tilt)
        f, t = np.meshgrid(fill, tilt, indexing="ij")
        values = exact_head_over_lip(f * self.capacity, t, radius_m, height_m)
        # Binary search for the knot interval: CasADi's default below 100 knots is a linear scan (~40 steps on
        # the tilt axis); on strictly increasing knots both find the same interval, so the same numbers.
        self._head_spline = ca.interpolant("exact_head", "bspline", [fill, tilt], values.ravel(order="F"),
                                           {"lookup_mode": ["binary", "binary"]})
        self._onset_fill = np.linspace(0.0, 1.0, 201)
        self._onset = exact_onset(self._onset_fill, radius_m, height_m)
        self._onset_array = np.ascontiguousarray(self._onset, dtype=float)
        self._onset_lists = (self._onset_fill.tolist(), self._onset_array.tolist())   # interp_float's
        self._onset_spline = ca.interpolant("exact_onset", "bspline", [self._onset_fill], self._onset)
        self._table = head_table(radius_m, height_m)

    def head(self, volume_m3: Any, eff_tilt: Any) -> Any:
        """Signed head (m) over the lip at effective tilt (tilt minus repose)."""
        if _symbolic(volume_m3) or _symbolic(eff_tilt):
            f = ca.fmin(ca.fmax(volume_m3 / self.capacity, 0.0), 1.0)
            t = ca.fmin(ca.fmax(eff_tilt, _TILT_RANGE[0]), _TILT_RANGE[1])
            return self._head_spline(ca.vertcat(f, t))
        return self._table(float(volume_m3), float(eff_tilt))

    def onset(self, volume_m3: Any) -> Any:
        """Effective onset tilt (rad) for the contents' volume."""
        if _symbolic(volume_m3):
            return self._onset_spline(ca.fmin(ca.fmax(volume_m3 / self.capacity, 0.0), 1.0))
        return self.onset_float(float(volume_m3))

    @property
    def onset_knots(self) -> tuple[np.ndarray, np.ndarray]:
        """The onset table ``onset_float`` interpolates: fill share (0-1) and onset tilt (rad), float arrays."""
        return self._onset_fill, self._onset_array

    def onset_float(self, volume_m3: float) -> float:
        """``onset`` for a float volume (m^3)."""
        return interp_float(volume_m3 / self.capacity, *self._onset_lists)


@lru_cache(maxsize=8)
def exact_cup_model(radius_m: float, height_m: float) -> ExactCupModel:
    return ExactCupModel(radius_m, height_m)


def head_over_lip(head_model: str, volume_m3: Any, tilt: Any, radius_m: float, height_m: float,
                  repose_rad: float) -> Any:
    if head_model == "exact":
        return exact_cup_model(radius_m, height_m).head(volume_m3, tilt - repose_rad)
    return fl.head_over_lip(volume_m3, tilt, radius_m, height_m, repose_rad)


def onset_tilt(head_model: str, volume_m3: Any, radius_m: float, height_m: float, repose_rad: float) -> Any:
    if head_model == "exact":
        return repose_rad + exact_cup_model(radius_m, height_m).onset(volume_m3)
    return fl.onset_tilt(volume_m3, radius_m, height_m, repose_rad)
