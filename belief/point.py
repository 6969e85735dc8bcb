"""One-number "beliefs" for the baselines: a fixed guess and an online point estimate of beta.

Both expose the summaries of a weighted set (mean, quantiles, mass in a band, ``compressed``), so the
same planner, primitives, QP and admittance run under them; only what is learnt from a push differs.

``PointEstimate`` is the online-learning baseline of physical HRI (Bajcsy et al., CoRL 2017,
"Learning Robot Objectives from Physical Human Interaction"; Losey et al., IJRR 2022, "Physical
interaction as communication"): keep one estimate theta and, on every correction, step it in the
direction the correction implies, theta <- theta + alpha (Phi(xi_h) - Phi(xi_r)). For a target amount
the feature difference a push implies is its sign; the step is a fixed share of the prior range:

- ``more`` / ``resume`` (pour more): beta <- max(beta, x_e) + alpha R
- ``less`` (slow down, nearly there): beta <- max(x_e, beta - alpha R / 2)
- ``stop``: beta <- x_e (the person says "this is it")

with R = prior range and alpha = ``step_share`` (0.05: 15 g on a 300 g range), chosen a priori as a
few per cent of the range, as in those papers' fixed learning rates; it is not tuned on any run.
"""

from __future__ import annotations

import numpy as np

from belief.observation import GOAL_EQUIVALENT
from belief.particles import BeliefSummary


class _Point:
    """A single hypothesis with all the mass: the summaries of a weighted set, degenerate."""

    def __init__(self, lo: float, hi: float, value: float) -> None:
        if not (0 < lo < hi):
            raise ValueError(f"point belief needs 0 < lo < hi, got lo={lo}, hi={hi}")
        self.lo, self.hi = float(lo), float(hi)
        self.value = float(np.clip(value, lo, hi))
        self.resamples = 0
        self.rejected_updates = 0

    @property
    def beta(self) -> np.ndarray:
        return np.array([self.value])

    @property
    def weights(self) -> np.ndarray:
        return np.ones(1)

    @property
    def logw(self) -> np.ndarray:
        return np.zeros(1)

    @property
    def ess(self) -> float:
        return 1.0

    def mean(self) -> float:
        return self.value

    def quantile(self, q: float) -> float:
        return self.value

    def quantiles(self, qs: tuple[float, ...]) -> list[float]:
        return [self.value for _ in qs]

    def mass_within(self, center: float, rel: float) -> float:
        return 1.0 if abs(self.value - center) <= rel * center else 0.0

    def compressed(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self.beta, self.weights

    def summary(self) -> BeliefSummary:
        return BeliefSummary(self.value, self.value, self.value, 1.0)


class FixedGuess(_Point):
    """The ``fixed`` baseline: the prior's mean, never changed by a push."""

    def __init__(self, lo: float, hi: float) -> None:
        super().__init__(lo, hi, 0.5 * (lo + hi))

    def update(self, model, action: str, x_e: float) -> None:
        return None


class PointEstimate(_Point):
    """The ``point_estimate`` baseline: one estimate of beta, stepped by each push (module docstring)."""

    def __init__(self, lo: float, hi: float, step_share: float = 0.05) -> None:
        super().__init__(lo, hi, 0.5 * (lo + hi))
        self.step = step_share * (hi - lo)

    def update(self, model, action: str, x_e: float) -> None:
        """Step the estimate in the direction the push implies; ``none`` and unknown actions change nothing."""
        kind = GOAL_EQUIVALENT.get(action)
        if kind in ("more", "resume"):
            new = max(self.value, x_e) + self.step
        elif kind == "less":
            new = max(x_e, self.value - 0.5 * self.step)
        elif kind == "stop":
            new = x_e
        else:
            return
        self.value = float(np.clip(new, self.lo, self.hi))
