"""What the cup's motion does to a jammed granular stream: sustained shaking, or single knocks.

The world's un-jam law (``sim.cup.step_pour``) has two inputs, told apart here by physics, not by what the
robot or the person meant to do:

- **Shaking** is a sustained oscillation: arches in a discharging silo break under vibration at a rate that
  grows with the vibration's dimensionless acceleration, over many cycles (Mankoc et al. 2009, Phys. Rev. E
  80, 011309; Janda et al. 2009, EPL 87, 24002; Lozano et al. 2012, Phys. Rev. Lett. 109, 068001). An axis of
  the cup's acceleration oscillates when its sign has reversed at least ``SHAKE_REVERSALS`` times within
  ``SHAKE_WINDOW_S`` (1.5 cycles: 2.5 Hz and up), each reversal between values beyond half the shake
  threshold (so sensor-level noise and slow sways do not count), and the oscillation is sustained: the
  axis spends at least ``SHAKE_DUTY`` of the time beyond that level (a sine spends 2/3 of it there, a
  train of 80 ms knocks a quarter second apart a fifth: pulses with rests between are knocks, not a
  vibration). The shake amplitude is then the peak-held |acceleration| of that axis (0.3 s decay, as
  before); without an oscillating axis it is zero, so a steady push or a knock is no shaking however hard.
- **A knock** (a tap) is one short pulse: a stretch of |acceleration| above the tap threshold that ends
  within ``KNOCK_MAX_S``; it counts once, when it ends, with its peak. A longer stretch is a shove, not a
  knock, and the peaks of a shake (while an axis oscillates) are the shake, not knocks on top of it.

The numbers are this project's modelling choices within those observations: 0.6 s and 3 reversals make a
robot's or a hand's 3-8 Hz shake count within its first cycles and a 1-2 Hz sway not; 60 ms is the
duration of a knock against a rigid cup (a hand's or a robot's tap in this simulation lasts 20-50 ms).
Before this module (versions <= 0.3.2) any acceleration above the shake threshold counted as shaking, so
a 3-5 m/s^2 tap freed the stream as a shake would.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

SHAKE_WINDOW_S = 0.6
SHAKE_REVERSALS = 3
SHAKE_DUTY = 0.5              # share of time beyond half the threshold (exponential average over half the window)
KNOCK_MAX_S = 0.06
ENVELOPE_DECAY_S = 0.3


@dataclass
class Agitation:
    """Per-tick detector of shaking (amplitude, m/s^2) and knocks (peak, m/s^2) from the cup's
    acceleration vector (world frame)."""

    shake_threshold_mps2: float
    tap_threshold_mps2: float
    t: float = 0.0
    _sign: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _reversals: tuple = field(default_factory=lambda: (deque(), deque(), deque()))
    _envelope: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _duty: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _above_since: float | None = None
    _above_peak: float = 0.0

    def reset(self) -> None:
        """Forget the motion so far (a new pour, the cup at rest)."""
        self._sign[:] = 0.0
        for q in self._reversals:
            q.clear()
        self._envelope[:] = 0.0
        self._duty[:] = 0.0
        self._above_since, self._above_peak = None, 0.0

    def update(self, accel: np.ndarray, dt: float) -> tuple[float, float]:
        """One tick: (shake amplitude, peak of a knock that ended now or 0)."""
        self.t += dt
        a = np.asarray(accel, float)
        self._envelope = np.maximum(np.abs(a), self._envelope * math.exp(-dt / ENVELOPE_DECAY_S))
        arm = 0.5 * self.shake_threshold_mps2
        beyond = np.abs(a) > arm
        self._duty += (1.0 - math.exp(-dt / (0.5 * SHAKE_WINDOW_S))) * (beyond - self._duty)
        shake = 0.0
        for k in range(3):
            s = 1.0 if a[k] > arm else (-1.0 if a[k] < -arm else 0.0)
            q = self._reversals[k]
            if s != 0.0:
                if self._sign[k] != 0.0 and s != self._sign[k]:
                    q.append(self.t)
                self._sign[k] = s
            while q and q[0] < self.t - SHAKE_WINDOW_S:
                q.popleft()
            if len(q) >= SHAKE_REVERSALS and self._duty[k] >= SHAKE_DUTY:
                shake = max(shake, float(self._envelope[k]))
        if shake > 0.0:                 # the peaks of a shake are the shake, not knocks on top of it
            self._above_since = None
            return shake, 0.0
        return shake, self._knock(float(np.linalg.norm(a)))

    def _knock(self, magnitude: float) -> float:
        if magnitude > self.tap_threshold_mps2:
            if self._above_since is None:
                self._above_since, self._above_peak = self.t, 0.0
            self._above_peak = max(self._above_peak, magnitude)
            return 0.0
        if self._above_since is None:
            return 0.0
        lasted = self.t - self._above_since
        self._above_since = None
        return self._above_peak if lasted <= KNOCK_MAX_S else 0.0
