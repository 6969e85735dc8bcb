"""The tick's plan stage: when to ask the planner, and which plan the tick follows.

Asks at ``mpc_hz`` and at once on new evidence, once the wrench bias is learnt, never while a solve is
out (one planner) or while the person's stop holds (``latch_stops``); swaps in the newest plan without
waiting (planner.service). A person's stop is a command as well as evidence: with ``latch_stops`` the
pour ends there (no re-pour of the last grams the belief may still allow) until the person pushes
"resume" or "more". People push to correct a robot that errs and let go when it does what they want
(Bajcsy et al. 2017, "Learning robot objectives from physical human interaction"): a stop says "done",
and pouring on after it draws another stop.
"""

from __future__ import annotations

import math
from typing import Callable

from planner.api import Belief, Observation, Plan, hold_plan
from planner.pour_model import PourModelParams
from planner.primitives import Stop
from planner.service import PlanSource


class PlanClient:
    def __init__(self, source: PlanSource | None, mpc_hz: float, pour_model: PourModelParams,
                 latch_stops: bool) -> None:
        self.source = source
        self.period_s = 1.0 / mpc_hz
        self.pour_model = pour_model
        self.latch_stops = latch_stops and source is not None
        self.plan: Plan = hold_plan(0.0)
        self.next_t = 0.0
        self.stopped_by_person = False
        self._request: tuple[Callable[[], Observation], Belief] | None = None     # asked, not yet sent

    def _stop(self, t: float, poured_g: float, fallback: bool = False) -> Plan:
        return Plan(Stop(self.pour_model), t, math.nan, poured_g, fallback=fallback)

    def replan_now(self, t: float) -> None:
        """The belief changed: ask for a plan at this tick instead of waiting for the period."""
        self.next_t = t

    def evidence(self, t: float, action: str, poured_g: float) -> bool:
        """New evidence was read: replan now. True if it latched the person's stop (a plan in work is then
        dropped and the tick stops at once)."""
        self.replan_now(t)
        if not self.latch_stops:
            return False
        if action == "stop" and not self.stopped_by_person:
            self.stopped_by_person = True
            self.source.drop_pending()
            self.plan = self._stop(t, poured_g)
            return True
        if action in ("resume", "more"):
            self.stopped_by_person = False
        return False

    @property
    def defers(self) -> bool:
        """Whether the planner is asked off the tick's deadline (``background``): a source that only sends."""
        return self.source is not None and self.source.deferred

    def due(self, t: float, ready: bool) -> bool:
        """A plan should be asked for now (the caller then builds the observation and calls ``submit``)."""
        return (t >= self.next_t and self.source is not None and ready and not self.source.busy
                and not self.stopped_by_person)

    def submit(self, t: float, observe: Callable[[], Observation], belief: Belief) -> None:
        """Ask for a plan from the observation ``observe()`` builds. A source that only sends (a planner
        process) is asked in ``background``, after the tick's command is out; a lockstep source solves
        here (its plan may take over at this very tick)."""
        self.next_t = t + self.period_s
        if self.source.deferred:
            self._request = (observe, belief)
        else:
            self.source.submit(observe(), belief)

    def background(self) -> None:
        """Work off the tick's deadline (``RobotStack.after_tick``): send the request this tick made, if any
        (made before anything else changes the robot's state, it observes what the tick saw, with the belief
        the tick's held learning has just brought up to date), and receive an answer that has arrived (the
        next ``swap`` takes it)."""
        if self._request is not None:
            observe, belief = self._request
            self._request = None
            self.source.submit(observe(), belief)
        if self.source is not None:
            self.source.poll()

    def swap(self, t: float) -> None:
        """Follow the newest finished plan, if one has arrived (never waits; time-stamped at the tick it was
        computed from)."""
        if self.source is None:
            return
        plan = self.source.take(t, receive=False)         # background() received it
        if plan is not None and not self.stopped_by_person:
            self.plan = plan

    def new_pour(self, t: float) -> None:
        self.plan = hold_plan(t)
        self.next_t = t
        self.stopped_by_person = False
        self._request = None                 # asked for the pour that ended: void
        if self.source is not None:
            self.source.new_pour()
            if self.source.lost:           # no planner left: this pour is a stop, not a hold for ever
                self.plan = self._stop(t, math.nan, fallback=True)

    def brake(self, t: float) -> None:
        """The overload reflex holds the arm: a plan still in the planner was made for an arm that was
        moving (dropped); replan on release."""
        if self.source is not None:
            self.source.drop_pending()
        self.next_t = t

    def close(self) -> None:
        if self.source is not None:
            self.source.close()
