"""Exact free surface in a tilted cylindrical cup, including the surface crossing the bottom.

Cup frame: axis z in [0, H], radial coordinate x towards the pour lip (the lip is the point x = r,
z = H). Tilting by theta lowers the lip side; a point's height above the bottom centre is
``h = z cos(theta) - x sin(theta)``. The contents fill everything below a horizontal plane h = s.
For each x the chord of the disk has width ``2 sqrt(r^2 - x^2)`` and the filled part of the axis
is a clipped linear function of x, so the volume below the plane is a closed form in
``G(x) = int_-r^x 2 sqrt(r^2 - u^2) du`` and ``int_-r^x 2 u sqrt(r^2 - u^2) du`` (no approximation).
The plane height for a given volume comes from bisection (the volume grows monotonically with s),
and the head over the lip is ``s - (H cos(theta) - r sin(theta))``.

``flow_laws.head_over_lip`` is the same geometry while the surface meets only the side wall below the
rim; it over-estimates the head once the surface reaches the bottom (low fill, steep tilt). The world
uses ``HeadTable`` (this exact head, tabulated once per cup, bilinear look-up); the robot's model uses
the same geometry through ``planner.cup_model`` (sim/README.md).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

_EPS_COS = 1e-9


def _chord_integrals(x: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """(int_-r^x 2 sqrt(r^2-u^2) du, int_-r^x 2 u sqrt(r^2-u^2) du) for x clipped to [-r, r]."""
    x = np.clip(x, -r, r)
    root = np.sqrt(np.maximum(r * r - x * x, 0.0))
    g0 = x * root + r * r * np.arcsin(x / r) + 0.5 * math.pi * r * r
    g1 = -(2.0 / 3.0) * root ** 3
    return g0, g1


def volume_below(s, theta, r: float, height: float) -> np.ndarray:
    """Volume (m^3) of the cup below the horizontal plane at height ``s`` above the bottom centre,
    for tilt ``theta`` in [0, pi] (arrays broadcast)."""
    s, theta = np.broadcast_arrays(np.asarray(s, float), np.asarray(theta, float))
    c, sn = np.cos(theta), np.sin(theta)
    full = math.pi * r * r * height
    g_r = math.pi * r * r
    out = np.empty(s.shape)
    vertical = np.abs(c) < _EPS_COS
    if np.any(vertical):          # cup on its side: filled where s + x sin(theta) >= 0
        xv = -s[vertical] / np.maximum(sn[vertical], 1e-12)
        out[vertical] = height * (g_r - _chord_integrals(xv, r)[0])
    lean = ~vertical
    if np.any(lean):
        cc, ss, sl = c[lean], sn[lean], s[lean]
        a, b = sl / cc, ss / cc                   # axis filled up to a + b x (before clipping)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_lo = np.where(b != 0, -a / b, np.where(a > 0, -np.inf, np.inf))        # a + b x = 0
            x_hi = np.where(b != 0, (height - a) / b, np.where(a >= height, -np.inf, np.inf))  # = H
        up = b >= 0
        # b >= 0: linear on (x_lo, x_hi), H beyond x_hi. b < 0: linear on (x_hi, x_lo), H before x_hi.
        p0 = np.where(up, x_lo, x_hi)
        p1 = np.where(up, x_hi, x_lo)
        g0a, g1a = _chord_integrals(p0, r)
        g0b, g1b = _chord_integrals(p1, r)
        linear = a * (g0b - g0a) + b * (g1b - g1a)
        beyond = np.where(up, g_r - g0b, g0a)
        clipped = linear + height * beyond             # b == 0 too: the infinite breakpoints clip to +-r
        out[lean] = np.where(cc > 0, clipped, full - clipped)
    return out


def surface_height(volume_m3, theta, r: float, height: float, iterations: int = 60) -> np.ndarray:
    """Height s of the free surface above the bottom centre for ``volume_m3`` at tilt ``theta``
    (|theta| is used: the cup is symmetric about its tilt plane)."""
    volume_m3, theta = np.broadcast_arrays(np.asarray(volume_m3, float), np.abs(np.asarray(theta, float)))
    c, sn = np.cos(theta), np.sin(theta)
    corners = np.stack([z * c - x * sn for z in (0.0, height) for x in (-r, r)])
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    v = np.clip(volume_m3, 0.0, math.pi * r * r * height)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        below = volume_below(mid, theta, r, height) < v
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return 0.5 * (lo + hi)


def exact_head_over_lip(volume_m3, tilt_rad, r: float, height: float, repose_rad: float = 0.0) -> np.ndarray:
    """Signed vertical head (m) of the free surface over the lip, exact for any fill and tilt.

    Above the onset the head is measured in the real cup (nothing holds contents above the rim), so it
    equals ``flow_laws.head_over_lip`` while the surface meets only the side wall below the rim.

    Granular material keeps its surface at the angle of repose: in the frame turned by the repose the
    surface is level, so the geometry is the liquid's at tilt ``tilt - repose``."""
    eff = np.asarray(tilt_rad, float) - repose_rad
    s = surface_height(volume_m3, eff, r, height)
    return s - (height * np.cos(eff) - r * np.sin(eff))


class HeadTable:
    """``exact_head_over_lip`` tabulated on (fill fraction, effective tilt) for one cup; bilinear look-up.

    Effective tilt (tilt minus repose) on [-90, 180] degrees in 0.5 degree steps, fill fraction on
    [0, 1] in 1/200 steps: the look-up is within 0.1 mm of the exact head between 2 % and 95 % full
    (up to 3 mm in the last 0.5 % below the brim; tests/test_tilted_cylinder.py).
    """

    def __init__(self, r: float, height: float, n_fill: int = 201, n_tilt: int = 541) -> None:
        self.r, self.height = r, height
        self.capacity = math.pi * r * r * height
        self.t0, self.t1 = -0.5 * math.pi, math.pi
        self.fill = np.linspace(0.0, 1.0, n_fill)
        self.tilt = np.linspace(self.t0, self.t1, n_tilt)
        f, t = np.meshgrid(self.fill, self.tilt, indexing="ij")
        self.values = exact_head_over_lip(f * self.capacity, t, r, height)
        self._df = 1.0 / (n_fill - 1)
        self._dt = (self.t1 - self.t0) / (n_tilt - 1)

    def __call__(self, volume_m3: float, tilt_rad: float, repose_rad: float = 0.0) -> float:
        eff = min(max(tilt_rad - repose_rad, self.t0), self.t1)
        f = min(max(volume_m3 / self.capacity, 0.0), 1.0)
        u = f / self._df
        w = (eff - self.t0) / self._dt
        i = min(int(u), len(self.fill) - 2)
        j = min(int(w), len(self.tilt) - 2)
        fu, fw = u - i, w - j
        v = self.values
        return float((1 - fu) * ((1 - fw) * v[i, j] + fw * v[i, j + 1]) + fu * ((1 - fw) * v[i + 1, j]
                                                                             + fw * v[i + 1, j + 1]))


@lru_cache(maxsize=8)
def head_table(r: float, height: float) -> HeadTable:
    """One table per cup geometry (about 0.5 s to build; shared by every world with that cup)."""
    return HeadTable(r, height)


def exact_onset(fill_fraction, r: float, height: float, iterations: int = 50) -> np.ndarray:
    """Tilt (rad) at which the contents reach the lip, for fill fractions of the cup volume (liquid; add
    the angle of repose for granular material). Always in [0, pi/2]: on its side the cup's lowest wall
    is level with the lip, so anything flows."""
    v = np.asarray(fill_fraction, float) * math.pi * r * r * height
    lo, hi = np.zeros(v.shape), np.full(v.shape, 0.5 * math.pi)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        flows = exact_head_over_lip(v, mid, r, height) > 0.0
        hi = np.where(flows, mid, hi)
        lo = np.where(flows, lo, mid)
    return 0.5 * (lo + hi)
