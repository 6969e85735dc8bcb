"""Exact tilted-cylinder geometry against independent numerical integration, and its table."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim import flow_laws as fl
from sim.tilted_cylinder import exact_head_over_lip, head_table, surface_height, volume_below

R, H = 0.045, 0.11
CAPACITY = math.pi * R * R * H


def _voxel_volume(s: float, theta: float, n: int = 160) -> float:
    """Midpoint voxel count of the cup below the plane: an independent truth (error ~1e-6 m^3)."""
    x = (np.arange(n) + 0.5) / n * 2 * R - R
    z = (np.arange(n) + 0.5) / n * H
    xx, yy, zz = np.meshgrid(x, x, z, indexing="ij")
    inside = (xx ** 2 + yy ** 2 <= R * R) & (zz * math.cos(theta) - xx * math.sin(theta) <= s)
    return float(inside.sum()) * (2 * R / n) ** 2 * (H / n)


@pytest.mark.parametrize("theta", [0.0, 0.4, 1.1, math.pi / 2, 2.0, 2.9])
def test_volume_below_a_plane_matches_voxel_integration(theta):
    for s in (-0.04, -0.01, 0.0, 0.02, 0.06, 0.1):
        assert float(volume_below(s, theta, R, H)) == pytest.approx(_voxel_volume(s, theta), abs=4e-6)


def test_surface_height_inverts_the_volume():
    rng = np.random.default_rng(0)
    v = rng.uniform(0, CAPACITY, 200)
    th = rng.uniform(0, math.pi, 200)
    np.testing.assert_allclose(volume_below(surface_height(v, th, R, H), th, R, H), v, rtol=1e-9, atol=1e-12)


def test_agrees_with_the_closed_form_while_the_surface_meets_only_the_side_wall():
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(400):
        v, th = rng.uniform(0.05, 1.0) * CAPACITY, rng.uniform(0.0, 1.4)
        h_c = v / (math.pi * R * R)
        if h_c - R * math.tan(th) >= 0 and h_c + R * math.tan(th) <= H:
            assert float(exact_head_over_lip(v, th, R, H)) == pytest.approx(float(fl.head_over_lip(v, th, R, H)),
                                                                           abs=1e-9)
            checked += 1
    assert checked > 50


def test_closed_form_overestimates_the_head_once_the_bottom_shows():
    """With 10 % left the surface crosses the bottom before the onset: the exact onset comes later."""
    v = 0.1 * CAPACITY
    th = np.linspace(0.3, 1.5, 500)
    exact = exact_head_over_lip(v, th, R, H)
    closed = fl.head_over_lip(v, th, R, H)
    assert np.all(exact <= closed + 1e-12)
    onset_exact, onset_closed = th[np.argmax(exact > 0)], th[np.argmax(closed > 0)]
    assert onset_exact > onset_closed + 0.1


def test_exact_onset_grows_as_the_fill_drops_and_head_is_monotone_in_tilt():
    th = np.linspace(0.0, 1.6, 800)
    onsets = []
    for share in (0.9, 0.6, 0.3, 0.1, 0.03):
        h = exact_head_over_lip(share * CAPACITY, th, R, H)
        assert np.all(np.diff(h) > -1e-12)
        onsets.append(th[np.argmax(h > 0)])
    assert all(a < b for a, b in zip(onsets, onsets[1:]))


def test_table_is_within_a_tenth_of_a_millimetre():
    """Between 2 % and 95 % full (a brim-full cup has a steep head in the last grams: up to 3 mm off)."""
    table = head_table(R, H)
    rng = np.random.default_rng(2)
    for _ in range(1500):
        v, th, rep = rng.uniform(0.02, 0.95) * CAPACITY, rng.uniform(-0.5, 2.6), rng.choice([0.0, 0.55])
        assert table(v, th, rep) == pytest.approx(float(exact_head_over_lip(v, th, R, H, rep)), abs=1e-4)
