"""planner.compiled_primitives against its reference, the readable primitives: every plan's twist bit for bit
(the sign of a zero included) over the times, tilts and contents the tick sees and beyond them."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from planner import compiled_primitives as cp
from planner.api import Plan
from planner.primitives import Hold, Shake, Stop, Tap, TiltPour
from scenarios.runner import robot_pour_model
from sim.cup import CupGeometry

CUP = CupGeometry()


def _model(name: str = "rice", **changes):
    return dataclasses.replace(robot_pour_model({"material": {"name": name}}, CUP), head_model="exact", **changes)


def _plans(rng: np.random.Generator) -> list[Plan]:
    """Plans of every kind with drawn parameters (inside their bounds and at their edges), drawn start times;
    every other one with its parameters as numpy floats (as the planner's solutions may hand them over)."""
    plans = []
    for k in range(60):
        f = float if k % 2 else np.float64
        t0 = float(rng.choice([0.0, rng.uniform(0.0, 40.0), 7.3]))
        model = _model(str(rng.choice(["rice", "water", "beans"])), repose_rad=float(rng.choice([0.0, 0.3])),
                       blend_s=float(rng.choice([0.3, 0.07])))
        prims = [TiltPour(extra_tilt=f(rng.uniform(0.0, 0.45)), stop_s=f(rng.choice([0.0, rng.uniform(0, 28)])),
                          model=model),
                 Stop(model=model),
                 Stop(model=model, hold_tilt=f(rng.uniform(0.2, 1.0)), hold_s=f(rng.uniform(0.5, 4.0))),
                 Shake(frequency_hz=f(rng.uniform(1.5, 5.0)), amplitude_m=f(rng.uniform(0.002, 0.008)),
                       duration_s=f(rng.uniform(0.5, 3.0))),
                 Tap(count=int(rng.integers(1, 7)), period_s=f(rng.uniform(0.25, 0.6)),
                     strength_mps=f(rng.uniform(0.04, 0.15)), pulse_s=f(rng.choice([0.08, 0.3]))),
                 Hold()]
        plans.extend(Plan(primitive=p, t0=t0, cost=0.0, predicted_final_g=0.0) for p in prims)
    return plans


def _ticks(rng: np.random.Generator, plan: Plan, n: int):
    """(t, tilt, cup_kg): times on the 1 kHz grid from before the start to past the end, the times where a
    primitive switches (stop time and its blend, a shake's end, a tap's period and pulse), tilts upright to past
    the onset and negative, contents empty to past a full cup."""
    edges = [0.0, 0.1, 0.5, 1.0, 3.0]
    prim = plan.primitive
    for name in ("stop_s", "duration_s", "hold_s", "period_s", "pulse_s"):
        v = getattr(prim, name, None)
        if v is not None:
            edges += [v, v + 0.5 * getattr(getattr(prim, "model", None), "blend_s", 0.0), 2 * v, 3 * v]
    for _ in range(n):
        t = plan.t0 + float(rng.choice(edges)) + float(rng.choice([0.0, rng.uniform(-0.2, 0.2)]))
        if rng.random() < 0.3:
            t = round(t * 1000.0) / 1000.0          # the tick's own clock
        tilt = float(rng.choice([0.0, -0.0, rng.uniform(-0.3, 2.4), 1e-9]))
        cup_kg = float(rng.choice([0.0, rng.uniform(0.0, 0.4), 0.3, 2.0, -0.01]))
        yield t, tilt, cup_kg


def test_every_plans_compiled_twist_is_the_primitives_bit_for_bit():
    """Catches (each tried once): the return share not clamped at 1, the onset's volume not divided by the
    capacity, a tap's last knock dropped, a shake's ramp without its end term, numpy's tanh in either of the
    readable tilt laws (planner.pour_model: the twin takes libm's)."""
    rng = np.random.default_rng(20261224)
    out = np.empty(6)
    checked = 0
    for plan in _plans(rng):
        packed = cp.pack_plan(plan)
        assert packed is not None, plan
        fill, onset = cp.onset_knots(plan)
        for t, tilt, cup_kg in _ticks(rng, plan, 60):
            ref = np.asarray(plan.twist(t, tilt, cup_kg), float)
            cp.plan_twist(packed, fill, onset, t, tilt, cup_kg, out)
            assert ref.tobytes() == out.tobytes(), (plan.primitive, t, tilt, cup_kg, ref, out)
            checked += 1
    assert checked == 360 * 60


def test_a_nan_tilt_or_contents_gives_the_primitives_nan():
    """A NaN tilt or contents is NaN in the twist where the primitive's is (never a silent number)."""
    rng = np.random.default_rng(3)
    out = np.empty(6)
    for plan in _plans(rng)[:12]:
        packed, (fill, onset) = cp.pack_plan(plan), cp.onset_knots(plan)
        for tilt, cup_kg in ((math.nan, 0.1), (0.5, math.nan)):
            ref = np.asarray(plan.twist(plan.t0 + 0.05, tilt, cup_kg), float)
            cp.plan_twist(packed, fill, onset, plan.t0 + 0.05, tilt, cup_kg, out)
            assert np.array_equal(np.isnan(ref), np.isnan(out)) and np.array_equal(ref[~np.isnan(ref)],
                                                                                    out[~np.isnan(out)])


def test_a_plan_the_twin_does_not_cover_is_refused():
    """The side-wall cup model (its onset is a closed form the twin does not have) and an unknown primitive."""
    side_wall = dataclasses.replace(_model(), head_model="side_wall")
    assert cp.pack_plan(Plan(TiltPour(0.1, 3.0, side_wall), 0.0, 0.0, 0.0)) is None
    assert cp.pack_plan(Plan(Stop(side_wall), 0.0, 0.0, 0.0)) is None

    @dataclasses.dataclass(frozen=True)
    class Wiggle:
        name: str = "hold"

        def twist(self, t, tilt, cup_kg=0.0):
            return np.ones(6)

    assert cp.pack_plan(Plan(Wiggle(), 0.0, 0.0, 0.0)) is None
    assert cp.pack_plan(Plan(Shake(3.0, 0.004, 1.0), 0.0, 0.0, 0.0)) is not None


def test_a_plan_the_readable_path_computes_otherwise_is_refused():
    """Review of session 26: a float32 parameter (the readable primitive then computes in float32), a count
    that is not an int, a zero the readable path divides by (it raises; the twin would go on), a Plan
    subclass (its own twist): each keeps the readable path. Plain floats, ints and numpy doubles are packed."""
    m = _model()

    class MyPlan(Plan):
        def twist(self, t, tilt, cup_kg=0.0):
            return np.zeros(6)

    refused = [Plan(TiltPour(np.float32(0.1), 3.0, m), 0.0, 0.0, 0.0),
               Plan(Shake(np.float32(3.0), 0.004, 1.0), 0.0, 0.0, 0.0),
               Plan(Stop(m, hold_tilt=np.float32(0.3), hold_s=1.0), 0.0, 0.0, 0.0),
               Plan(Tap(np.int64(2), 0.3, 0.1), 0.0, 0.0, 0.0),
               Plan(Tap(2, 0.3, 0.1, pulse_s=0.0), 0.0, 0.0, 0.0),
               Plan(TiltPour(0.1, 3.0, dataclasses.replace(m, blend_s=0.0)), 0.0, 0.0, 0.0),
               Plan(TiltPour(0.1, 3.0, dataclasses.replace(m, tilt_rate_max=np.float32(0.5))), 0.0, 0.0, 0.0),
               Plan(Hold(), np.float32(1.0), 0.0, 0.0),
               MyPlan(Hold(), 0.0, 0.0, 0.0)]
    for plan in refused:
        assert cp.pack_plan(plan) is None, plan
    packed = [Plan(TiltPour(0, 3, m), 0, 0.0, 0.0), Plan(Tap(2, np.float64(0.3), 0.1), np.float64(2.0), 0.0, 0.0)]
    for plan in packed:
        assert cp.pack_plan(plan) is not None, plan


@pytest.mark.parametrize("x", [-1.0, 0.0, 0.5, 1.0, 1.5])
def test_the_onset_interpolation_is_interp_floats(x):
    """The twin's interpolation against cup_model.interp_float, on the knots, between them and outside."""
    from planner.cup_model import exact_cup_model, interp_float
    fill, onset = exact_cup_model(CUP.radius_m, CUP.height_m).onset_knots
    for v in (x, x + 1e-3, np.nextafter(x, 2.0), x + 0.0025):
        assert cp._interp(v, fill, onset) == interp_float(v, fill.tolist(), onset.tolist())
