"""Observation models P(action | beta, x_e): how a person's push depends on the gap to their target.

A push is classified into an action (``belief.actions``). A model maps the
normalised gap ``Delta = (beta - x_e) / beta`` to a probability for each
action given that the person pushed. "No push" is not an observation here:
its likelihood is 1 (the belief layer skips it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

GOAL_ACTIONS = ("more", "less", "stop")
# Shaking and tapping say "the flow stalled and I want more": for the goal they count as "resume".
# "resume" is a "more" push while no stream flows: it only says "not done yet".
GOAL_EQUIVALENT = {"more": "more", "less": "less", "stop": "stop", "resume": "resume", "shake": "resume",
                   "tap": "resume"}


class ObservationModel(Protocol):
    def likelihood(self, action: str, beta: np.ndarray, x_e: float) -> np.ndarray:
        """P(action | beta_i, x_e) for every hypothesis beta_i (same shape as ``beta``)."""


def normalised_gap(beta: np.ndarray, x_e: float) -> np.ndarray:
    """Delta = (beta - x_e) / beta: 1 at the start, 0 at the target, negative past it."""
    return (beta - x_e) / np.maximum(beta, 1e-9)


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))


class GapModel:
    """Shared ``likelihood`` of the gap models: subclasses give ``probabilities`` (more/less/stop while a
    stream flows) and ``resume`` (a more/shake/tap push while none flows)."""

    def probabilities(self, beta: np.ndarray, x_e: float) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def resume(self, d: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def likelihood(self, action: str, beta: np.ndarray, x_e: float) -> np.ndarray:
        beta = np.asarray(beta, float)
        if action == "none":
            return np.ones_like(beta)
        if action not in GOAL_EQUIVALENT:
            raise ValueError(f"unknown action {action!r} (allowed: none, {', '.join(GOAL_EQUIVALENT)})")
        kind = GOAL_EQUIVALENT[action]
        if kind == "resume":
            return self.resume(normalised_gap(beta, x_e))
        return self.probabilities(beta, x_e)[kind]


@dataclass(frozen=True)
class SigmoidGapModel(GapModel):
    """The paper's g: sigmoids of the gap with a noise floor.

    Scores: ``more = s(k (Delta - c_more))``, ``stop = s(k_stop (c_stop - Delta))``,
    ``less = s(k (Delta - c_stop)) s(k (c_more - Delta))``, normalised over the
    three, then mixed with the uniform distribution at rate ``noise`` so no
    action ever has probability 0 (a person is not perfectly rational).
    While no stream flows (or it stalled) the push is "resume" (a more/shake/tap push),
    with ``P = noise + (1 - noise) s(k_stop (Delta - c_resume))``: "not done yet".
    """

    slope: float = 40.0
    more_offset: float = 0.3
    stop_offset: float = 0.02
    stop_slope: float = 120.0    # a stop is a deliberate, precise signal: sharper than more/less
    resume_offset: float = 0.005  # "not done yet" is said down to a gap of about half a percent
    noise: float = 0.1

    def probabilities(self, beta: np.ndarray, x_e: float) -> dict[str, np.ndarray]:
        d = normalised_gap(np.asarray(beta, float), x_e)
        k = self.slope
        more = _sigmoid(k * (d - self.more_offset))
        stop = _sigmoid(self.stop_slope * (self.stop_offset - d))
        less = _sigmoid(k * (d - self.stop_offset)) * _sigmoid(k * (self.more_offset - d))
        total = more + stop + less
        n = len(GOAL_ACTIONS)
        return {a: self.noise / n + (1.0 - self.noise) * s / total
                for a, s in zip(GOAL_ACTIONS, (more, less, stop))}

    def resume(self, d: np.ndarray) -> np.ndarray:
        return self.noise + (1.0 - self.noise) * _sigmoid(self.stop_slope * (d - self.resume_offset))


@dataclass(frozen=True)
class BoltzmannGapModel(GapModel):
    """Boltzmann-rational person: P(a | beta, x_e) proportional to exp(rationality * U_a(Delta)).

    Utilities in units of the normalised gap: ``U_more = Delta - c_more``, ``U_stop = c_stop - Delta``,
    ``U_less = min(Delta - c_stop, c_more - Delta)`` (less is best between the two offsets). A large
    ``rationality`` approaches a perfectly rational person; ``noise`` mixes in uniform choice.
    "resume" (a more push with no stream) is ``P = noise + (1 - noise) s(rationality (Delta - c_stop))``.
    """

    rationality: float = 40.0
    more_offset: float = 0.3
    stop_offset: float = 0.02
    noise: float = 0.1

    def probabilities(self, beta: np.ndarray, x_e: float) -> dict[str, np.ndarray]:
        d = normalised_gap(np.asarray(beta, float), x_e)
        u = np.stack([d - self.more_offset, np.minimum(d - self.stop_offset, self.more_offset - d),
                      self.stop_offset - d])
        z = self.rationality * (u - u.max(axis=0))
        p = np.exp(z)
        p /= p.sum(axis=0)
        n = len(GOAL_ACTIONS)
        return {a: self.noise / n + (1.0 - self.noise) * p[i] for i, a in enumerate(GOAL_ACTIONS)}

    def resume(self, d: np.ndarray) -> np.ndarray:
        return self.noise + (1.0 - self.noise) * _sigmoid(self.rationality * (d - self.stop_offset))


MODELS = {"sigmoid": SigmoidGapModel, "boltzmann": BoltzmannGapModel}
