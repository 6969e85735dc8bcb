"""Classify the admittance twist over a short window into a discrete action.

Features (world-aligned twist at the lip, tilt axis = world x, positive tilt
pours):
- ``stop``:  mean upward speed v_z > ``stop_vz`` while the cup is not tilted forward, and the lift
  dominates the tilt-back (v_z > ``stop_lift_ratio_m`` |w_x|): the person lifts the cup back. A real
  hand's tilt push comes with a few newtons of incidental lift (``sim.hand``); a deliberate stop pull
  (14 N with 2.2 N m back) has v_z / |w_x| ~ 0.5 m, incidental lift on a tilt push stays below ~0.15 m.
- ``shake``: the lateral speed v_y changes sign at least ``shake_crossings`` times in the
  window with RMS above ``shake_rms``; the frequency is (sign changes - 1) / (2 x time from the
  first to the last change), which has no quantisation to the window length.
- ``tap``:   short impulses: every stretch with |v_z| above tap_peak/2 is shorter than ``tap_max_s``
  and at least one of them peaks above ``tap_peak`` (a held lift is a stop, not a tap).
- ``more`` / ``less``: mean tilt rate about x above ``tilt_rate`` / below ``-tilt_rate``, unless the
  window also moves sideways (v_y RMS above ``side_rms`` without the sign changes of a shake): a
  sideways shove, or the first half-swing of a shake, tilts the cup a little through the lever arm
  and is no tilt correction.
- ``none``:  the twist is exactly zero over the latest tick (no push), or nothing above applies.
A window holding a tick flagged as a disturbance by the admittance layer gives ``none``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ClassifierParams:
    window_s: float = 0.5
    decision_s: float = 0.1     # one action every decision_s (not every tick: pushes are correlated)
    stop_vz: float = 0.06
    tilt_rate: float = 0.05
    shake_rms: float = 0.03
    # Thresholds chosen on drawn realistic hands (tests/test_classifier_hands.py, 120 hands drawn like
    # studies/population.toml's), not on any scenario: lift 0.06 m/s (5.6 N through the 60 N s/m damping)
    # and ratio 0.2 m: tilt pushes read "stop" <= 5 %, stops read "stop" >= 85 % (was 10 % and 94 %); sideways
    # 0.06 m/s (5.6 N) is above a tilt push's incidental sideways force, below a shake's half-swing (~0.12 m/s RMS).
    stop_lift_ratio_m: float = 0.2
    side_rms: float = 0.06
    shake_crossings: int = 2
    tap_peak: float = 0.08
    tap_max_s: float = 0.15     # a knock is shorter than this above half its peak


@dataclass(frozen=True)
class ActionEvent:
    action: str
    frequency_hz: float = 0.0
    amplitude: float = 0.0


class PushClassifier:
    """Keeps a ring buffer of u_h and emits one action every ``decision_s``."""

    def __init__(self, params: ClassifierParams, dt: float) -> None:
        self.p = params
        self.dt = dt
        self.n = max(2, int(round(params.window_s / dt)))
        self.every = max(1, int(round(params.decision_s / dt)))
        self.buf = np.zeros((self.n, 6))
        self.valid = np.ones(self.n, bool)
        self.i = 0
        self.count = 0

    def push(self, uh: np.ndarray, disturbance: bool) -> ActionEvent | None:
        """Add one tick; every ``decision_s`` return the classified action (else None)."""
        self.buf[self.i] = uh
        self.valid[self.i] = not disturbance
        self.i = (self.i + 1) % self.n
        self.count += 1
        if self.count % self.every:
            return None
        recent = np.roll(np.arange(self.n), -self.i)[-self.every:]
        # No push lately, or a bump anywhere in the window (its after-swing is no correction either).
        if not np.any(self.buf[recent]) or not np.all(self.valid):
            return ActionEvent("none")
        return self.classify(self.buf[np.roll(np.arange(self.n), -self.i)])

    def classify(self, window: np.ndarray) -> ActionEvent:
        """Action for a window of twists (oldest first)."""
        p = self.p
        recent = window[-self.every:]
        vy = window[:, 1]
        strong = np.flatnonzero(np.abs(vy) > 0.2 * p.shake_rms)
        flips = strong[1:][np.sign(vy[strong[1:]]) != np.sign(vy[strong[:-1]])] if len(strong) > 1 else strong[:0]
        rms = float(np.sqrt(np.mean(vy ** 2)))
        if len(flips) >= p.shake_crossings and rms > p.shake_rms:
            span = (flips[-1] - flips[0]) * self.dt
            freq = (len(flips) - 1) / (2.0 * span) if span > 0 else 0.0
            return ActionEvent("shake", frequency_hz=freq, amplitude=rms * np.sqrt(2.0))
        wx = float(np.mean(recent[:, 3]))
        vz = float(np.mean(recent[:, 2]))
        if vz > p.stop_vz and wx < p.tilt_rate and vz > p.stop_lift_ratio_m * abs(wx):
            return ActionEvent("stop")
        pulses, longest = _pulses(np.abs(window[:, 2]), 0.5 * p.tap_peak, p.tap_peak, self.dt)
        if pulses >= 1 and longest <= p.tap_max_s:
            return ActionEvent("tap", amplitude=float(np.abs(window[:, 2]).max()))
        if rms > p.side_rms:
            return ActionEvent("none")
        if wx > p.tilt_rate:
            return ActionEvent("more")
        if wx < -p.tilt_rate:
            return ActionEvent("less")
        return ActionEvent("none")


def _pulses(x: np.ndarray, level: float, peak: float, dt: float) -> tuple[int, float]:
    """(number of stretches above ``level`` that reach ``peak``, longest stretch above ``level`` in s)."""
    above = np.concatenate([[False], x > level, [False]])
    edges = np.flatnonzero(above[1:] != above[:-1])
    starts, ends = edges[::2], edges[1::2]
    # A stretch already running when the window opens, or still running when it closes, is not a knock.
    keep = (starts > 0) & (ends < len(x))
    starts, ends = starts[keep], ends[keep]
    if len(starts) == 0:
        return 0, 0.0
    count = sum(1 for a, b in zip(starts, ends) if x[a:b].max() > peak)
    return count, float(np.max(ends - starts) * dt)
