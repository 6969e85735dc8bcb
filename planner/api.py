"""Public planning API: ``Planner.plan(belief, observation) -> Plan``, usable without the simulator.

The planner picks the primitive with the lowest expected cost under the belief:
tilt-pour (NLP over extra tilt past the onset and stop time) or stop while the stream
flows; shake or tap (NLPs over their parameters) when the stream has stalled
while tilted. The skill posterior picks among the un-jamming skills: ``cost (p_max / p)^w``.
If a solve fails, the last good plan is kept (or stop, if there is none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from planner.mpc import Candidate, MPCParams, PourMPC
from planner.pour_model import PourModelParams, mass_rate, onset_tilt
from planner.primitives import Hold, Shake, Stop, Tap, TiltPour


class Belief(Protocol):
    def compressed(self, k: int) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class Observation:
    """What the robot knows when it plans (grams, rad, s)."""

    t: float
    poured_g: float           # best estimate of what has left the cup (scale + lag + in flight)
    cup_g: float              # estimated contents
    tilt: float
    stalled: bool = False
    skill_prior: dict[str, float] | None = None
    flow_gain: float = 1.0    # measured / nominal outflow (planner.flow_gain); 1 = trust the nominal model
    approach_s: float | None = None   # how long the person likes the rest of the pour to take (belief.pace)
    slowest_g_s: float | None = None  # the slowest stream this person accepts (belief.pace, joint); None: the floor
    volume_scale: float = 1.0         # volume per gram against the nominal model (planner.volume_scale)
    watch: float | None = None        # P(the person watches and stops an overshooting pour); None: MPCParams'
    # An equal-weight sample of the joint (beta, tau, slowest) posterior, rows in that order (belief.particles
    # pace_sample): the stream cap is then the stream this person wants under it (planner.mpc.wanted_stream).
    pace_sample: np.ndarray | None = field(default=None, compare=False)
    stream_ceiling_g_s: float | None = None   # the fastest stream this person can still want (a "less" said so)


@dataclass(frozen=True)
class Plan:
    """An immutable, time-stamped plan: the primitive (with its parameters) from ``t0`` on, what it was
    computed from and whether the solve failed (``fallback``: the last good plan or stop instead)."""

    primitive: Any            # one of planner.primitives
    t0: float
    cost: float
    predicted_final_g: float
    candidates: tuple[Candidate, ...] = ()
    fallback: bool = False
    observation: Observation | None = None

    @property
    def name(self) -> str:
        return self.primitive.name

    @property
    def valid_until(self) -> float:
        """When the primitive has done its work (s, absolute): a shake or tap holds after it, a tilt-pour has
        begun its return upright; hold and stop are safe for ever. The tick keeps evaluating a plan past
        this, which is safe by construction; a replan is due long before."""
        duration = getattr(self.primitive, "duration_s", None)
        if duration is None:
            duration = getattr(self.primitive, "stop_s", math.inf)
        return self.t0 + duration

    def twist(self, t: float, tilt: float, cup_kg: float = 0.0) -> np.ndarray:
        """Reference twist at absolute time ``t`` for the measured tilt and estimated contents."""
        return self.primitive.twist(t - self.t0, tilt, cup_kg)

    def pour_tilt(self, t: float, cup_kg: float = 0.0) -> float | None:
        """The tilt the plan pours at now (a tilt-pour before its stop time); None for every other plan."""
        tilt_at = getattr(self.primitive, "pour_tilt", None)
        return None if tilt_at is None else tilt_at(t - self.t0, cup_kg)


@dataclass
class PlannerStats:
    plans: int = 0
    fallbacks: int = 0
    errors: int = 0
    chosen: dict[str, int] = field(default_factory=dict)


UNJAM_SKILLS = ("shake", "tap")


class Planner:
    """Receding-horizon choice of primitive and parameters."""

    def __init__(self, model: PourModelParams, params: MPCParams | None = None, skill_weight: float = 0.3) -> None:
        self.model = model
        self.mpc = PourMPC(model, params)
        self.skill_weight = skill_weight
        self.last: Plan | None = None
        self.stats = PlannerStats()
        self.force_failure = False      # test hook: make every solve count as failed

    def plan(self, belief: Belief, obs: Observation) -> Plan:
        """Best primitive under the belief; never raises (any error gives the counted fallback)."""
        self.stats.plans += 1
        try:
            return self._plan(belief, obs)
        except Exception:          # a planner bug or a numerical corner must not stop the control loop
            self.stats.errors += 1
            return self._fallback(obs, None)

    def _plan(self, belief: Belief, obs: Observation) -> Plan:
        betas, weights = belief.compressed(self.mpc.K)
        betas, weights = _pad(betas, weights, self.mpc.K)
        p = self.mpc.tilt_parameters(obs.poured_g, obs.cup_g, obs.tilt, betas, weights, obs.flow_gain,
                                     obs.approach_s, obs.slowest_g_s, obs.volume_scale, obs.watch, obs.pace_sample,
                                     obs.stream_ceiling_g_s)
        stop = self.mpc.stop_candidate(p)
        candidates: list[Candidate] = [stop]
        tilt = None if self.force_failure else self.mpc.plan_tilt_pour(p)
        if tilt is None:
            return self._fallback(obs, stop)
        if obs.stalled and self.model.granular:
            c_go = tilt.cost
            c_stall = stop.cost
            candidates += self.mpc.plan_unjam(c_stall, c_go)
        else:
            candidates.append(tilt)
        best = self._choose(candidates, obs.skill_prior or {})
        self.stats.chosen[best.name] = self.stats.chosen.get(best.name, 0) + 1
        if self._still_running(best.name, obs.t):
            return self.last            # a shake or tap is finished before it may start anew
        plan = Plan(self._primitive(best, obs), obs.t, best.cost, best.predicted_final_g, tuple(candidates),
                    observation=obs)
        self.last = plan
        return plan

    def _still_running(self, name: str, t: float) -> bool:
        """A shake or tap not yet finished, or a waiting stop chosen again (its wait is not restarted)."""
        last = self.last
        if last is None or last.name != name:
            return False
        if name == "stop":
            return getattr(last.primitive, "hold_s", 0.0) > 0.0
        return name in ("shake", "tap") and t - last.t0 < last.primitive.duration_s

    def _choose(self, candidates: list[Candidate], prior: dict[str, float]) -> Candidate:
        """Lowest expected cost; among the un-jamming skills the skill posterior breaks ties.

        Whether to un-jam at all (against stop) is the goal belief's call: raw expected cost. Which
        un-jamming skill: cost x (p_max / p(skill))^w, so the skill the person showed wins unless
        another is clearly better by the model (w = 0 ignores the skill posterior).
        """
        unjam = [c for c in candidates if c.name in UNJAM_SKILLS]
        others = [c for c in candidates if c.name not in UNJAM_SKILLS]
        if unjam:
            p = {c.name: max(prior.get(c.name, 0.25), 1e-6) for c in unjam}
            p_max = max(p.values())
            pick = min(unjam, key=lambda c: c.cost * (p_max / p[c.name]) ** self.skill_weight)
            others.append(pick)
        return min(others, key=lambda c: c.cost)

    def _primitive(self, c: Candidate, obs: Observation | None = None) -> Any:
        if c.name == "tilt_pour" and c.params["stop_s"] > 0.05:
            return TiltPour(c.params["extra_tilt"], c.params["stop_s"], self.model)
        if c.name == "shake":
            return Shake(c.params["frequency_hz"], c.params["amplitude_m"], c.params["duration_s"])
        if c.name == "tap":
            return Tap(int(c.params["count"]), c.params["period_s"], c.params["strength_mps"])
        pause = self.mpc.p.stop_pause_s
        if pause > 0.0 and obs is not None:
            onset = onset_tilt(self.model, obs.volume_scale * obs.cup_g / 1000.0)
            return Stop(self.model, hold_tilt=max(float(onset) - self.mpc.p.pause_margin_rad, 0.0), hold_s=pause)
        return Stop(self.model)

    def _fallback(self, obs: Observation, stop: Candidate | None) -> Plan:
        """Keep the last good plan if there is one, else stop; count it."""
        self.stats.fallbacks += 1
        if self.last is not None and self.last.name != "hold":
            return Plan(self.last.primitive, self.last.t0, self.last.cost, self.last.predicted_final_g,
                        fallback=True, observation=self.last.observation)
        cost, final = (stop.cost, stop.predicted_final_g) if stop is not None else (float("nan"), obs.poured_g)
        return Plan(Stop(self.model), obs.t, cost, final, fallback=True, observation=obs)


def _pad(betas: np.ndarray, weights: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Exactly K points: repeat the last with zero mass if the belief has fewer distinct bins."""
    if len(betas) >= k:
        return betas[:k], weights[:k] / weights[:k].sum()
    extra = k - len(betas)
    return np.concatenate([betas, np.full(extra, betas[-1])]), np.concatenate([weights, np.zeros(extra)])


def hold_plan(t: float) -> Plan:
    """The admittance-only baseline's plan: keep still and yield."""
    return Plan(Hold(), t, 0.0, float("nan"))


# PourObserver's state slots: the floats (``PourObserver.state``) and the counts (``PourObserver.counts``), named
# so that its compiled twin (scenarios/compiled_sense.py) reads and writes the same arrays in place.
SCALE, FAST, SLOW, STALL_T, RATE, POURED, TILT, EXPECTED = range(8)
DROPOUTS, HEAD, QUEUED = range(3)


@dataclass(eq=False)
class PourObserver:
    """The robot's estimate of the pour from the lagging, noisy scale (never the world's truth).

    Two exponential averages of the scale (time constants ``fast_s`` < ``slow_s``) lag a ramp of
    slope r by r*tau each, so their difference over (slow_s - fast_s) is the pour rate with little
    noise. poured = fast average + rate * (fast_s + scale lag + time in flight). A stall is flagged
    when the stream the robot's model expected ``measure_delay_s`` ago (what should be arriving on the
    scale now) is at least ``stall_model_rate_g_s`` but the measured rate stays below ``stall_fraction``
    of it for ``stall_s``. A NaN reading (dropout) holds the last value and is counted.

    Its state is two small arrays and a ring of the expected streams (slots above), read through the
    properties: the compiled sense stage (scenarios/compiled_sense.py) updates the same arrays in place, bit
    for bit as ``update``. ``state`` and ``counts`` are never rebound; ``queue`` is when it grows.
    """

    model: PourModelParams
    fill_g: float
    scale_lag_s: float = 0.15
    flight_s: float = 0.25
    fast_s: float = 0.05
    slow_s: float = 0.2
    stall_fraction: float = 0.2
    stall_s: float = 0.4
    stall_model_rate_g_s: float = 1.5
    measure_delay_s: float = 0.45      # stream in flight + scale lag + rate filter: when a change shows
    flow_gain: float = 1.0              # the robot's estimate of real / nominal outflow (planner.flow_gain)
    volume_scale: float = 1.0           # real / nominal volume per gram (planner.volume_scale)
    state: np.ndarray = field(init=False, repr=False)     # float slots SCALE .. EXPECTED
    counts: np.ndarray = field(init=False, repr=False)    # DROPOUTS, and the ring's HEAD and QUEUED
    queue: np.ndarray = field(init=False, repr=False)     # the streams expected, oldest at HEAD

    def __post_init__(self) -> None:
        if not 0.0 < self.fast_s < self.slow_s or not self.measure_delay_s > 0.0:
            raise ValueError(f"PourObserver: need 0 < fast_s < slow_s and measure_delay_s > 0 (fast_s "
                             f"{self.fast_s}, slow_s {self.slow_s}, measure_delay_s {self.measure_delay_s})")
        self.fill_g = float(self.fill_g)
        self.state = np.zeros(8)
        self.counts = np.zeros(3, np.int64)
        self.queue = np.zeros(0)
        self._derive()

    def reserve(self, dt: float) -> None:
        """Room in the ring for ticks of ``dt`` (it holds ``measure_delay_s`` of them): ``update`` grows a full
        ring (a new array: a compiled binding of the old one must bind again), the compiled twin cannot."""
        need = int(self.measure_delay_s / dt) + 2
        if self.queue.shape[0] < need:
            self._grow(need)

    def _grow(self, size: int) -> None:
        head, n, cap = int(self.counts[HEAD]), int(self.counts[QUEUED]), self.queue.shape[0]
        queue = np.zeros(size)
        if n:
            queue[:n] = self.queue[(head + np.arange(n)) % cap]
        self.queue = queue
        self.counts[HEAD] = 0

    def _derive(self) -> None:
        """The rate and the poured estimate from the two averages, once per reading."""
        s = self.state
        fast = float(s[FAST])
        s[RATE] = rate = (fast - float(s[SLOW])) / (self.slow_s - self.fast_s)
        s[POURED] = fast + max(rate, 0.0) * (self.fast_s + self.scale_lag_s + self.flight_s)

    def update(self, scale_g: float, tilt: float, dt: float) -> None:
        """One scale reading and the cup's tilt, ``dt`` after the last (Python floats throughout, as the
        compiled twin's doubles: a division by zero raises here)."""
        s, n = self.state, self.counts
        if not math.isfinite(scale_g):
            n[DROPOUTS] += 1
            scale_g = s[SCALE]              # hold the last reading
        if math.isfinite(tilt):
            s[TILT] = tilt
        else:                               # a non-finite joint reading: the model's stream at the last tilt
            tilt = float(s[TILT])           # (the law's head table cannot take a NaN; review of session 20)
        scale_g = float(scale_g)
        fast, slow = float(s[FAST]), float(s[SLOW])
        s[SCALE] = scale_g
        s[FAST] = fast + dt / self.fast_s * (scale_g - fast)
        s[SLOW] = slow + dt / self.slow_s * (scale_g - slow)
        self._derive()
        # Compare with what the model expected when the material now reaching the scale left the cup.
        cup_g = self.cup_g
        expected = self._delayed(1000.0 * float(mass_rate(self.model, self.volume_scale * cup_g / 1000.0, tilt, 0.0))
                                 / self.volume_scale if cup_g > 10.0 else 0.0, dt)
        s[EXPECTED] = expected
        expected *= self.flow_gain
        starved = expected > self.stall_model_rate_g_s and float(s[RATE]) < self.stall_fraction * expected
        s[STALL_T] = float(s[STALL_T]) + dt if starved else 0.0

    def _delayed(self, expected_now: float, dt: float) -> float:
        """Queue this tick's expected stream; the one queued ``measure_delay_s`` ago once the ring holds that
        long (else 0)."""
        n = self.counts
        if n[QUEUED] >= self.queue.shape[0]:
            self._grow(max(2 * self.queue.shape[0], 16))
        cap = self.queue.shape[0]
        head, queued = int(n[HEAD]), int(n[QUEUED]) + 1
        self.queue[(head + queued - 1) % cap] = expected_now
        if queued * dt > self.measure_delay_s:
            n[HEAD], n[QUEUED] = (head + 1) % cap, queued - 1
            return float(self.queue[head])
        n[QUEUED] = queued
        return 0.0

    @property
    def scale_g(self) -> float:
        """The last scale reading (the one held through a dropout)."""
        return float(self.state[SCALE])

    @property
    def dropouts(self) -> int:
        return int(self.counts[DROPOUTS])

    @property
    def expected_g_s(self) -> float:
        """Nominal outflow of the material now reaching the scale (the stream the model expected
        ``measure_delay_s`` ago)."""
        return float(self.state[EXPECTED])

    @property
    def rate_g_s(self) -> float:
        return float(self.state[RATE])

    @property
    def poured_g(self) -> float:
        return float(self.state[POURED])

    @property
    def cup_g(self) -> float:
        return max(self.fill_g - float(self.state[POURED]), 0.0)

    @property
    def effective_cup_kg(self) -> float:
        """The contents as the model's functions take them: grams x volume scale, in kg (planner.volume_scale).
        (``cup_g``'s max spelt out: the tick asks once a tick, and two property calls were ~0.6 us of it.)"""
        left = self.fill_g - float(self.state[POURED])
        return self.volume_scale * (0.0 if 0.0 > left else left) / 1000.0

    @property
    def stalled(self) -> bool:
        return bool(self.state[STALL_T] >= self.stall_s)

    def refill(self, fill_g: float) -> None:
        self.fill_g = float(fill_g)
        s = self.state
        s[SCALE] = s[FAST] = s[SLOW] = 0.0
        self._derive()
        s[STALL_T] = 0.0
        self.counts[HEAD] = self.counts[QUEUED] = 0
