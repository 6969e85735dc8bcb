"""The robot's online estimate of how fast the real material flows against its nominal law.

The world's material differs from the robot's nominal model (Beverloo C, discharge coefficient, density
by +-30 % in the studies), and the stop prediction drifts with it. The scale says how fast the material
really comes: ``y`` = measured outflow (g/s, the observer's rate), ``phi`` = the nominal law's outflow
for the state the material left the cup in (delayed by the time in flight and the scale's lag), and
``y ~ g phi``. The gain ``g`` is an exponentially weighted least-squares fit through the origin with a
prior:

    g = (w0 g0 + sum_k lambda^(n-k) phi_k y_k / phi_ref) / (w0 + sum_k lambda^(n-k) phi_k^2 / phi_ref)

i.e. recursive least squares with forgetting factor lambda = exp(-dt / memory_s). Samples count only
while the stream is steady and really flowing (nominal rate above ``min_rate_g_s``, no stall, measured
at least ``jam_share`` of nominal: a jam is not a slower material, nominal rate steady within
``steady_share`` over the filter's lag). Constants, chosen a priori: the prior weighs like
``prior_s`` = 2 s of steady flow at ``phi_ref`` = 10 g/s, the memory is 20 s (a material does not change
within a pour; the nominal law's error varies slowly with the fill), the gain stays within [0.5, 2].
It carries over the pours of a session (same material).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class FlowGainEstimator:
    prior_gain: float = 1.0
    prior_s: float = 2.0
    phi_ref_g_s: float = 10.0
    memory_s: float = 20.0
    min_rate_g_s: float = 3.0
    jam_share: float = 0.3
    steady_share: float = 0.15
    lo: float = 0.5
    hi: float = 2.0
    gain: float = 1.0
    samples: int = 0
    _sxy: float = 0.0
    _sxx: float = 0.0
    _last_phi: float = 0.0

    def __post_init__(self) -> None:
        self.gain = self.prior_gain

    def update(self, measured_g_s: float, nominal_g_s: float, stalled: bool, dt: float) -> float:
        """One tick; returns the current gain."""
        steady = abs(nominal_g_s - self._last_phi) <= self.steady_share * max(nominal_g_s, 1e-9) * dt / 0.05
        self._last_phi = nominal_g_s
        ok = (math.isfinite(measured_g_s) and nominal_g_s > self.min_rate_g_s and not stalled and steady
              and measured_g_s >= self.jam_share * nominal_g_s)
        lam = math.exp(-dt / self.memory_s)
        self._sxy *= lam
        self._sxx *= lam
        if ok:
            x = nominal_g_s / self.phi_ref_g_s
            self._sxy += x * measured_g_s / self.phi_ref_g_s * dt
            self._sxx += x * x * dt
            self.samples += 1
        w0 = self.prior_s
        g = (w0 * self.prior_gain + self._sxy) / (w0 + self._sxx)
        self.gain = min(max(g, self.lo), self.hi)
        return self.gain
