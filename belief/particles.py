"""Weighted-particle belief over the target amount beta (grams), and an exact grid twin.

The grid keeps log-weights (exact reference); the particles keep linear weights (fast). Both
normalise after every update and expose the same
summaries (mean, quantiles, mass in a band, ESS), so either can sit under
the planner. The particle filter resamples systematically with a small
jitter when ESS < N/2 and nothing else: it is the Bayes rule on samples.
No fresh prior particles are mixed in: later pushes cannot remove such mass
(a stop says nothing about targets below it), so it pulls the belief off the
exact posterior. A change of mind is still followed, as closely as the exact
posterior follows it: the model's noise floor keeps every weight positive
and jitter spreads the survivors (both tested against the exact grid).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from belief.kernels import ExactKernel, SigmoidKernel, kernel_for
from belief.lapse import LapsePrior, uniform_share
from belief.observation import GOAL_EQUIVALENT, ObservationModel
from belief.pace import JointPaceParams


def _normalise_log(logw: np.ndarray) -> np.ndarray:
    m = np.max(logw)
    w = np.exp(logw - m)
    return logw - (m + np.log(np.sum(w)))


def mass_within(beta: np.ndarray, weights: np.ndarray, center: float, rel: float) -> float:
    """The mass of the weighted hypotheses with |beta - center| <= rel * center (of any belief's beta and
    weights, or copies of them: scenarios.runner computes its record from copies, off the record's tick)."""
    return float(np.sum(weights[np.abs(beta - center) <= rel * center]))


@dataclass(frozen=True)
class BeliefSummary:
    mean: float
    p05: float
    p95: float
    ess: float


class _Memo:
    """The belief's costlier summaries (a sort or a pass over all N hypotheses), each kept with copies of the
    arrays it was computed from and given again while those arrays hold the same numbers. Compared by
    content, not by a version counter, so no path that changes the belief (an update, a resample, a jitter,
    a move) can leave a stale answer; a compare is ~1 us per 1000 hypotheses against a sort's ~25. Why: the
    planner asks for them at 10 Hz (inside the 1 kHz tick in lockstep, in its after_tick with a planner
    process), and between pushes the belief does not change (0.4.6, ``pour run --realtime``: ~0.5 ms of a
    replan tick)."""

    def __init__(self) -> None:
        self._entries: dict[str, tuple[list[np.ndarray], object]] = {}

    def get(self, key: str, arrays: tuple[np.ndarray, ...], compute):
        hit = self._entries.get(key)
        if hit is not None and all(a.shape == b.shape and np.array_equal(a, b) for a, b in zip(arrays, hit[0])):
            return hit[1]
        value = compute()
        self._entries[key] = ([np.array(a, copy=True) for a in arrays], value)
        return value


class _WeightedSet:
    """Shared summaries of a weighted set of hypotheses ``self.beta`` (kept in ascending order, so
    quantiles and compression need no sort) with log-weights ``self.logw``."""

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
        """Weighted quantiles (beta is sorted)."""
        cdf = np.cumsum(self.weights)
        return [float(self.beta[min(np.searchsorted(cdf, q), len(cdf) - 1)]) for q in qs]

    def mass_within(self, center: float, rel: float) -> float:
        """Posterior mass with |beta - center| <= rel * center."""
        return mass_within(self.beta, self.weights, center, rel)

    def summary(self) -> BeliefSummary:
        p05, p95 = self.quantiles((0.05, 0.95))
        return BeliefSummary(self.mean(), p05, p95, self.ess)

    def compressed(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """K equal-mass bins of the sorted hypotheses: (bin means, bin masses). Keeps the mean exactly.

        Within a bin of width ``w_bin`` the points are replaced by their mean, so any expected cost with a
        Lipschitz-continuous derivative changes by at most ``L/2 * w_bin^2`` times the bin mass.
        """
        b, w = self.beta, self.weights
        pts, ms = self._memo.get(f"compressed{k}", (b, w), lambda: self._compressed(b, w, k))
        return pts.copy(), ms.copy()

    @cached_property
    def _memo(self) -> _Memo:
        return _Memo()

    @staticmethod
    def _compressed(b: np.ndarray, w: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        cdf = np.cumsum(w)
        edges = np.unique(np.concatenate([[0], np.searchsorted(cdf, np.linspace(0.0, 1.0, k + 1)[1:-1]) + 1]))
        edges = edges[edges < len(b)]
        masses = np.add.reduceat(w, edges)
        sums = np.add.reduceat(w * b, edges)
        keep = masses > 0
        pts, ms = sums[keep] / masses[keep], masses[keep]
        return pts, ms / ms.sum()


def _floor(model: ObservationModel, action: str) -> float:
    """The model's smallest probability for this action (its noise floor); 0 if it has none."""
    noise = float(getattr(model, "noise", 0.0))
    return noise if GOAL_EQUIVALENT.get(action) == "resume" else noise / 3.0


class ParticleBelief(_WeightedSet):
    """Particles beta_i on [lo, hi] with normalised linear weights (float64).

    Linear weights need one product and one sum per update instead of a log-sum-exp; they stay
    normalised after every update, so the largest is >= 1/N and the floor of the observation model keeps
    the sum positive. An update whose weights would not sum to a positive finite number (a model that
    returns NaN or all zeros) is rejected and counted in ``rejected_updates``; the weights are unchanged.
    """

    def __init__(self, lo: float, hi: float, n: int, rng: np.random.Generator, jitter_rel: float = 0.01,
                 lapse: LapsePrior | None = None, move: bool = False, pace: JointPaceParams | None = None) -> None:
        if not (0 < lo < hi) or n < 1:
            raise ValueError(f"belief needs 0 < lo < hi and n >= 1, got lo={lo}, hi={hi}, n={n}")
        if move and pace is not None:
            raise ValueError("resample-move does not support a joint pace (its history holds no stream rates)")
        self.pace = pace
        self.lo, self.hi, self.n = float(lo), float(hi), int(n)
        self.rng = rng
        self.jitter_rel = jitter_rel
        self.lapse = lapse
        self.move = move
        self.history: list[tuple[ObservationModel, str, float]] = []   # evidence so far (for the move step)
        self.moves_accepted = 0
        self.surprise_level = 2.0     # resample-move when the push is less likely than 2x the model's floor
        self.move_steps = 3           # MH steps per resample (one left the lapse marginal 0.1 off the grid's)
        beta = rng.uniform(lo, hi, n)
        eps = None if lapse is None else rng.choice(np.asarray(lapse.levels), n, p=lapse.probabilities)
        self._set_particles(beta, eps, None if pace is None else pace.draw(n, rng))
        self.resamples = 0
        self.rejected_updates = 0
        self._kernels: dict[int, tuple[ObservationModel, ExactKernel | SigmoidKernel]] = {}
        self._spare = np.empty(n)

    def _set_particles(self, beta: np.ndarray, eps: np.ndarray | None = None,
                       pace: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """New particles with equal weights, sorted (resampled particles are nearly sorted already: the
        sort costs ~20 us for 5000 of them, once per resample instead of once per summary). With a lapse
        dimension each particle's eps moves with its beta, with a joint pace its (tau, slowest)."""
        if eps is None and pace is None:
            beta.sort()
        else:
            order = np.argsort(beta, kind="stable")
            beta = beta[order]
            eps = None if eps is None else eps[order]
            pace = None if pace is None else (pace[0][order], pace[1][order])
        self.beta = beta
        self.eps = eps
        self.tau, self.slowest = (None, None) if pace is None else pace
        self.inv_beta = (1.0 / beta).astype(np.float32)
        self._w = np.full(self.n, 1.0)   # unnormalised; the normalised weights are _w / _total
        self._total = float(self.n)
        self._ess = float(self.n)

    @property
    def weights(self) -> np.ndarray:
        return self._w * (1.0 / self._total)

    @property
    def logw(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return np.log(self.weights)

    @logw.setter
    def logw(self, value: np.ndarray) -> None:
        w = np.exp(np.asarray(value, float) - np.max(value))
        self._w, self._total = w, float(w.sum())
        self._ess = self._total ** 2 / float(np.dot(w, w))

    @property
    def ess(self) -> float:
        return self._ess

    def _kernel(self, model: ObservationModel) -> ExactKernel | SigmoidKernel:
        hit = self._kernels.get(id(model))
        if hit is None or hit[0] is not model:
            hit = (model, kernel_for(model, self.n))
            self._kernels[id(model)] = hit
        return hit[1]

    def update(self, model: ObservationModel, action: str, x_e: float, rate_g_s: float | None = None) -> None:
        """Bayes: w_i <- w_i P(action | beta_i, x_e); 'none' leaves the weights bit-identical.

        With a joint pace, a more/less pushed while the stream ``rate_g_s`` flows is read through each
        particle's pace instead (``JointPaceParams.likelihood``); every other push through ``model``.
        The weights are kept unnormalised with their sum (ESS = (sum w)^2 / sum w^2), and rescaled
        only when the sum leaves [1e-100, 1e100], which saves a pass over the particles per update.
        """
        if action == "none":
            return
        if self.pace is not None and self.pace.speaks_to(action, rate_g_s):
            lik = self.pace.likelihood(action, float(rate_g_s), self.beta, x_e, self.tau, self.slowest)
        else:
            lik = self._kernel(model)(action, self.inv_beta, self.beta, x_e)
        new = self._spare
        new[:] = lik  # float32 kernels: one cast, then a float64 product (cheaper than a mixed product)
        if self.eps is not None:                       # (1 - eps_i) g + eps_i u  (belief.lapse)
            u = uniform_share(action)
            new -= u
            new *= 1.0 - self.eps
            new += u
        new *= self._w
        total = float(new.sum())
        if not (0.0 < total < np.inf):
            self.rejected_updates += 1
            return
        if self.move:                       # accepted evidence only: a NaN would stall every later move
            self.history.append((model, action, x_e))
        # Predictive probability of this push under the particles: low means no particle explains it. The
        # floor is what the least fitting hypothesis still gives: the model's floor, mixed with the lapse.
        floor = _floor(model, action)
        if self.eps is not None:
            floor = float(np.dot(self.weights, (1.0 - self.eps) * floor + self.eps * uniform_share(action)))
        surprised = self.move and total / self._total < self.surprise_level * floor
        if not (1e-100 < total < 1e100):   # keeps sum w^2 representable too
            new /= total                    # not * (1 / total): that overflows for a denormal sum
            total = 1.0
        self._spare, self._w, self._total = self._w, new, total
        self._ess = total * total / float(np.dot(new, new))
        if self._ess < 0.5 * self.n or surprised:
            self.resample()

    def lapse_mean(self) -> float | None:
        """Posterior mean of the lapse rate eps (None without a lapse dimension)."""
        return None if self.eps is None else float(np.dot(self.weights, self.eps))

    def pace_quantiles(self, q: float) -> tuple[float, float] | None:
        """Posterior ``q``-quantiles of the person's approach time tau (s) and slowest stream (g/s); None
        without a joint pace."""
        if self.tau is None:
            return None
        w = self.weights

        def compute() -> tuple[float, float]:
            out = []
            for name, values in (("tau", self.tau), ("slowest", self.slowest)):
                # the sort changes only where the particles move (a resample), not with their weights: kept
                # apart, a push's update recomputes ~50 us of the ~400 (two argsorts of 5000, session 27)
                order = self._memo.get(f"order_{name}", (values,), lambda: np.argsort(values))
                cdf = np.cumsum(w[order])
                out.append(float(values[order[min(np.searchsorted(cdf, q), len(cdf) - 1)]]))
            return out[0], out[1]

        return self._memo.get(f"pace{q!r}", (w, self.tau, self.slowest), compute)

    def pace_sample(self, m: int) -> np.ndarray | None:
        """``m`` particles of the joint posterior, rows (beta, tau, slowest), picked by the weights at the fixed
        positions (j + 1/2) / m of their cumulative sum: an equal-weight, deterministic sample (no random draw,
        so lockstep runs stay reproducible) of how beta and the pace go together, for the planner's stream cap
        (planner.mpc.wanted_stream) without sending all N particles. None without a joint pace."""
        if self.tau is None:
            return None
        cdf = np.cumsum(self._w)
        idx = np.minimum(np.searchsorted(cdf, (np.arange(m) + 0.5) * (cdf[-1] / m)), self.n - 1)
        return np.vstack([self.beta[idx], self.tau[idx], self.slowest[idx]])

    def resample(self) -> None:
        """Systematic resampling and jitter (roughening).

        Systematic resampling in O(N): particle i is copied once for every position (u + j) / N that
        falls in its slice of the cumulative weights, i.e. floor(N C_i - u) - floor(N C_(i-1) - u) times.
        """
        cdf = np.cumsum(self._w)
        cdf *= self.n / cdf[-1]
        marks = np.floor(cdf - self.rng.random())
        counts = np.diff(marks, prepend=-1.0).astype(np.intp)
        counts[-1] += self.n - counts.sum()           # rounding at the very end of the cdf
        beta = np.repeat(self.beta, counts)
        eps = None if self.eps is None else np.repeat(self.eps, counts)
        beta += self.jitter_rel * (self.hi - self.lo) * 0.1 * self.rng.standard_normal(self.n)
        pace = None
        if self.pace is not None:       # roughened in ln, after beta's draws (a run without pace is unchanged)
            tau = np.repeat(self.tau, counts) * np.exp(self.pace.roughen * self.rng.standard_normal(self.n))
            slowest = np.repeat(self.slowest, counts) * np.exp(self.pace.roughen * self.rng.standard_normal(self.n))
            pace = self.pace.clip(tau, slowest)
        self._set_particles(np.clip(beta, self.lo, self.hi, out=beta), eps, pace)
        self.resamples += 1
        if self.move and self.history:
            for _ in range(self.move_steps):
                self._move()

    def _log_likelihood(self, beta: np.ndarray, eps: np.ndarray | None) -> np.ndarray:
        """log P(all evidence so far | beta_i, eps_i), with the models' exact float64 formulas."""
        total = np.zeros(len(beta))
        for model, action, x_e in self.history:
            lik = model.likelihood(action, beta, x_e)
            if eps is not None:
                u = uniform_share(action)
                lik = (1.0 - eps) * lik + eps * u
            total += np.log(np.maximum(lik, 1e-300))
        return total

    def _move(self) -> None:
        """Resample-move (Gilks & Berzuini 2001): one Metropolis-Hastings step per particle that leaves the
        posterior given all evidence invariant, so resampled copies spread out again and regions the
        particles had left (a change of mind) are found when the evidence turns to them. Proposal: with
        probability 1/2 a fresh draw from the (uniform) prior, else a reflected random walk of 2 % of the
        prior range; eps is redrawn from its prior with the independent proposal. Both proposals are
        symmetric in the uniform prior, so the acceptance ratio is the likelihood ratio."""
        rng, n = self.rng, self.n
        fresh = rng.random(n) < 0.5
        prop = np.where(fresh, rng.uniform(self.lo, self.hi, n),
                        self.beta + 0.02 * (self.hi - self.lo) * rng.standard_normal(n))
        prop = np.where(prop < self.lo, 2 * self.lo - prop, prop)
        prop = np.where(prop > self.hi, 2 * self.hi - prop, prop)
        prop = np.clip(prop, self.lo, self.hi)
        eps_prop = None
        if self.eps is not None:
            redraw = rng.choice(np.asarray(self.lapse.levels), n, p=self.lapse.probabilities)
            eps_prop = np.where(fresh, redraw, self.eps)
        accept = np.log(rng.random(n)) < self._log_likelihood(prop, eps_prop) - self._log_likelihood(self.beta,
                                                                                                        self.eps)
        self.moves_accepted += int(accept.sum())
        beta = np.where(accept, prop, self.beta)
        eps = None if self.eps is None else np.where(accept, eps_prop, self.eps)
        self._set_particles(beta, eps)


class GridBelief(_WeightedSet):
    """Exact Bayes on a fine uniform grid of beta: the reference for tests, selectable in scenarios."""

    def __init__(self, lo: float, hi: float, n: int = 2001, lapse: LapsePrior | None = None) -> None:
        if not (0 < lo < hi) or n < 2:
            raise ValueError(f"grid needs 0 < lo < hi and n >= 2, got lo={lo}, hi={hi}, n={n}")
        self.lo, self.hi, self.n = float(lo), float(hi), int(n)
        self.beta = np.linspace(lo, hi, n)
        self.logw = np.full(n, -np.log(n))
        self.lapse = lapse
        # With a lapse dimension: joint log-weights over (eps level, beta); logw is their beta marginal.
        self._eps = None if lapse is None else np.asarray(lapse.levels, float)[:, None]
        self._joint = None if lapse is None else np.log(lapse.probabilities)[:, None] + self.logw[None, :]
        self.resamples = 0
        self.rejected_updates = 0

    def update(self, model: ObservationModel, action: str, x_e: float) -> None:
        if action == "none":
            return
        lik = model.likelihood(action, self.beta, x_e)
        if not np.all(np.isfinite(lik)) or not np.any(lik > 0):
            self.rejected_updates += 1
            return
        if self._joint is None:
            self.logw = _normalise_log(self.logw + np.log(np.maximum(lik, 1e-300)))
            return
        joint = self._joint + np.log(np.maximum((1.0 - self._eps) * lik + self._eps * uniform_share(action), 1e-300))
        m = np.max(joint)
        self._joint = joint - (m + np.log(np.sum(np.exp(joint - m))))
        m0 = np.max(self._joint, axis=0)
        self.logw = m0 + np.log(np.sum(np.exp(self._joint - m0), axis=0))

    def lapse_mean(self) -> float | None:
        """Posterior mean of the lapse rate eps (None without a lapse dimension)."""
        if self._joint is None:
            return None
        return float(np.sum(np.exp(self._joint) * self._eps))
