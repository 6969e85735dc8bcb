"""A lapse component for the observation model, with the lapse rate inferred jointly with beta.

A person's push is explained by the model g with probability 1 - eps and is a random action with
probability eps (a slip, a misread scale, a noisy hand):

    P_eps(a | beta, x_e) = (1 - eps) g(a | beta, x_e) + eps u(a)

with u = 1/3 for the goal actions (more, less, stop: one of three at random) and 1/2 for a resume
("not done yet" or not). eps is not fixed: every hypothesis carries its own eps from a few levels, so
the posterior over (beta, eps) learns how well g explains this person (cf. Bobu et al. 2020,
"Quantifying hypothesis space misspecification in learning from human-robot demonstrations and
physical corrections": a confidence in the model inferred from how well it explains the corrections).
Pushes the model cannot explain move mass to large eps, where each push weighs little, so the belief
over beta widens instead of collapsing on a wrong target.

The levels and their prior weights say "most people mostly mean what they push" and are fixed a
priori, not fitted to any run: eps in {0.02, 0.15, 0.4, 0.7} with prior (0.4, 0.3, 0.2, 0.1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from belief.observation import GOAL_EQUIVALENT


@dataclass(frozen=True)
class LapsePrior:
    levels: tuple[float, ...] = (0.02, 0.15, 0.4, 0.7)
    weights: tuple[float, ...] = (0.4, 0.3, 0.2, 0.1)

    def __post_init__(self) -> None:
        if len(self.levels) != len(self.weights) or not self.levels:
            raise ValueError("lapse levels and weights must be non-empty and of equal length")
        if any(not 0.0 <= e < 1.0 for e in self.levels) or any(w < 0 for w in self.weights) or sum(self.weights) <= 0:
            raise ValueError(f"lapse levels must be in [0, 1) and weights >= 0, got {self}")

    @property
    def probabilities(self) -> np.ndarray:
        w = np.asarray(self.weights, float)
        return w / w.sum()


def uniform_share(action: str) -> float:
    """u(a): the probability of this action under a random push."""
    return 0.5 if GOAL_EQUIVALENT.get(action) == "resume" else 1.0 / 3.0


def with_lapse(likelihood: np.ndarray, eps: np.ndarray | float, action: str) -> np.ndarray:
    """(1 - eps) g + eps u, elementwise."""
    return (1.0 - eps) * likelihood + eps * uniform_share(action)
