"""scenarios.compiled_sense: the sense stage as one compiled call is the readable stage bit for bit (the cup's
tilt, the scale's observer, the flow gain or the volume scale after it, the hand's motion and the wrench)."""

from __future__ import annotations

import collections

import numpy as np
import pytest

from planner import api
from scenarios import compiled_sense
from scenarios.runner import build
from scenarios.schema import default_scenario_path, load
from tests.test_compiled_stages import exact_here, same_bits

ADAPT = {"volume": {}, "flow": {"adapt_volume": False}, "none": {"adapt_volume": False, "adapt_flow": False}}


def _queued(obs: api.PourObserver) -> np.ndarray:
    """The observer's ring in its order, oldest first (the two stages' rings may differ in size)."""
    head, n, cap = int(obs.counts[api.HEAD]), int(obs.counts[api.QUEUED]), obs.queue.shape[0]
    return obs.queue[(head + np.arange(n)) % cap]


def _scale_and_tilt(k: int, scale: float, rng) -> tuple[float, float]:
    """A pour as the scale sees it: upright, a stream while tilting, a jam (no stream at a pour tilt), a fast
    stream, then (after the refill at 3000) a small cup poured out; a NaN reading now and then."""
    if k < 300:
        tilt, rate = 0.2, 0.0
    elif k < 1500:
        tilt, rate = 0.2 + 1.55 * (k - 300) / 1200, 0.04
    elif k < 2600:
        tilt, rate = 1.75, 0.0
    elif k < 3000:
        tilt, rate = 1.75, 0.2
    else:
        tilt, rate = 2.1, 0.05
    return scale + rate + rng.normal(0.0, 0.01), tilt


@exact_here
@pytest.mark.parametrize("adapt", list(ADAPT))
def test_the_sense_call_is_the_readable_stage_bit_for_bit(rng, monkeypatch, adapt):
    """SenseStage.step through compiled_sense.sense_tick against the readable Python (twins off), robots with
    each learner after the observer: a pour with a jam, NaN scale readings, NaN and spiking F/T samples, a
    refill and a cup poured out; the fused robot's ring starts too small, so its readable update takes over
    and it binds again. Every tick: twist, wrench, tilt, the hand's acceleration, the observer's arrays and
    ring, the learnt gains. Catches (tried): the ring's delay one tick short (>= for >); the volume scale's
    sample skipped (its due time ignored); a dropout not counted; the last twist not kept (the acceleration
    from zero); the contents' height without the volume scale, or at the cup's bottom; in sense_tail (another
    file: the call's cache is stamped with it) the wrench estimated before the hand's acceleration."""
    codes = collections.Counter()
    tick = compiled_sense.sense_tick

    def spy(*args):
        out = tick(*args)
        codes[out[0]] += 1
        return out

    monkeypatch.setattr(compiled_sense, "sense_tick", spy)
    scenario = load(default_scenario_path()).replace("robot", **ADAPT[adapt])
    fast, slow = (build(scenario)[1] for _ in range(2))
    slow.sense.compiled = slow.wrench_estimator.compiled = False
    fast.observer.queue = np.zeros(4)                    # too small a ring: the readable update grows it
    q0 = fast.q_ref.copy()
    scale, stalled, expected = 0.0, 0, 0
    for k in range(4500):
        scale, tilt = _scale_and_tilt(k, scale, rng)
        q, dq = q0 + rng.normal(size=7) * 0.01, rng.normal(size=7) * 0.3
        q[6] += tilt
        ft = rng.normal(size=6) * np.array([6, 6, 6, 0.5, 0.5, 0.5]) + np.array([0, 0, -4.0, 0, 0, 0])
        if k % 89 == 0:
            ft[k % 6] = np.nan
        if k % 97 == 0:
            ft[2] = 800.0
        if k == 3000:
            for r in (fast, slow):
                r.sense.new_pour(60.0)
            scale = 0.0
        reading = np.nan if k % 113 == 0 else scale
        a, b = (r.sense.step(k * 0.001, q, dq, ft, reading) for r in (fast, slow))
        assert same_bits(a.twist, b.twist) and same_bits(a.wrench, b.wrench) and a.tilt == b.tilt, k
        assert same_bits(fast.sense._accel, slow.sense._accel), k
        fo, so = fast.observer, slow.observer
        assert same_bits(fo.state, so.state) and same_bits(_queued(fo), _queued(so)), k
        assert fo.dropouts == so.dropouts and fo.flow_gain == so.flow_gain and fo.volume_scale == so.volume_scale, k
        stalled += fo.stalled
        expected += fo.expected_g_s > 0.0
    assert 0 < stalled < 4500 and expected > 1000 and fast.observer.dropouts > 30
    assert fast.observer.cup_g == 0.0                    # poured out: the law's stream is no longer asked for
    assert fast.wrench_estimator.rejected == slow.wrench_estimator.rejected > 0
    assert same_bits(fast.wrench_estimator.bias, slow.wrench_estimator.bias)
    reached = {compiled_sense.REFERENCE}
    reached |= {compiled_sense.OBSERVED} if adapt != "none" else set()
    reached |= {compiled_sense.SENSED} if adapt != "flow" else set()
    assert set(codes) == reached and codes[compiled_sense.REFERENCE] == 6, codes     # grown 4 -> 16 .. 512
    if adapt == "volume":
        assert fast.volume.samples > 0 and fast.observer.volume_scale != 1.0
    if adapt == "flow":
        assert fast.flow_gain.samples > 0 and fast.observer.flow_gain != 1.0
    for r in (fast, slow):
        r.close()
