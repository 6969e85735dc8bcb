"""How fast this person wants the stream: a grid posterior over their approach time tau.

A person wants the stream to shrink as the bowl nears their target: about ``gap / tau`` (grams per
second), where tau is how long they like the rest of the pour to take. They push "less" when the stream
is clearly faster than that and "more" when it is clearly slower. The robot does not know tau; it keeps
a posterior over ln tau on a grid, updated by Bayes from every "more"/"less" push made while a stream
flows:

    P(less | tau, r, G) = eps + (1 - eps) s(k (ln r - ln(G / tau) - ln a))
    P(more | tau, r, G) = eps + (1 - eps) s(k (ln(G / tau) - ln r - ln a))

with r the measured stream (g/s), G the remaining gap expected under the goal belief, ``a`` the factor
a person tolerates either way before pushing, ``k`` how sharp that is (in units of ln), ``eps`` a lapse
(a push that has nothing to do with the pace, e.g. a goal correction). No push: likelihood 1 (as for the
goal belief: silence is no evidence here). "stop", "resume", shakes and taps say nothing about the pace.

Constants (chosen a priori, not fitted to any population or scenario): the prior is log-normal around
the planner's former fixed approach time (3 s) with a spread of x2 (sigma of ln tau = 0.7), on a grid
from 0.75 s to 12 s; ``a`` = 1.5 (a stream half again as fast, or two thirds as fast, as wanted is
noticeable), ``k`` = 4 (soft: the band's edge is not sharp), ``eps`` = 0.2. The posterior carries over the
pours of a session (the same person).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class PaceParams:
    lo_s: float = 0.75
    hi_s: float = 12.0
    points: int = 64
    prior_median_s: float = 3.0
    prior_sigma: float = 0.7        # of ln tau
    tolerance: float = 1.5
    slope: float = 4.0              # per unit of ln(rate ratio)
    lapse: float = 0.2
    min_rate_g_s: float = 1.0       # below this no stream flows: the push is about the goal, not the pace
    min_gap_g: float = 1.0


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))


@dataclass
class PaceBelief:
    """Posterior over the person's approach time tau (s) on a log grid."""

    p: PaceParams = field(default_factory=PaceParams)
    updates: int = 0

    def __post_init__(self) -> None:
        self.tau = np.geomspace(self.p.lo_s, self.p.hi_s, self.p.points)
        z = (np.log(self.tau) - math.log(self.p.prior_median_s)) / self.p.prior_sigma
        w = np.exp(-0.5 * z * z)
        self.weights = w / w.sum()

    def likelihood(self, action: str, rate_g_s: float, gap_g: float) -> np.ndarray:
        """P(action | tau_i, r, G) for every grid point (ones if the action says nothing about the pace)."""
        p = self.p
        if action not in ("more", "less") or not (rate_g_s >= p.min_rate_g_s and gap_g >= p.min_gap_g):
            return np.ones_like(self.tau)
        excess = math.log(rate_g_s) - np.log(gap_g / self.tau)       # ln(actual / wanted)
        sign = 1.0 if action == "less" else -1.0
        return p.lapse + (1.0 - p.lapse) * _sigmoid(p.slope * (sign * excess - math.log(p.tolerance)))

    def update(self, action: str, rate_g_s: float, gap_g: float) -> bool:
        """Bayes update; returns whether the push was evidence about the pace."""
        lik = self.likelihood(action, rate_g_s, gap_g)
        if np.all(lik == 1.0):
            return False
        w = self.weights * lik
        self.weights = w / w.sum()
        self.updates += 1
        return True

    def quantile(self, q: float) -> float:
        """Tau at cumulative posterior mass ``q`` (linear in ln tau between grid points)."""
        c = np.cumsum(self.weights)
        return float(np.exp(np.interp(q, c, np.log(self.tau))))

    def median_s(self) -> float:
        return self.quantile(0.5)


# ----------------------------------------------------------------------------------------------------------------
# The pace learnt jointly with beta: each particle of the goal belief carries its own (tau, slowest).
#
# Read through the gap model alone, a "less" says "within 30 % of the target", whatever the stream: a
# slow person's "less" at 11 g of an 83 g target (their stream was too fast, not their bowl nearly full)
# pulled the belief down to ~16 g, and the robot then stopped short again and again (population 0.3.6,
# person 17). Here a "more"/"less" pushed while a stream flows says how the stream compares with what
# this person wants for the gap *under each hypothesis*: the joint posterior over (beta, tau, slowest)
# learns the target and the pace from the same pushes, as issue 12 item 2 asks.


@dataclass(frozen=True)
class JointPaceParams:
    """Prior and push law of the person's pace, learnt jointly with beta.

    A person wants the stream ``wanted = max(G / tau, slowest)`` for a remaining gap G = beta - x_e: it
    shrinks as the bowl fills, down to the slowest stream they still accept (a trickle is tedious). The
    push law is that of ``PaceParams`` (tolerance ``a`` either way, slope ``k`` in units of ln, lapse
    ``eps``), and a hypothesis whose target the bowl has already passed (beta < x_e) explains a
    "more"/"less" only by the goal model's noise floor (that person would push "stop").

    Priors (chosen a priori, not fitted to any population): tau as in ``PaceParams`` (log-normal, median
    3 s, sigma of ln 0.7, within 0.75-12 s); the slowest stream log-normal with median 4 g/s (session 8's
    candidate floor, itself half the planner's former 8 g/s) and sigma of ln 0.5 (x1.65), within 1-20 g/s.
    Resampled particles are roughened by 2 % in ln tau and ln slowest, as beta is by its jitter."""

    tau_median_s: float = 3.0
    tau_sigma: float = 0.7
    tau_lo_s: float = 0.75
    tau_hi_s: float = 12.0
    slowest_median_g_s: float = 4.0
    slowest_sigma: float = 0.5
    slowest_lo_g_s: float = 1.0
    slowest_hi_g_s: float = 20.0
    tolerance: float = 1.5
    slope: float = 4.0
    lapse: float = 0.2
    noise: float = 0.1              # the goal model's floor (belief.observation.SigmoidGapModel.noise)
    passed_slope: float = 120.0     # sharpness of "the bowl has passed beta" (the gap model's stop slope)
    min_rate_g_s: float = 1.0       # below this no stream flows: the push is a resume (the goal model's)
    roughen: float = 0.02           # of ln tau and ln slowest, per resample

    def draw(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """n prior draws of (tau, slowest)."""
        tau = np.exp(math.log(self.tau_median_s) + self.tau_sigma * rng.standard_normal(n))
        slowest = np.exp(math.log(self.slowest_median_g_s) + self.slowest_sigma * rng.standard_normal(n))
        return self.clip(tau, slowest)

    def clip(self, tau: np.ndarray, slowest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (np.clip(tau, self.tau_lo_s, self.tau_hi_s, out=tau),
                np.clip(slowest, self.slowest_lo_g_s, self.slowest_hi_g_s, out=slowest))

    def speaks_to(self, action: str, rate_g_s: float | None) -> bool:
        """Whether this push is read through the pace (a more/less while a stream flows)."""
        return action in ("more", "less") and rate_g_s is not None and rate_g_s >= self.min_rate_g_s

    def likelihood(self, action: str, rate_g_s: float, beta: np.ndarray, x_e: float, tau: np.ndarray,
                   slowest: np.ndarray) -> np.ndarray:
        """P(action | beta_i, tau_i, slowest_i, r, x_e) for a "more"/"less" pushed at stream r (g/s)."""
        beta = np.asarray(beta, float)
        gap = np.maximum(beta - x_e, 0.0)
        wanted = np.maximum(gap / tau, slowest)
        excess = math.log(rate_g_s) - np.log(wanted)                  # ln(actual / wanted)
        sign = 1.0 if action == "less" else -1.0
        pace = self.lapse + (1.0 - self.lapse) * _sigmoid(self.slope * (sign * excess - math.log(self.tolerance)))
        not_passed = _sigmoid(self.passed_slope * (beta - x_e) / np.maximum(beta, 1e-9))
        return self.noise / 3.0 + (1.0 - self.noise) * not_passed * pace
