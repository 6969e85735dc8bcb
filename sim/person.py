"""Simulated people: a hidden target, eyes on the scale and the stream, a hand on the cup.

A person perceives (with a reaction delay) the amount in the bowl and the
stream's flow rate, wants a flow rate that shrinks with the remaining gap,
and pushes when the robot's pour differs from it:

- ``more``:  tilt further (torque about the tilt axis) when the flow is too slow,
- ``less``:  tilt back when it is too fast for the remaining gap,
- ``stop``:  pull the cup upright (upward force + torque back) once the target
             (minus what is still in flight) is reached, until the stream stops,
- ``shake``: shake the cup sideways when the stream stalls while tilted (granular jam).

They give the robot a moment before correcting a too-slow pour (patience)
and stop pushing as soon as the robot does what they want, so not pushing
is itself a sign of agreement. A noisy person's random action is a slip
(Norman 1981, "Categorization of action slips", Psychological Review 88(1):
the intention is right, its execution goes astray): it replaces what the hand
does at one decision, not what the person means to do, so a slip during a
held stop does not restart the hold. The wrench is applied to the cup in world
axes; the robot only ever sees it through the wrist F/T sensor.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from sim.hand import LEVER_M, Hand, HandParams

MODES = ("none", "more", "less", "stop", "shake")


@dataclass(frozen=True)
class PersonParams:
    model: str = "rational"          # rational | noisy | delayed | passive
    target_g: float = 150.0
    delay_s: float = 0.2             # reaction delay on what they see
    noise: float = 0.0               # random-action probability per decision (until satisfied); wrench noise share
    change_target_g: float | None = None
    change_at_s: float | None = None
    finish_s: float = 3.0            # wants to finish the remaining gap in about this long
    min_rate_g_s: float = 3.0
    max_rate_g_s: float = 35.0
    patience_s: float = 1.2          # how long a too-slow pour is tolerated before pushing
    anticipation_s: float = 0.35     # stops this long before the target is reached at the current rate
    push_torque_nm: float = 1.6
    stop_force_n: float = 14.0
    stop_torque_nm: float = 2.2
    stop_hold_s: float = 1.2         # a stop is held at least this long ("holds it still")
    shake_force_n: float = 14.0
    shake_hz: float = 3.0
    shake_s: float = 1.5
    stall_s: float = 1.5             # a stalled stream is tolerated this long (the robot may fix it)
    decision_s: float = 0.05
    scale_bias_g: float = 0.0        # the person reads the bowl this many grams heavier than it is
    hand: HandParams = HandParams()  # how the intended push becomes a wrench (sim.hand)


@dataclass
class Perception:
    """What the person sees at one instant (the world's truth, before the delay)."""

    t: float
    bowl_g: float
    rate_g_s: float
    tilt: float
    jammed: bool
    head_m: float


class Person:
    """One simulated person with a hidden target."""

    def __init__(self, params: PersonParams, dt: float, rng: np.random.Generator) -> None:
        self.p = params
        self.dt = dt
        self.rng = rng
        self.mode = "none"               # what the hand does now (the intention, or a noisy person's slip)
        self._mode_since = 0.0
        self._intent = "none"             # what the person means to do (decide's state machine)
        self._intent_since = 0.0
        self._slow_since: float | None = None
        self._stall_since: float | None = None
        self._next_decision = 0.0
        self._history: deque[Perception] = deque()
        self.satisfied = False
        self._noise_wrench = np.zeros(6)
        self._tilt_rate = 0.0
        self._prev_tilt: float | None = None
        self.hand = Hand(params.hand, dt, rng)

    # ------------------------------------------------------------------ target
    def target_g(self, t: float) -> float:
        p = self.p
        if p.change_target_g is not None and p.change_at_s is not None and t >= p.change_at_s:
            return p.change_target_g
        return p.target_g

    def new_pour(self) -> None:
        self.mode = "none"
        self._intent = "none"
        self.satisfied = False
        self._slow_since = None
        self._stall_since = None
        self._history.clear()
        self._prev_tilt = None
        self._tilt_rate = 0.0
        self.hand.reset()

    # ------------------------------------------------------------------- sense
    def _perceive(self, now: Perception) -> Perception:
        self._history.append(now)
        while len(self._history) > 1 and self._history[1].t <= now.t - self.p.delay_s:
            self._history.popleft()
        return self._history[0]

    def wanted_rate(self, gap_g: float, target_g: float) -> float:
        return float(np.clip(gap_g / self.p.finish_s, self.p.min_rate_g_s, self.p.max_rate_g_s))

    # ------------------------------------------------------------------ decide
    def decide(self, seen: Perception, t: float, granular: bool) -> str:
        p = self.p
        target = self.target_g(t)
        gap = target - (seen.bowl_g + p.scale_bias_g)
        if self._intent == "stop":
            held = t - self._intent_since >= p.stop_hold_s
            if held and seen.rate_g_s <= 0.0 and seen.head_m < -0.002:
                self.satisfied = gap <= 0.05 * target
                return "none"
            return "stop"
        if gap - seen.rate_g_s * p.anticipation_s <= 0.005 * target:
            return "stop" if (seen.rate_g_s > 0.0 or seen.head_m > 0.0) else "none"
        if self.satisfied:
            return "none"
        stalled = granular and seen.head_m > 0.002 and seen.jammed
        if stalled:
            # Tilting further does not help a jammed stream: wait a moment for the robot, then shake.
            self._stall_since = t if self._stall_since is None else self._stall_since
            return "shake" if t - self._stall_since >= p.stall_s else "none"
        self._stall_since = None
        want = self.wanted_rate(gap, target)
        rate = seen.rate_g_s
        if self._intent == "more":
            return "more" if rate < 0.9 * want else "none"
        if self._intent == "less":
            return "less" if rate > 1.2 * want else "none"
        if rate > 1.6 * want:
            return "less"
        if rate < 0.5 * want and self._tilt_rate < 0.05:     # patient while the robot is still tilting
            self._slow_since = t if self._slow_since is None else self._slow_since
            if t - self._slow_since >= p.patience_s:
                return "more"
        else:
            self._slow_since = None
        return "none"

    # -------------------------------------------------------------------- act
    def wrench(self, now: Perception, granular: bool) -> np.ndarray:
        """World wrench [f; tau] the person applies to the cup this tick."""
        p = self.p
        t = now.t
        seen = self._perceive(now)
        if p.model == "passive":
            return np.zeros(6)
        if self._prev_tilt is not None:
            self._tilt_rate += 0.02 * ((seen.tilt - self._prev_tilt) / self.dt - self._tilt_rate)
        self._prev_tilt = seen.tilt
        if t >= self._next_decision:
            self._next_decision = t + p.decision_s
            intent = self.decide(seen, t, granular)
            if intent != self._intent:
                self._intent, self._intent_since = intent, t
                self._slow_since = None if intent != "none" else self._slow_since
            mode = intent
            # Noise is error in a person's corrections while they are still correcting: once the pour is
            # done to their satisfaction they let go of the cup. People correct a robot when it errs and
            # stop touching it when it does what they want (Bajcsy et al. 2017, "Learning robot objectives
            # from physical human interaction"; Losey & O'Malley 2018, "Trajectory deformations from
            # physical human-robot interaction"); random pokes after the task is over kept every noisy
            # person's pour running to the time limit under every policy.
            if p.noise > 0 and not self.satisfied and self.rng.random() < p.noise:
                mode = MODES[self.rng.integers(0, 3)]      # a slip: none / more / less at random, this decision
            if mode != self.mode:
                self.mode, self._mode_since = mode, t
            self._noise_wrench = p.noise * self.rng.standard_normal(6) * np.array([5, 5, 5, 0.5, 0.5, 0.5])
        w = np.zeros(6)
        if self.mode == "more":
            w[3] = p.push_torque_nm
        elif self.mode == "less":
            w[3] = -p.push_torque_nm
        elif self.mode == "stop":
            w[2] = p.stop_force_n
            w[3] = -p.stop_torque_nm
        elif self.mode == "shake":
            w[1] = p.shake_force_n * math.sin(2 * math.pi * p.shake_hz * (t - self._mode_since))
        if self.mode != "none":
            w += self._noise_wrench
        return self.hand.apply(self.mode, w, t, self._push_size())

    def _push_size(self) -> float:
        """The current push's nominal size as a force at the grip (N), for the hand's error terms."""
        p = self.p
        if self.mode in ("more", "less"):
            return p.push_torque_nm / LEVER_M
        if self.mode == "stop":
            return p.stop_force_n + p.stop_torque_nm / LEVER_M
        if self.mode == "shake":
            return p.shake_force_n
        return 0.0
