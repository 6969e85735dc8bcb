"""Flow laws of pouring, written once for the world and for the robot's model.

Every function here is pure and stateless and works on plain floats, numpy
arrays and CasADi symbols alike: the math backend is picked from the type of
the first argument, so this module imports neither CasADi nor MuJoCo (the
world passes numbers, the planner passes symbols).

Geometry (cup frame): a cylinder of radius ``R`` and height ``H``; the pour
lip is the rim point on the side the cup tilts towards; ``tilt`` is the
angle (rad) between the cup axis and world up.

Liquid: the free surface is horizontal. While it does not reach the bottom,
the surface meets the cup axis at the fill height ``h_c = V / (pi R^2)`` and
the lip side of the wall at ``h_c + R tan(tilt)``, so the vertical head of
liquid above the lip is ``h = (h_c - H) cos(tilt) + R sin(tilt)`` and the
onset angle is ``atan((H - h_c) / R)``: it grows as the fill drops. The
outflow is weir flow ``Q = (2/3) C_d b sqrt(2 g) h^{3/2}``.

Granular: the free surface stands at the angle of repose ``phi`` against the
horizontal, so the same geometry holds with ``tilt - phi`` in place of
``tilt``. The head over the lip acts as the orifice size ``D`` of a
Beverloo discharge ``W = C rho_b sqrt(g) (D - k d)^{5/2}``.

``smooth`` (m) replaces the hinge ``max(x, 0)`` by the smooth
``(x + sqrt(x^2 + smooth^2)) / 2``; the world uses ``smooth = 0`` (exact),
the planner a small positive value so its NLP is differentiable.
"""

from __future__ import annotations

import math
import sys
from typing import Any

G = 9.81  # m/s^2


class _Numpy:
    """Math backend for floats and numpy arrays."""

    def __init__(self) -> None:
        import numpy as np

        self.sqrt = np.sqrt
        self.sin = np.sin
        self.cos = np.cos
        self.arctan2 = np.arctan2
        self.exp = np.exp
        self.tanh = np.tanh
        self.sinh = np.sinh
        self.asinh = np.arcsinh
        self.fmin = np.minimum
        self.fmax = np.maximum


class _Casadi:
    """Math backend for CasADi symbols (only built when one is passed in)."""

    def __init__(self, ca: Any) -> None:
        self.sqrt = ca.sqrt
        self.sin = ca.sin
        self.cos = ca.cos
        self.arctan2 = ca.atan2
        self.exp = ca.exp
        self.tanh = ca.tanh
        self.sinh = ca.sinh
        self.asinh = ca.asinh
        self.fmin = ca.fmin
        self.fmax = ca.fmax


_NUMPY = _Numpy()
_CASADI: _Casadi | None = None


def backend(x: Any) -> _Numpy | _Casadi:
    """Math backend for ``x``: CasADi if ``x`` is a CasADi object, numpy otherwise."""
    global _CASADI
    if type(x).__module__.startswith("casadi"):
        if _CASADI is None:
            _CASADI = _Casadi(sys.modules["casadi"])
        return _CASADI
    return _NUMPY


def hinge(x: Any, smooth: float = 0.0) -> Any:
    """``max(x, 0)``, or its smooth version of width ``smooth``."""
    ops = backend(x)
    if smooth <= 0.0:
        return ops.fmax(x, 0.0)
    return 0.5 * (x + ops.sqrt(x * x + smooth * smooth))


def fill_height(volume_m3: Any, radius_m: float) -> Any:
    """Height (m) of the contents along the axis of the upright cup."""
    return volume_m3 / (math.pi * radius_m * radius_m)


def head_over_lip(volume_m3: Any, tilt_rad: Any, radius_m: float, height_m: float,
                  repose_rad: float = 0.0) -> Any:
    """Signed vertical head (m) of the free surface above the pour lip.

    Positive means the contents reach over the lip and flow. ``repose_rad``
    is 0 for liquids and the angle of repose for granular material.
    """
    ops = backend(tilt_rad) if not isinstance(tilt_rad, (int, float)) else backend(volume_m3)
    eff = tilt_rad - repose_rad
    h_c = fill_height(volume_m3, radius_m)
    return (h_c - height_m) * ops.cos(eff) + radius_m * ops.sin(eff)


def onset_tilt(volume_m3: Any, radius_m: float, height_m: float, repose_rad: float = 0.0) -> Any:
    """Tilt (rad) at which the head over the lip is zero: flow starts above it; grows as the fill drops."""
    h_c = fill_height(volume_m3, radius_m)
    return repose_rad + backend(h_c).arctan2(height_m - h_c, radius_m + 0.0 * h_c)


def weir_mass_rate(head_m: Any, density_kg_m3: float, discharge_coeff: float, lip_width_m: float,
                   smooth: float = 0.0) -> Any:
    """Liquid outflow (kg/s) over a rectangular lip of width b: rho (2/3) C_d b sqrt(2g) h^1.5."""
    h = hinge(head_m, smooth)
    ops = backend(h)
    root = ops.sqrt(ops.fmax(h, 0.0))          # fmax guards the smooth hinge's rounding below 0
    return density_kg_m3 * (2.0 / 3.0) * discharge_coeff * lip_width_m * math.sqrt(2.0 * G) * h * root


def beverloo_mass_rate(opening_m: Any, bulk_density_kg_m3: float, beverloo_c: float, beverloo_k: float,
                       grain_diameter_m: float, smooth: float = 0.0) -> Any:
    """Granular discharge (kg/s): C rho_b sqrt(g) (D - k d)^{5/2}; zero when D <= k d."""
    free = hinge(opening_m - beverloo_k * grain_diameter_m, smooth)
    ops = backend(free)
    return beverloo_c * bulk_density_kg_m3 * math.sqrt(G) * free * free * ops.sqrt(ops.fmax(free, 0.0))


def outflow(head_m: Any, granular: bool, density_kg_m3: float, discharge_coeff: float, lip_width_m: float,
            beverloo_c: float, beverloo_k: float, grain_diameter_m: float, smooth: float = 0.0) -> Any:
    """Mass outflow (kg/s) of an unjammed stream for a head over the lip: Beverloo with the head as the
    opening for granular material, weir flow for liquids. The world and the robot's model both call this."""
    if granular:
        return beverloo_mass_rate(hinge(head_m, smooth), density_kg_m3, beverloo_c, beverloo_k, grain_diameter_m,
                                  smooth)
    return weir_mass_rate(head_m, density_kg_m3, discharge_coeff, lip_width_m, smooth)


def jam_rate(opening_m: Any, grain_diameter_m: float, jam_rate0_per_s: float, jam_scale: float) -> Any:
    """Hazard (1/s) that a flowing granular stream jams.

    It rises as the free opening shrinks relative to the grain size:
    ``lambda0 * exp(-(D / d - k_open) / jam_scale)``, capped at ``lambda0`` by
    using the hinge of ``D/d`` minus the arch-forming size of 3 grains.
    """
    ops = backend(opening_m)
    rel = hinge(opening_m / grain_diameter_m - 3.0)
    return jam_rate0_per_s * ops.exp(-rel / jam_scale)


def unjam_probability_shake(accel_amplitude_mps2: Any, duration_s: Any, threshold_mps2: float,
                            rate_per_s: float, smooth: float = 0.0) -> Any:
    """Probability that shaking at the given acceleration amplitude for ``duration_s`` un-jams a stream.

    The hazard is ``rate * max(a / a_th - 1, 0)``: shaking below the threshold does nothing.
    """
    ops = backend(accel_amplitude_mps2)
    hazard = rate_per_s * hinge(accel_amplitude_mps2 / threshold_mps2 - 1.0, smooth)
    return 1.0 - ops.exp(-hazard * duration_s)


def unjam_probability_taps(peak_accel_mps2: Any, taps: Any, threshold_mps2: float, p_per_tap: float) -> Any:
    """Probability that ``taps`` knocks with peak acceleration above threshold un-jam a stream."""
    ops = backend(peak_accel_mps2)
    # A smooth step in the peak acceleration (width 10 % of the threshold).
    above = 1.0 / (1.0 + ops.exp(-(peak_accel_mps2 - threshold_mps2) / (0.1 * threshold_mps2)))
    p = p_per_tap * above
    return 1.0 - ops.exp(taps * _log1m(p))


def _log1m(p: Any) -> Any:
    """log(1 - p), generic over backends (p < 1)."""
    ops = backend(p)
    if ops is _NUMPY:
        import numpy as np

        return np.log1p(-p)
    return sys.modules["casadi"].log(1.0 - p)


def stream_exit_speed(head_m: Any, smooth: float = 0.0) -> Any:
    """Horizontal speed (m/s) of the stream leaving the lip: the critical-flow speed sqrt(g h) over a weir."""
    h = hinge(head_m, smooth)
    ops = backend(h)
    return ops.sqrt(G * ops.fmax(h, 0.0))
