"""The tick's plain-Python stand-ins for numpy calls on one number or a short vector, against numpy itself.

They exist because numpy's dispatch costs ~3-6 us a call in the 1 kHz loop (np.interp on one value,
np.any / np.isfinite(np.sum) on a 6-vector); each must give numpy's answer, the same bits. Mutations they
catch (each tried once): interp_float without its exact-knot branch (a -0.0 knot value comes back +0.0), without
the retry from the interval's right end (an infinite value's interval gives NaN), with bisect_left for
bisect_right (a knot takes the interval to its left: a 1-ulp different value); all_finite that tests only the
first element; any_nonzero blind to NaN; the observer's rate and poured estimate not re-derived on a refill,
or derived after the expected stream is costed (review of session 20: it survived the first version).
"""

from __future__ import annotations

import collections

import math

import numpy as np
import pytest

from control.vec3 import all_finite, all_within, any_nonzero
from planner.api import FAST, HEAD, QUEUED, SLOW, PourObserver
from planner.cup_model import exact_cup_model, interp_float
from planner.pour_model import PourModelParams, mass_rate


def _same(a: float, b: float) -> bool:
    return (a != a and b != b) or (a == b and math.copysign(1.0, a) == math.copysign(1.0, b))


def _draws(xp: np.ndarray, rng: np.random.Generator) -> list[float]:
    span = xp[-1] - xp[0]
    return np.concatenate([rng.uniform(xp[0] - 0.2 * span, xp[-1] + 0.2 * span, 20000), xp,
                           np.nextafter(xp, np.inf), np.nextafter(xp, -np.inf),
                           [np.nan, np.inf, -np.inf, 0.0, -0.0]]).tolist()


def test_interp_float_is_numpys_interp_on_the_cups_onset_table(rng):
    cup = exact_cup_model(0.045, 0.11)
    xp, fp = cup._onset_lists
    for x in _draws(np.array(xp), rng):
        assert _same(interp_float(x, xp, fp), float(np.interp(x, cup._onset_fill, cup._onset))), x


@pytest.mark.parametrize("fp", [[0.0, -0.0, 1.0, np.inf, 2.0, 2.0, -np.inf, 3.0],
                                [1.0, 1.0, np.inf, np.inf, -0.0, -0.0, 5.0, -1e300]])
def test_interp_float_is_numpys_interp_on_its_edge_cases(rng, fp):
    """Signed zeros at knots, infinite values (numpy's retry from the right end and its equal-ends rule),
    uneven knots."""
    xp = np.cumsum(rng.uniform(0.1, 1.0, len(fp)))
    xs = _draws(xp, rng)
    for x in xs:
        assert _same(interp_float(x, xp.tolist(), fp), float(np.interp(x, xp, fp))), x


def test_all_finite_and_any_nonzero_are_numpys_answers(rng):
    specials = [np.nan, np.inf, -np.inf, 0.0, -0.0, 1e308]
    for k in range(3000):
        v = rng.normal(size=7) * (rng.random(7) < 0.5)
        for i in rng.choice(7, size=k % 3, replace=False):
            v[i] = specials[rng.integers(len(specials))]
        assert all_finite(v) == bool(np.all(np.isfinite(v))), v
        assert any_nonzero(v) == bool(np.any(v)), v
    assert not all_finite(np.array([1.0, 2.0, np.nan])) and any_nonzero(np.array([0.0, -0.0, np.nan]))
    assert not any_nonzero(np.array([0.0, -0.0, 0.0]))


@pytest.mark.parametrize("bound", [26.1, 30, np.float64(26.1)])
def test_all_within_is_numpys_answer_and_the_compiled_checks(rng, bound):
    """control.vec3.all_within against numpy and against the compiled kinematics' check
    (compiled_kinematics.plausible_readings, its twin), for a float, an int and a numpy bound. Catches (tried):
    an int bound's __ge__ of a float, NotImplemented, taken as true (a NaN speed then passed: review of
    session 26)."""
    from control.compiled_kinematics import plausible_readings

    specials = [np.nan, np.inf, -np.inf, 0.0, -0.0, 1e306, float(bound), -float(bound), np.nextafter(bound, 99.0)]
    q = np.zeros(7)
    for k in range(2000):
        v = rng.normal(size=7) * 10.0
        for i in rng.choice(7, size=k % 3, replace=False):
            v[i] = specials[rng.integers(len(specials))]
        want = bool(np.all(np.abs(v) <= bound))
        assert all_within(v, bound) == want, v
        assert plausible_readings(q, v, float(bound)) == want, v


def test_the_observers_rate_and_pour_estimate_are_its_averages_law_after_every_reading_and_a_refill(rng):
    """rate = (fast - slow) / (slow_s - fast_s); poured = fast + max(rate, 0) (fast_s + scale lag + flight),
    read after each reading, a dropout and a refill (they are derived once per reading, not per read); the
    stream it expects is the law's at this reading's contents, and at the last finite tilt for a NaN one; the
    expected stream it compares with is the one queued measure_delay_s ago (a deque here), and a stall is
    that stream x the flow gain over stall_model_rate_g_s with the rate below stall_fraction of it for
    stall_s; a refill empties the queue and the stall. Catches (tried): the refill keeping the stall time or
    the queue; the expected stream reported with the flow gain in it. (Not: stalled on > for >=; a sum of
    1 ms steps never lands on 0.4 s exactly.)"""
    model = PourModelParams(granular=True, density_kg_m3=850.0, cup_radius_m=0.035, cup_height_m=0.1)
    obs = PourObserver(model, 400.0)
    obs.flow_gain = 1.25
    dt = 0.001
    scale, held = 0.0, 0.0                       # the observer starts upright
    flowing, stalls = 0, 0
    queue: collections.deque = collections.deque()
    stall_t = 0.0
    for k in range(3000):
        jam = 1200 <= k < 1900                   # the scale stops while the model expects a stream
        scale += 0.0 if jam else max(rng.normal(0.05, 0.1), 0.0)
        tilt = np.nan if k % 89 == 0 else float(rng.uniform(0.8, 1.6))
        held = held if tilt != tilt else tilt
        obs.update(np.nan if k % 97 == 0 else scale, tilt, dt)
        law = 0.0
        if obs.cup_g > 10.0:
            law = 1000.0 * float(mass_rate(model, obs.volume_scale * obs.cup_g / 1000.0, held, 0.0)) / obs.volume_scale
            assert obs.queue[(obs.counts[HEAD] + obs.counts[QUEUED] - 1) % obs.queue.shape[0]] == law, k
            flowing += law > 0.0
        queue.append(law)
        expected = queue.popleft() if len(queue) * dt > obs.measure_delay_s else 0.0
        assert obs.expected_g_s == expected, k
        starved = (expected * obs.flow_gain > obs.stall_model_rate_g_s
                   and obs.rate_g_s < obs.stall_fraction * expected * obs.flow_gain)
        stall_t = stall_t + dt if starved else 0.0
        assert obs.stalled == (stall_t >= obs.stall_s), k
        stalls += obs.stalled
        if k == 2000:
            obs.refill(350.0)
            queue.clear()
            stall_t = 0.0
            assert obs.rate_g_s == 0.0 and obs.poured_g == 0.0 and obs.cup_g == 350.0 and obs.scale_g == 0.0
            assert not obs.stalled and obs.counts[QUEUED] == 0
        fast, slow = float(obs.state[FAST]), float(obs.state[SLOW])
        rate = (fast - slow) / (obs.slow_s - obs.fast_s)
        poured = fast + max(rate, 0.0) * (obs.fast_s + obs.scale_lag_s + obs.flight_s)
        assert obs.rate_g_s == rate and obs.poured_g == poured, k
        assert obs.cup_g == max(obs.fill_g - poured, 0.0)
    assert stalls > 100
    assert obs.dropouts > 0 and obs.poured_g > 10.0 and flowing > 1000


def test_an_observer_with_time_constants_out_of_order_is_refused():
    """0 < fast_s < slow_s and measure_delay_s > 0, else a one-line ValueError naming them (not a NaN rate
    from 0 / 0, nor a ZeroDivisionError on the first reading); a fill is kept as a float. Catches (tried): the
    check removed; the fill kept as given."""
    model = PourModelParams(granular=True, density_kg_m3=850.0, cup_radius_m=0.035, cup_height_m=0.1)
    for bad in ({"fast_s": 0.2}, {"fast_s": 0.0}, {"slow_s": 0.01}, {"measure_delay_s": 0.0}):
        with pytest.raises(ValueError, match="fast_s .* slow_s .* measure_delay_s"):
            PourObserver(model, 400.0, **bad)
    obs = PourObserver(model, 400)                       # an int fill is kept as a float (the compiled call's type)
    assert type(obs.fill_g) is float
    obs.refill(np.int64(300))
    assert type(obs.fill_g) is float
