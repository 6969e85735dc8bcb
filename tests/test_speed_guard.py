"""The speed guard against a brute-force search over the scale, with and without the acceleration box.

Mutations caught: the angular limit ignored (angular excess left where a scale satisfies both), braking
fully whenever too fast (s = 0 where a larger s satisfies both), a joint-by-joint clip into the acceleration
box without the QP's rows (the command is then no longer a scaled copy of the QP's and can be faster), the
measured give ignored, the give's trend ignored, the QP's rows ignored where the box blocks a common scale,
the target left unshaped or scaled up.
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
        guard.reset()                        # unrelated cases: no give trend carried from the last one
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
            assert guard.excess_of((s * c + extra)[None, :])[0] + 1.0 <= excess.min() + 0.01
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


def test_the_give_is_extrapolated_one_tick_ahead():
    """A pull still building: gives 0.02, 0.04, 0.06 m/s along x. The guard predicts 0.08 for the next tick
    (linear extrapolation) and slows a 0.17 m/s command that last tick's give alone (0.06) would let pass.
    Mutation caught: the trend ignored (prediction = last give)."""
    guard = SpeedGuard(V, W, np.full(7, 1000.0), 0.001)
    J = np.eye(6, 7)
    dq = np.zeros(7)
    dq[0] = 0.17
    for give in (0.02, 0.04):
        measured = dq.copy()
        measured[0] += give
        assert guard.limit(dq, J, measured, dq) is dq
    measured = dq.copy()
    measured[0] += 0.06
    out = guard.limit(dq, J, measured, dq)
    assert abs(out[0] - (V - 0.08)) < 1e-9, out[0]
    guard.reset()
    assert guard.limit(dq, J, measured, dq) is dq            # after a reset, no trend: 0.17 + 0.06 <= V


def test_the_target_is_scaled_so_that_target_plus_give_stays_within_the_limits():
    """Against a dense search over the scale: the linear and the angular part of the QP's target are each
    scaled by the largest s in [0, 1] keeping part + give within its limit (0 where none does); parts
    already within are returned as they were, and nothing is ever scaled up or reversed."""
    guard = SpeedGuard(V, W, np.full(7, 10.0), 0.001)
    rng = np.random.default_rng(6)
    shaped = 0
    for _ in range(300):
        twist = rng.normal(size=6) * np.r_[np.full(3, 0.12), np.full(3, 0.5)]
        give = rng.normal(size=6) * np.r_[np.full(3, 0.06), np.full(3, 0.2)]
        out = guard.target(twist, give)
        for part, limit in ((slice(0, 3), V), (slice(3, 6), W)):
            t, g = twist[part], give[part]
            ok = np.linalg.norm(S[:, None] * t + g, axis=1) <= limit
            if ok[-1]:
                assert np.array_equal(out[part], t)
                continue
            shaped += 1
            best = S[ok].max() if ok.any() else 0.0
            assert np.allclose(out[part], best * t, atol=1e-5 * np.linalg.norm(t) + 1e-12)
    assert shaped > 50, shaped


def test_where_the_box_blocks_one_scale_the_rows_let_the_other_joints_slow():
    """Joint 0 is braking as hard as the acceleration box lets (its command is the box's lower edge), so
    any common scale below 1 leaves the box. With the QP's rows (joint box rows and one twist row) the
    guard slows the other joints instead: the answer satisfies every row and keeps the predicted hand speed
    within the limit. Without the rows it can only pass the command as it was. Mutations caught: rows
    ignored (then the command is unchanged and the predicted speed is 0.279 m/s); the row filter dropped
    (the band-like row, which the joint-by-joint clip alone does not keep, is broken)."""
    step = 0.03
    guard = SpeedGuard(V, W, np.full(7, step) / 0.001, 0.001)
    J = np.zeros((6, 7))
    J[0, :3] = [0.1, 0.4, 0.4]                           # the hand's x speed from joints 0-2
    last = np.array([0.5, 0.2, 0.2, 0, 0, 0, 0])
    dq = last + np.array([-step, step, step, 0, 0, 0, 0])  # joint 0 braking at the box edge
    measured = last + np.array([0, 0.06, 0.06, 0, 0, 0, 0])   # the give: 0.048 m/s along x
    c, give = J @ dq, J @ (measured - last)
    assert np.linalg.norm(c[:3] + give[:3]) > 0.275
    A = np.vstack([np.eye(7), J[:1]])
    l = np.r_[last - step, -V]
    u = np.r_[last + step, V]
    out = guard.limit(dq, J, measured, last, rows=(A, l, u))
    assert np.all(A @ out >= l - 1e-9) and np.all(A @ out <= u + 1e-9)
    assert np.linalg.norm((J @ out + give)[:3]) <= V + 1e-9
    guard.reset()
    assert guard.limit(dq, J, measured, last) is dq            # one scale only: nothing it may send
    # A row through 0 and dq that the joint-by-joint clip does not keep by itself (like the pour-plane
    # band's): -0.27 <= dq1 - dq0 <= 0 allows joints 1 and 2 down to 0.20 only. Nothing within the speed
    # limit is left; the guard sends the least excess the rows allow (0.20: 0.255 m/s predicted).
    band = np.array([-1.0, 1.0, 0, 0, 0, 0, 0])
    A, l, u = np.vstack([A, band]), np.r_[l, -0.27], np.r_[u, 0.0]
    guard.reset()
    out = guard.limit(dq, J, measured, last, rows=(A, l, u))
    assert np.all(A @ out >= l - 1e-9) and np.all(A @ out <= u + 1e-9), band @ out
    assert abs(np.linalg.norm((J @ out + give)[:3]) - 0.255) < 1e-3


def test_slowing_joint_by_joint_never_reverses_or_speeds_up_the_hand():
    """Two joints in opposition (x speed = dq0 - dq1), joint 0 braking at its box edge, a give of 0.25 m/s
    along -x (beyond the limit by itself): the QP's answer moves the hand at -0.010 m/s. No command within
    the rows gets the predicted speed under the limit; the guard must not pick one that turns the hand
    against the give or moves it faster (review of 0.3.5: it sent +0.015 m/s, against the person).
    Then a random search: whatever it sends, neither part of the hand's twist is faster than the QP's
    answer nor turned against it. Mutation caught: the same-way filter dropped."""
    step = 0.03
    guard = SpeedGuard(V, W, np.full(7, step) / 0.001, 0.001)
    J = np.zeros((6, 7))
    J[0, :2] = [1.0, -1.0]
    last = np.array([0.5, 0.45, 0, 0, 0, 0, 0])
    dq = last + np.array([-step, step, 0, 0, 0, 0, 0])
    give = np.zeros(6)
    give[0] = -0.25
    A, l, u = np.vstack([np.eye(7), J[:1]]), np.r_[last - step, -V], np.r_[last + step, V]
    out = guard.limit(dq, J, last, last, rows=(A, l, u), give=give)
    assert (J @ out)[0] * (J @ dq)[0] >= 0.0 and abs((J @ out)[0]) <= abs((J @ dq)[0]) + 1e-12, (J @ out)[0]

    rng = np.random.default_rng(7)
    uneven = 0
    for _ in range(400):
        guard.reset()
        Jr = rng.normal(size=(6, 7)) * 0.3
        last = rng.normal(size=7) * 0.3
        dq = last + rng.uniform(-1, 1, 7) * step
        dq[rng.integers(7)] = last[0] - step * np.sign(last[0])     # one joint braking at its edge
        give = rng.normal(size=6) * np.r_[np.full(3, 0.15), np.full(3, 0.5)]
        A, l, u = np.eye(7), last - step, last + step
        out = guard.limit(dq, Jr, last, last, rows=(A, l, u), give=give)
        sent, asked = Jr @ out, Jr @ dq
        for part, limit in ((slice(0, 3), V), (slice(3, 6), W)):
            tol = 1e-3 * limit
            assert np.linalg.norm(sent[part]) <= np.linalg.norm(asked[part]) + tol + 1e-12
            if np.linalg.norm(asked[part]) > tol:
                assert sent[part] @ asked[part] >= -1e-12
        uneven = guard.stats.uneven_ticks
    assert uneven > 10, uneven                    # the uneven path was exercised, not only the scaled one


def test_target_with_no_scale_within_the_limit_takes_the_least_excess():
    """Target (-0.1, 0.2, 0) against a give of 0.3 along x: no scale reaches the limit. The least excess is
    s = 0.6 (|s t + g| = 0.268), not s = 0 (0.300, the give alone: the part of the target against it lost).
    Mutation caught: s = 0 where the interval is empty."""
    guard = SpeedGuard(V, W, np.full(7, 10.0), 0.001)
    t = np.array([-0.1, 0.2, 0, 0, 0, 0])
    give = np.array([0.3, 0, 0, 0, 0, 0])
    out = guard.target(t, give)
    assert np.allclose(out[:3], 0.6 * t[:3]) and np.linalg.norm(out[:3] + give[:3]) < 0.27


def test_a_command_a_rounding_outside_the_box_is_never_scaled_up():
    """The QP's post-check may leave dq a rounding outside the acceleration box (0.4699 against an edge of
    0.47): the guard must not answer with a scale above 1 (review of 0.3.5: 1.0002 dq)."""
    guard = SpeedGuard(V, W, np.full(7, 0.03) / 0.001, 0.001)
    J = np.eye(6, 7)
    last = np.zeros(7)
    last[0] = 0.5
    dq = np.zeros(7)
    dq[0] = 0.4699                                   # below last - step = 0.47
    measured = dq.copy()
    measured[0] += 0.2                               # give: 0.2 m/s, the hand predicted at 0.67
    out = guard.limit(dq, J, measured, last)
    assert abs(out[0]) <= abs(dq[0]) + 1e-15, out[0]


def test_a_non_finite_give_is_not_remembered():
    """A NaN measurement leaves the command alone and is not extrapolated from on the next tick (the
    prediction then is the new give itself). Mutation caught: the NaN stored as the last give."""
    guard = SpeedGuard(V, W, np.full(7, 1000.0), 0.001)
    J = np.eye(6, 7)
    dq = np.zeros(7)
    dq[0] = 0.2
    bad = dq.copy()
    bad[1] = np.nan
    assert guard.limit(dq, J, bad, dq) is dq
    measured = dq.copy()
    measured[0] += 0.05                              # 0.25 predicted: slowed to 0.185
    out = guard.limit(dq, J, measured, dq)
    assert abs(out[0] - (V - 0.05)) < 1e-9, out[0]
