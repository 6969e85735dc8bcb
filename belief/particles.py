"""Weighted-particle belief over the target amount beta (grams), and an exact grid twin.

Both keep log-weights, normalise after every update and expose the same
summaries (mean, quantiles, mass in a band, ESS), so either can sit under
the planner. The particle filter resamples systematically with a small
jitter when ESS < N/2 and mixes a small share of the prior back in, so a
person who changes their mind can still be followed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from belief.observation import ObservationModel


def _normalise_log(logw: np.ndarray) -> np.ndarray:
    m = np.max(logw)
    w = np.exp(logw - m)
    return logw - (m + np.log(np.sum(w)))


@dataclass(frozen=True)
class BeliefSummary:
    mean: float
    p05: float
    p95: float
    ess: float


class _WeightedSet:
    """Shared summaries of a weighted set of hypotheses ``self.beta`` with log-weights ``self.logw``."""

    beta: np.ndarray
    logw: np.ndarray

    @property
    def weights(self) -> np.ndarray:
        return np.exp(self.logw)

    @property
    def ess(self) -> float:
        w = self.weights
        return float(1.0 / np.sum(w * w))

    def mean(self) -> float:
        return float(np.sum(self.weights * self.beta))

    def quantile(self, q: float) -> float:
        return self.quantiles((q,))[0]

    def quantiles(self, qs: tuple[float, ...]) -> list[float]:
        """Weighted quantiles from one sort."""
        order = np.argsort(self.beta, kind="stable")
        cdf = np.cumsum(self.weights[order])
        b = self.beta[order]
        return [float(b[min(np.searchsorted(cdf, q), len(cdf) - 1)]) for q in qs]

    def mass_within(self, center: float, rel: float) -> float:
        """Posterior mass with |beta - center| <= rel * center."""
        return float(np.sum(self.weights[np.abs(self.beta - center) <= rel * center]))

    def summary(self) -> BeliefSummary:
        p05, p95 = self.quantiles((0.05, 0.95))
        return BeliefSummary(self.mean(), p05, p95, self.ess)

    def compressed(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """K equal-mass bins of the sorted hypotheses: (bin means, bin masses). Keeps the mean exactly.

        Within a bin of width ``w_bin`` the points are replaced by their mean, so any expected cost with a
        Lipschitz-continuous derivative changes by at most ``L/2 * w_bin^2`` times the bin mass.
        """
        order = np.argsort(self.beta, kind="stable")
        b, w = self.beta[order], self.weights[order]
        cdf = np.cumsum(w)
        edges = np.unique(np.concatenate([[0], np.searchsorted(cdf, np.linspace(0.0, 1.0, k + 1)[1:-1]) + 1]))
        edges = edges[edges < len(b)]
        masses = np.add.reduceat(w, edges)
        sums = np.add.reduceat(w * b, edges)
        keep = masses > 0
        pts, ms = sums[keep] / masses[keep], masses[keep]
        return pts, ms / ms.sum()


class ParticleBelief(_WeightedSet):
    """Particles beta_i on [lo, hi] with log-weights."""

    def __init__(self, lo: float, hi: float, n: int, rng: np.random.Generator, jitter_rel: float = 0.01,
                 prior_mix: float = 0.01) -> None:
        if not (0 < lo < hi) or n < 1:
            raise ValueError(f"belief needs 0 < lo < hi and n >= 1, got lo={lo}, hi={hi}, n={n}")
        self.lo, self.hi, self.n = float(lo), float(hi), int(n)
        self.rng = rng
        self.jitter_rel = jitter_rel
        self.prior_mix = prior_mix
        self.beta = rng.uniform(lo, hi, n)
        self.logw = np.full(n, -np.log(n))
        self.resamples = 0

    def update(self, model: ObservationModel, action: str, x_e: float) -> None:
        """Bayes: w_i <- w_i P(action | beta_i, x_e); 'none' leaves the weights bit-identical."""
        if action == "none":
            return
        lik = model.likelihood(action, self.beta, x_e)
        self.logw = _normalise_log(self.logw + np.log(np.maximum(lik, 1e-300)))
        if self.ess < 0.5 * self.n:
            self.resample()

    def resample(self) -> None:
        """Systematic resampling, jitter (roughening), and a small share drawn fresh from the prior."""
        w = self.weights
        positions = (self.rng.random() + np.arange(self.n)) / self.n
        idx = np.minimum(np.searchsorted(np.cumsum(w), positions), self.n - 1)
        beta = self.beta[idx]
        beta = beta + self.jitter_rel * (self.hi - self.lo) * 0.1 * self.rng.standard_normal(self.n)
        fresh = self.rng.random(self.n) < self.prior_mix
        beta[fresh] = self.rng.uniform(self.lo, self.hi, int(fresh.sum()))
        self.beta = np.clip(beta, self.lo, self.hi)
        self.logw = np.full(self.n, -np.log(self.n))
        self.resamples += 1


class GridBelief(_WeightedSet):
    """Exact Bayes on a fine uniform grid of beta: the reference for tests, selectable in scenarios."""

    def __init__(self, lo: float, hi: float, n: int = 2001) -> None:
        if not (0 < lo < hi) or n < 2:
            raise ValueError(f"grid needs 0 < lo < hi and n >= 2, got lo={lo}, hi={hi}, n={n}")
        self.lo, self.hi, self.n = float(lo), float(hi), int(n)
        self.beta = np.linspace(lo, hi, n)
        self.logw = np.full(n, -np.log(n))
        self.resamples = 0

    def update(self, model: ObservationModel, action: str, x_e: float) -> None:
        if action == "none":
            return
        lik = model.likelihood(action, self.beta, x_e)
        self.logw = _normalise_log(self.logw + np.log(np.maximum(lik, 1e-300)))
