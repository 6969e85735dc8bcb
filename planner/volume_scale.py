"""The robot's online estimate of how much room its material takes: a volume scale v, with the flow gain.

The robot turns the cup's contents (grams) into a volume with its nominal density; the head over the lip,
and the onset tilt with it, follow from that volume. A material 8 % lighter than nominal fills the cup 8 %
higher: the stream starts ~3 degrees earlier, and near the onset it flows several times faster than the
model says (measured: the model 0 g/s while 9.4 g/s left the cup, population 0.3.6 person 17, water 7.5 %
lighter than nominal). A flow gain (``planner.flow_gain``) cannot fix that: it scales the model's zero to
zero. Here v = (real volume per gram) / (nominal volume per gram) is inferred on a grid, each grid value
with its own least-squares flow gain g_v (the fit of ``planner.flow_gain``):

    log L(v) = - sum_k c (y_k - g_v phi_v,k)^2 / (2 s_k^2),   s_k = s0 + s_r y_k

with y_k the measured stream (the observer's rate), phi_v,k the nominal law's stream for contents scaled
by v at the tilt the material left the cup at (``delay_s`` earlier), c = sample_s / corr_s (the rate
filter makes neighbouring samples alike) and forgetting over ``memory_s``. Samples count while a stream
is measured (y >= ``min_measured_g_s``: an idle or jammed cup says nothing about v), the observer flags
no stall and the tilt is steady. No v makes the contents fill more than 98 % of the cup. The robot plans with the posterior mean of v, snapped to the grid, and that value's gain.

Every model function is used with "effective contents" v x grams: the head and the onset are then those
of the real volume, and a mass or a rate the model returns is divided by v (``effective`` / ``true``).

Constants, chosen a priori (not fitted to any population): v on 21 log-spaced points in [0.85, 1/0.85]
(a bulk density known to about +-15 %; 1 is the middle point), flat prior; s0 = 1 g/s (the rate filter's noise on a 0.05 g scale),
s_r = 0.15 (the law's own error), corr_s = 0.2 s (the rate filter's window), a sample every 20 ms, tilt
steady within 0.1 rad/s; the memory, gain prior and gain bounds of ``planner.flow_gain``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from planner.flow_gain import FlowGainEstimator
from planner.pour_model import PourModelParams, mass_rate

_FG = FlowGainEstimator      # the gain's prior, memory and bounds are the flow gain's


@dataclass
class VolumeScaleEstimator:
    model: PourModelParams
    lo: float = 0.85
    hi: float = 1.0 / 0.85
    points: int = 21
    s0_g_s: float = 1.0
    s_rel: float = 0.15
    corr_s: float = 0.2
    sample_s: float = 0.02
    delay_s: float = 0.45              # planner.api.PourObserver.measure_delay_s: when a change shows
    steady_rad_s: float = 0.1
    min_measured_g_s: float = 1.0
    memory_s: float = _FG.memory_s
    prior_gain: float = _FG.prior_gain
    prior_s: float = _FG.prior_s       # the prior weighs like 2 s of flow at phi_ref
    phi_ref_g_s: float = _FG.phi_ref_g_s
    gain_lo: float = _FG.lo
    gain_hi: float = _FG.hi
    samples: int = 0
    scale: float = 1.0                 # the estimate the robot plans with (a grid value)
    gain: float = 1.0
    _history: deque = field(default_factory=deque)
    _next_t: float = -math.inf

    def __post_init__(self) -> None:
        self.grid = np.geomspace(self.lo, self.hi, self.points)
        self.grid[np.argmin(np.abs(np.log(self.grid)))] = 1.0
        self.scale = 1.0
        self._full_g = 0.98 * self.model.density_kg_m3 * math.pi * self.model.cup_radius_m ** 2 \
            * self.model.cup_height_m * 1000.0
        self.loglik = np.zeros(self.points)
        self._sxy = np.zeros(self.points)
        self._sxx = np.zeros(self.points)
        self.gain = self.prior_gain
        # The law's compiled twin (planner.compiled_flow) loads its signature from numba's disk cache on its
        # first call, ~5 ms here: made now, at start-up, not at the first sample of a stream in the middle of
        # a pour, where it made a paced run miss ~15 deadlines in a row (session 27).
        self.nominal_g_s(max(0.5 * self._full_g, 20.0), 1.0)       # (the law runs above 10 g)

    @property
    def next_t(self) -> float:
        """When the next sample is taken: ``update`` before it changes nothing of its own and hands back its
        (scale, gain) as they are."""
        return self._next_t

    def gains(self) -> np.ndarray:
        g = (self.prior_s * self.prior_gain + self._sxy) / (self.prior_s + self._sxx)
        return np.clip(g, self.gain_lo, self.gain_hi)

    def posterior(self) -> np.ndarray:
        w = np.exp(self.loglik - self.loglik.max())
        return w / w.sum()

    def capped(self, cup_g: float) -> np.ndarray:
        """The grid, each value capped where it would fill more than 98 % of the cup with ``cup_g``."""
        return np.minimum(self.grid, self._full_g / max(cup_g, 1e-9))

    def nominal_g_s(self, cup_g: float, tilt: float) -> np.ndarray:
        """The nominal law's stream (g/s, true grams) for every v of the grid."""
        if cup_g <= 10.0:
            return np.zeros(self.points)
        return np.array([1000.0 * float(mass_rate(self.model, v * cup_g / 1000.0, tilt, 0.0)) / v
                         for v in self.capped(cup_g)])

    def update(self, t: float, measured_g_s: float, tilt: float, cup_g: float,
               stalled: bool = False) -> tuple[float, float]:
        """One tick (a sample every ``sample_s``); returns (volume scale, flow gain) to plan with."""
        if t < self._next_t:
            return self.scale, self.gain
        self._next_t = t + self.sample_s
        self._history.append((t, tilt, cup_g))
        while len(self._history) > 2 and self._history[1][0] <= t - self.delay_s:
            self._history.popleft()
        t_then, tilt_then, cup_then = self._history[0]
        if t - t_then < self.delay_s - self.sample_s or len(self._history) < 2:
            return self.scale, self.gain
        t_next, tilt_next, _ = self._history[1]
        steady = abs(tilt_next - tilt_then) <= self.steady_rad_s * max(t_next - t_then, 1e-9)
        lam = math.exp(-self.sample_s / self.memory_s)
        self._sxy *= lam
        self._sxx *= lam
        self.loglik *= lam
        if steady and not stalled and math.isfinite(measured_g_s) and measured_g_s >= self.min_measured_g_s:
            phi = self.nominal_g_s(cup_then, tilt_then)
            g = self.gains()
            s = self.s0_g_s + self.s_rel * measured_g_s
            self.loglik -= (self.sample_s / self.corr_s) * (measured_g_s - g * phi) ** 2 / (2.0 * s * s)
            x = phi / self.phi_ref_g_s
            self._sxy += x * measured_g_s / self.phi_ref_g_s * self.sample_s
            self._sxx += x * x * self.sample_s
            self.samples += 1
            post = self.posterior()
            mean_log = float(post @ np.log(self.grid))
            k = int(np.argmin(np.abs(np.log(self.grid) - mean_log)))
            self.scale, self.gain = float(self.capped(cup_g)[k]), float(self.gains()[k])
        return self.scale, self.gain
