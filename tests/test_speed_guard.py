"""The speed guard against a brute-force search over the scale, with and without the acceleration box.

Mutations caught: the angular limit ignored (angular excess left where a scale satisfies both), braking
fully whenever too fast (s = 0 where a larger s satisfies both), a joint-by-joint clip into the acceleration
box (the command is then no longer a scaled copy of the QP's and can be faster), the measured give ignored.
"""

from __future__ import annotations

import numpy as np

from control.speed_guard import SpeedGuard, scale_interval

V, W = 0.235, 0.94
S = np.linspace(0.0, 1.0, 200001)


def _brute_interval(c, d, limit):
    ok = np.linalg.norm(S[:, None] * c + d, axis=1) <= limit
    return (float(S[ok].min()), float(S[ok].max())) if ok.any() else None


def test_scale_interval_matches_a_dense_search():
    rng = np.random.default_rng(3)
    for _ in range(300):
        c = rng.normal(size=3) * rng.uniform(0.0, 0.4)
        d = rng.normal(size=3) * rng.uniform(0.0, 0.3)
        iv, brute = scale_interval(c, d, V), _brute_interval(c, d, V)
        assert (iv is None) == (brute is None)
        if iv is not None:
            assert abs(iv[0] - brute[0]) <= 1e-5 and abs(iv[1] - brute[1]) <= 1e-5


def _cases(rng, n, box_step):
    guard = SpeedGuard(V, W, np.full(7, box_step) / 0.001, 0.001)
    for _ in range(n):
        J = rng.normal(size=(6, 7)) * 0.3
        last = rng.normal(size=7) * 0.3
        dq = last + rng.uniform(-1, 1, 7) * min(box_step, 0.02)
        measured = last + rng.normal(size=7) * rng.uniform(0.02, 0.5)
        yield guard, J, last, dq, measured


def test_guard_takes_the_largest_scale_within_both_limits():
    """Box wide open: the guard's answer is s dq with s the largest scale keeping linear and angular speed
    within limits (dense search), or the least-excess s where none does; untouched when nothing is too
    fast."""
    rng = np.random.default_rng(4)
    slowed = infeasible = 0
    for guard, J, last, dq, measured in _cases(rng, 400, box_step=10.0):
        out = guard.limit(dq, J, measured, last)
        extra, c = J @ (measured - last), J @ dq
        pred = S[:, None] * c + extra
        ok = (np.linalg.norm(pred[:, :3], axis=1) <= V) & (np.linalg.norm(pred[:, 3:], axis=1) <= W)
        if ok[-1]:
            assert out is dq
            continue
        slowed += 1
        s = float(np.dot(out, dq) / np.dot(dq, dq))
        assert np.allclose(out, s * dq, atol=1e-12)                  # a scaled copy, nothing else
        if ok.any():
            assert abs(s - S[ok].max()) <= 1e-5, (s, S[ok].max())
        else:
            infeasible += 1
            excess = np.maximum(np.linalg.norm(pred[:, :3], axis=1) / V, np.linalg.norm(pred[:, 3:], axis=1) / W)
            assert guard.excess(np.array([s]), c, extra)[0] + 1.0 <= excess.min() + 0.01
    assert slowed > 100 and infeasible > 5 and slowed - infeasible > 50, (slowed, infeasible)


def test_guard_stays_in_the_acceleration_box_as_a_scaled_copy():
    rng = np.random.default_rng(5)
    step = 0.005
    for guard, J, last, dq, measured in _cases(rng, 400, box_step=step):
        out = guard.limit(dq, J, measured, last)
        assert np.all(np.abs(out - last) <= step + 1e-12)
        s = float(np.dot(out, dq) / np.dot(dq, dq))
        assert np.allclose(out, s * dq, atol=1e-12) and 0.0 <= s <= 1.0


def test_a_non_finite_measurement_leaves_the_command_alone():
    guard = SpeedGuard(V, W, np.full(7, 10.0), 0.001)
    dq = np.full(7, 0.5)
    measured = dq.copy()
    measured[2] = np.nan
    assert guard.limit(dq, np.eye(6, 7), measured, np.zeros(7)) is dq and guard.stats.scaled_ticks == 0
