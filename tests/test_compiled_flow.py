"""planner.compiled_flow against the readable pour model, bit for bit, on every built-in material.

Mutations these tests catch (tried): the weir's product in another order (same factors, other rounding);
Beverloo's free opening without the grain term; the gain applied twice. Not caught, and equivalent on every
finite input (tried): the head table's clamps in the other order. A NaN mass or tilt never reaches the
twin (``FloatPourModel.mass_rate`` hands it back to the reference, which raises as before: review of 0.4.7,
where the twin read past the table instead).
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from planner import compiled_flow
from planner.pour_model import PourModelParams, mass_rate, mass_rate_reference
from sim.materials import BUILTIN


def _model(name: str, head_model: str = "exact") -> PourModelParams:
    m = BUILTIN[name]
    return PourModelParams(granular=m.granular, density_kg_m3=m.density_kg_m3, cup_radius_m=0.035,
                           cup_height_m=0.1, discharge_coeff=m.discharge_coeff, lip_width_m=m.lip_width_m,
                           repose_rad=m.repose_rad, beverloo_c=m.beverloo_c, beverloo_k=m.beverloo_k,
                           grain_diameter_m=m.grain_diameter_m, head_model=head_model)


@pytest.mark.parametrize("name", sorted(BUILTIN))
def test_the_compiled_law_is_the_readable_one_bit_for_bit(name, rng):
    p = _model(name)
    full = p.density_kg_m3 * np.pi * p.cup_radius_m ** 2 * p.cup_height_m
    flowing = 0
    for k in range(4000):
        cup_kg = float(rng.uniform(-0.05, 1.1) * full)           # empty, over-full and negative included
        tilt = float(rng.uniform(-2.0, 3.5))                       # beyond the head table's tilt range too
        smooth = (None, 0.0, 1e-3)[k % 3]
        gain = float(rng.uniform(0.5, 1.5))
        args = (np.float64(cup_kg), tilt) if k % 2 else (cup_kg, np.float64(tilt))
        fast = mass_rate(p, *args, smooth, gain)
        slow = mass_rate_reference(p, *args, smooth, gain)
        assert fast == slow, (k, cup_kg, tilt, smooth, gain)
        assert np.signbit(fast) == np.signbit(slow)
        flowing += fast > 0.0
    assert flowing > 500                                            # the stream was on in many draws


def test_only_plain_numbers_with_the_exact_head_take_the_compiled_path(monkeypatch):
    calls = []
    monkeypatch.setattr(compiled_flow, "mass_rate_exact",
                        lambda *a: calls.append(a) or 0.0)
    p = _model("rice")
    mass_rate(p, 0.2, 1.2)
    assert len(calls) == 1
    mass_rate(dataclasses.replace(p, head_model="side_wall"), 0.2, 1.2)
    out = mass_rate(p, ca.SX.sym("cup_kg"), 1.2)                    # the NLP's symbolic path
    assert len(calls) == 1 and isinstance(out, ca.SX)


def test_a_non_finite_input_does_what_the_readable_law_does():
    """The same exception, or the same number (a NaN tilt raises in the head table's int(); an infinite
    mass is a full cup)."""
    p = _model("rice")

    def outcome(fn, *args):
        try:
            return ("value", np.float64(fn(p, *args)).tobytes())
        except Exception as e:          # noqa: BLE001 - the kind of failure is what is compared
            return ("raises", type(e))

    for args in ((np.nan, 1.0), (0.2, np.nan), (np.inf, 1.0), (-np.inf, 1.0), (0.2, np.inf)):
        assert outcome(mass_rate, *args) == outcome(mass_rate_reference, *args), args
