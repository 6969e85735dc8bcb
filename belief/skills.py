"""Categorical posterior over the skill (primitive) the person wants, and its inferred parameters.

Evidence: classified actions (a shake push raises "shake", a tap raises "tap",
more/less raise "pour", stop raises "stop") and the material response (a
stalled flow while tilted raises shake and tap alike). Counts decay with a time
constant so old evidence fades; the posterior is the normalised
Dirichlet mean.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SKILLS = ("pour", "shake", "tap", "stop")
_EVIDENCE = {"more": "pour", "less": "pour", "stop": "stop", "shake": "shake", "tap": "tap"}


@dataclass
class SkillBelief:
    prior: tuple[float, ...] = (2.0, 0.5, 0.5, 0.5)
    decay_s: float = 20.0
    counts: np.ndarray = field(default=None)  # type: ignore[assignment]
    shake_hz: float = 3.0
    shake_amplitude: float = 0.0

    def __post_init__(self) -> None:
        if self.counts is None:
            self.counts = np.array(self.prior, float)

    def observe_action(self, action: str, dt: float, frequency_hz: float = 0.0, amplitude: float = 0.0) -> None:
        self._decay(dt)
        if action in _EVIDENCE:
            self.counts[SKILLS.index(_EVIDENCE[action])] += 1.0
        if action == "shake" and frequency_hz > 0:
            self.shake_hz = 0.8 * self.shake_hz + 0.2 * frequency_hz
            self.shake_amplitude = 0.8 * self.shake_amplitude + 0.2 * amplitude

    def observe_stall(self, dt: float, rate_per_s: float = 0.5) -> None:
        """The flow stalled while tilted for ``dt`` seconds: an un-jamming skill becomes more plausible
        than pouring on. The stall does not say which one (shake and tap rise alike); the person does."""
        self._decay(dt)
        self.counts[SKILLS.index("shake")] += rate_per_s * dt
        self.counts[SKILLS.index("tap")] += rate_per_s * dt

    def _decay(self, dt: float) -> None:
        base = np.array(self.prior, float)
        self.counts = base + (self.counts - base) * np.exp(-dt / self.decay_s)

    def posterior(self) -> dict[str, float]:
        p = self.counts / self.counts.sum()
        return dict(zip(SKILLS, map(float, p)))
