"""The speed guard's scale against a brute-force search over s, and its limits on a random command."""

from __future__ import annotations

import numpy as np

from control.speed_guard import SpeedGuard, largest_scale


def _brute(c, d, limit):
    s = np.linspace(0.0, 1.0, 200001)
    n = np.linalg.norm(s[:, None] * c + d, axis=1)
    ok = n <= limit
    return float(s[ok].max()) if ok.any() else float(s[np.argmin(n)])


def test_largest_scale_matches_a_dense_search():
    rng = np.random.default_rng(3)
    for _ in range(300):
        c = rng.normal(size=3) * rng.uniform(0.0, 0.4)
        d = rng.normal(size=3) * rng.uniform(0.0, 0.3)
        assert abs(largest_scale(c, d, 0.235) - _brute(c, d, 0.235)) <= 1e-5


def test_guard_keeps_the_predicted_speed_within_the_limit_and_the_acceleration_box():
    """Random commands near the last one (as the QP's acceleration box makes them) and random servo give:
    what is not too fast is sent untouched; what is, is slowed until the predicted hand speed (command plus
    the measured give) is within the limit or as low as slowing can make it; never outside the box."""
    rng = np.random.default_rng(4)
    step = np.full(7, 0.02)
    guard = SpeedGuard(0.235, 0.94, step / 0.001, 0.001)
    slowed = 0
    for _ in range(400):
        J = rng.normal(size=(6, 7)) * 0.3
        last = rng.normal(size=7) * 0.3
        dq = last + rng.uniform(-1, 1, 7) * step
        measured = last + rng.normal(size=7) * 0.03
        out = guard.limit(dq, J, measured, last)
        assert np.all(np.abs(out - last) <= step + 1e-12)
        extra = J @ (measured - last)
        before, after = J @ dq + extra, J @ out + extra
        fine = np.linalg.norm(before[:3]) <= 0.235 and np.linalg.norm(before[3:]) <= 0.94
        if fine:
            assert out is dq
            continue
        slowed += 1
        s = min(largest_scale((J @ dq)[:3], extra[:3], 0.235), largest_scale((J @ dq)[3:], extra[3:], 0.94))
        if np.all(np.abs(s * dq - last) <= step):          # the box did not cut the slowing short
            for part, lim in ((slice(0, 3), 0.235), (slice(3, 6), 0.94)):
                best = min(np.linalg.norm(x * (J @ dq)[part] + extra[part]) for x in np.linspace(0, 1, 2001))
                assert np.linalg.norm(after[part]) <= max(lim, best) + 1e-9
    assert slowed > 50 and guard.stats.scaled_ticks == slowed
