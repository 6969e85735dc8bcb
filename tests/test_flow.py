"""Flow laws and the world's ledger: onset, monotonicity, exponents, one law for numpy and CasADi, mass."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from sim import flow_laws as fl
from sim.cup import CupGeometry, PourState, flow_rate, step_pour
from sim.materials import BUILTIN

CUP = CupGeometry()


@pytest.mark.parametrize("name", sorted(BUILTIN))
def test_no_flow_below_onset_and_monotone_above(name):
    m = BUILTIN[name]
    fill = min(0.35, 0.7 * CUP.volume_m3 * m.density_kg_m3)
    onset = fl.onset_tilt(fill / m.density_kg_m3, CUP.radius_m, CUP.height_m, m.repose_rad)
    below = [flow_rate(m, CUP, fill, onset - d)[0] for d in (0.01, 0.1, 0.5)]
    assert below == [0.0, 0.0, 0.0]
    tilts = np.linspace(onset + 1e-3, min(onset + 0.6, 2.4), 40)
    rates = [flow_rate(m, CUP, fill, t)[0] for t in tilts]
    assert np.all(np.diff(rates) >= 0) and rates[-1] > 0


def test_onset_grows_as_fill_drops():
    m = BUILTIN["water"]
    onsets = [fl.onset_tilt(kg / m.density_kg_m3, CUP.radius_m, CUP.height_m) for kg in (0.6, 0.4, 0.2, 0.05)]
    assert np.all(np.diff(onsets) > 0)


def test_weir_and_beverloo_exponents():
    heads = np.geomspace(1e-3, 2e-2, 20)
    w = fl.weir_mass_rate(heads, 1000.0, 0.6, 0.02)
    assert abs(np.polyfit(np.log(heads), np.log(w), 1)[0] - 1.5) < 1e-9
    d, k = 0.0025, 1.5
    free = np.geomspace(1e-3, 2e-2, 20)
    b = fl.beverloo_mass_rate(free + k * d, 850.0, 0.58, k, d)
    assert abs(np.polyfit(np.log(free), np.log(b), 1)[0] - 2.5) < 1e-9


def test_one_law_for_numpy_and_casadi():
    v, t = ca.SX.sym("v"), ca.SX.sym("t")
    head = fl.head_over_lip(v, t, CUP.radius_m, CUP.height_m, 0.3)
    f = ca.Function("f", [v, t], [fl.beverloo_mass_rate(head, 850, 0.58, 1.5, 0.0025, 1e-4)])
    for vol, tilt in ((3e-4, 1.5), (2e-4, 1.7), (4e-4, 1.0)):
        h = fl.head_over_lip(vol, tilt, CUP.radius_m, CUP.height_m, 0.3)
        ref = fl.beverloo_mass_rate(h, 850, 0.58, 1.5, 0.0025, 1e-4)
        assert abs(float(f(vol, tilt)) - ref) <= 1e-12 * max(1.0, abs(ref))


def test_mass_is_conserved_over_a_pour_with_spill(rng):
    m = BUILTIN["rice"]
    state = PourState(initial_kg=0.4, cup_kg=0.4)
    bowl = np.array([0.0, -0.13])
    for i in range(20000):
        tilt = min(2.0, i * 0.001 * 0.3)
        lip = np.array([0.0, -0.045 + 0.1 * math.sin(i * 0.002), 0.85])     # the stream sweeps over the rim
        step_pour(state, m, CUP, tilt, 0.001, lip, np.zeros(3), np.array([0.0, -1.0]),
                  np.array([0.0, 3.0 * (i % 300 == 0), 0.0]), bowl, 0.09, 0.55, rng)
        total = state.cup_kg + state.flight_kg + state.bowl_kg + state.spill_kg
        assert abs(total - 0.4) <= 1e-9 * 0.4
    assert state.bowl_kg > 0 and state.spill_kg > 0


def _one_parcel(lip: np.ndarray, lip_vel: np.ndarray, bowl: np.ndarray, tilt: float = 1.9):
    state = PourState(initial_kg=0.4, cup_kg=0.4)
    sample = step_pour(state, BUILTIN["water"], CUP, tilt, 0.001, lip, lip_vel, np.array([0.0, -1.0]), np.zeros(3), bowl,
                       0.09, 0.55, np.random.default_rng(0))
    return state, sample


def test_stream_lands_where_a_ballistic_parcel_lands_and_follows_the_cup():
    """Landing point against a finely integrated projectile (exit speed sqrt(g h) along the pour direction
    plus the lip's velocity); moving the cup sideways moves where the stream lands."""
    lip = np.array([0.0, -0.10, 0.80])
    bowl = np.array([0.0, -0.13])
    for lip_vel in (np.zeros(3), np.array([0.2, 0.0, 0.0]), np.array([0.0, -0.15, 0.05])):
        _, sample = _one_parcel(lip, lip_vel, bowl)
        head = sample.head_m
        assert head > 0
        v = np.array([0.0, -np.sqrt(fl.G * head), 0.0]) + np.array([lip_vel[0], lip_vel[1], 0.0])
        p, h = lip.astype(float).copy(), 1e-5
        while p[2] > 0.55:                          # the model lets the stream leave horizontally
            v[2] -= fl.G * h
            p += v * h
        np.testing.assert_allclose(sample.landing_xy, p[:2], atol=1e-3)
    still = _one_parcel(lip, np.zeros(3), bowl)[1].landing_xy
    moved = _one_parcel(lip, np.array([0.2, 0.0, 0.0]), bowl)[1].landing_xy
    t_fall = np.sqrt(2 * 0.25 / fl.G)
    assert moved[0] - still[0] == pytest.approx(0.2 * t_fall, rel=1e-9)


def test_a_stream_moved_off_the_bowl_is_spilled():
    bowl = np.array(_one_parcel(np.array([0.0, -0.10, 0.80]), np.zeros(3), np.zeros(2))[1].landing_xy)
    state, _ = _one_parcel(np.array([0.0, -0.10, 0.80]), np.zeros(3), bowl)
    state.land_all()
    assert state.bowl_kg > 0 and state.spill_kg == 0
    state, _ = _one_parcel(np.array([0.3, -0.10, 0.80]), np.zeros(3), bowl)     # cup carried 30 cm aside
    state.land_all()
    assert state.spill_kg > 0 and state.bowl_kg == 0


def test_particle_check_holds_its_pile_below_the_geometric_onset():
    """The high-fidelity scene is sound: the settled spheres stay in the upright cup, and none leaves
    while the cup turns to 45 degrees, below the exact geometric onset of that pile (~54 degrees)."""
    from sim.granular_check import GranularSetup, run

    res = run(GranularSetup(tilt_max=math.radians(45.0), settle_s=0.3, tilt_rate=1.0))
    assert res.fill_kg == pytest.approx(res.n_spheres * res.sphere_kg)      # all settled inside
    assert res.poured_kg.max() == 0.0
    assert 500.0 < res.bulk_density < 900.0                                   # random packing of spheres
