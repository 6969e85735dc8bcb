"""The simulated hand (sim/hand.py): each error term against its own law, and the ideal hand untouched."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.hand import LEVER_M, Hand, HandParams

DT = 0.001
PUSH = np.array([0.0, 0.0, 0.0, 1.6, 0.0, 0.0])          # a "more": torque about the tilt axis
SIZE = 1.6 / LEVER_M


def _quiet(**kw) -> HandParams:
    """A realistic hand with every error term off except those given."""
    base = dict(kind="realistic", rise_s=1e-9, jitter_deg=0.0, off_axis=0.0, grip_load_n=0.0, tremor_share=0.0)
    return HandParams(**{**base, **kw})


def test_ideal_hand_passes_the_push_through_and_draws_nothing():
    rng = np.random.default_rng(5)
    state = rng.bit_generator.state
    hand = Hand(HandParams(), DT, rng)
    for i in range(100):
        assert hand.apply("more", PUSH, i * DT, SIZE) is PUSH
    assert rng.bit_generator.state == state


def test_ramp_is_first_order_in_both_directions():
    """Catches a hand that steps (level 1 at once) or ramps linearly."""
    tau = 0.08
    hand = Hand(_quiet(rise_s=tau), DT, np.random.default_rng(0))
    for n in range(1, 301):
        w = hand.apply("more", PUSH, n * DT, SIZE)
        assert w[3] == pytest.approx(1.6 * (1 - (1 - DT / tau) ** n), rel=1e-9)
    top = hand.level
    for n in range(1, 101):
        w = hand.apply("none", PUSH, 0.3 + n * DT, SIZE)
        assert w[3] == pytest.approx(1.6 * top * (1 - DT / tau) ** n, rel=1e-9, abs=1e-12)


def test_tremor_has_its_frequency_and_share():
    """Catches a tremor at the wrong frequency or scaled by the wrong size."""
    hz, share = 10.0, 0.05
    hand = Hand(_quiet(tremor_hz=hz, tremor_share=share), DT, np.random.default_rng(1))
    w = np.array([hand.apply("more", PUSH, i * DT, SIZE) for i in range(4000)])
    resid = w - PUSH
    amp = np.linalg.norm(resid * np.array([1, 1, 1, 1 / LEVER_M, 1 / LEVER_M, 1 / LEVER_M]), axis=1).max()
    assert amp == pytest.approx(share * SIZE, rel=1e-3)
    spectrum = np.abs(np.fft.rfft(resid[:, 0]))
    freqs = np.fft.rfftfreq(len(resid), DT)
    assert freqs[np.argmax(spectrum)] == pytest.approx(hz, abs=0.3)


def test_direction_jitter_rotates_without_scaling():
    """A rotation keeps the push's size; the angle off the intended axis has RMS sigma * sqrt(2/3) for a
    uniformly random rotation axis (sin(phi/2) = sin(theta/2) sin(alpha), E[sin^2 alpha] = 2/3)."""
    sigma = 8.0
    rng = np.random.default_rng(2)
    angles = []
    for k in range(3000):
        hand = Hand(_quiet(jitter_deg=sigma), DT, rng)
        w = hand.apply("more", PUSH, 0.0, SIZE)
        assert np.linalg.norm(w[3:]) == pytest.approx(1.6, rel=1e-12)
        angles.append(math.degrees(math.acos(np.clip(w[3] / 1.6, -1, 1))))
    assert np.sqrt(np.mean(np.square(angles))) == pytest.approx(sigma * math.sqrt(2 / 3), rel=0.05)


def test_grip_load_and_off_axis_parts():
    rng = np.random.default_rng(3)
    hand = Hand(_quiet(grip_load_n=0.8), DT, rng)
    assert hand.apply("more", PUSH, 0.0, SIZE)[2] == pytest.approx(-0.8)
    assert hand.apply("none", PUSH, 0.001, SIZE)[2] == pytest.approx(0.0)   # off the cup with rise ~ 0
    offs = []
    for _ in range(2000):
        hand = Hand(_quiet(off_axis=0.15), DT, rng)
        offs.append(hand.apply("more", PUSH, 0.0, SIZE) - PUSH)
    offs = np.array(offs)
    assert np.std(offs[:, 0]) == pytest.approx(0.15 * SIZE, rel=0.06)          # force part, N
    assert np.std(offs[:, 4]) == pytest.approx(0.15 * SIZE * LEVER_M, rel=0.06)  # torque part, N m
    assert abs(np.mean(offs[:, 0])) < 4 * 0.15 * SIZE / math.sqrt(len(offs))


def test_a_new_push_draws_a_new_error_and_a_held_push_keeps_it():
    """A held push keeps its rotation and offset; the next push gets new ones (a hand that drew its error
    once for its lifetime would give the second push the first one's rotation and offset: caught)."""
    hand = Hand(_quiet(jitter_deg=10.0, off_axis=0.2), DT, np.random.default_rng(4))
    a = hand.apply("more", PUSH, 0.0, SIZE)
    rot, off = hand._rot.copy(), hand._off.copy()
    assert np.array_equal(hand.apply("more", PUSH, DT, SIZE), a)
    b = hand.apply("less", -PUSH, 2 * DT, SIZE)
    same_error = np.concatenate([rot @ -PUSH[:3], rot @ -PUSH[3:]]) + off
    assert not np.allclose(b, same_error)
    assert not np.allclose(hand._rot, rot) and not np.allclose(hand._off, off)
