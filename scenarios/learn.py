"""The tick's second stage: read the push and learn from it.

The admittance turns the person's wrench into the twist the robot yields (u_h); the classifier names the
push (more, less, stop, shake, tap); a named push becomes evidence once per push and per
``evidence_repeat_s`` while it is held, at the poured amount it speaks about, and updates the belief over
the target (and, with a joint pace, the person's pace), the skill posterior and the grid pace. What this
stage learnt goes to the plan stage as a request to replan (scenarios.plan_client).

What the tick reads (the push, its class, whether it is evidence, at which amount and stream) is decided in
the tick; the belief's and the grid pace's updates on it may wait (``step(..., defer=True)``) until
``apply_pending``: nothing in the tick reads them, only the planner's next request does. An update of 5000
joint-pace particles took ~0.3 ms here and one that resamples ~0.9 ms (in the slow phase of this VM 1.3-1.8 ms),
which made the command of the tick that read the push late in paced runs, and often the next one's. Held
until after the command (RobotStack.after_tick, where a planner process is asked) they no longer delay it;
a resample still delays the next tick's start (session 27).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from belief.actions import PushClassifier
from belief.pace import PaceBelief
from belief.skills import SkillBelief
from control.admittance import Admittance, shift_twist, shift_wrench
from control.robot_model import Kinematics
from control.vec3 import any_nonzero
from planner.api import PourObserver
from planner.mpc import expected_left
from scenarios.less_readings import LessReadings
from scenarios.sense import Sensed

ONSET_QUIET_S = 0.2     # a push that follows this long without one is a new push


@dataclass(slots=True)
class Learnt:
    """What the push was and what it taught this tick."""

    uh: np.ndarray           # the person's twist at the lip (what the robot yields)
    uh_grip: np.ndarray      # the same push read about the grip
    pushed: bool
    action: str | None       # the evidence read this tick (None: none)
    replan: bool             # new evidence reached the belief this tick: the plan stage should ask now


class LearnStage:
    """Push reading (admittance, classifier), evidence, the belief over the target, skills and pace."""

    def __init__(self, admittance: Admittance, classifier: PushClassifier, belief: Any, obs_model: Any,
                 skills: SkillBelief, pace: PaceBelief | None, observer: PourObserver, cup_com: np.ndarray,
                 push_pivot: str, onset_evidence: bool, evidence_repeat_s: float) -> None:
        self.admittance = admittance
        self.classifier = classifier
        self.belief = belief
        self.obs_model = obs_model
        self.skills = skills
        self.pace = pace
        self.observer = observer
        self.cup_com = cup_com
        self.push_pivot = push_pivot
        self.onset_evidence = onset_evidence
        self.evidence_repeat_s = evidence_repeat_s
        self.joint_pace = getattr(belief, "pace", None) is not None     # more/less read through the pace
        self.less_readings = LessReadings(observer.measure_delay_s)
        self.evidence: list[tuple[float, str, float]] = []     # (t, action, poured estimate) of every update
        self.last_push_t = -math.inf
        self._push_action: str | None = None
        self._last_evidence_t = -math.inf
        self._onset_g = 0.0
        self._push_evidence = 0
        # The fastest stream this person can still want in this pour (g/s; inf: no bound): a "less" at stream r
        # says they wanted under r / a (a = belief.pace's tolerance), and under the pace law the stream a
        # person wants only shrinks as the bowl fills; a "more" while a stream flows lifts it, a new pour too.
        self.less_ceiling_g_s = math.inf
        self._lifted_t = -math.inf        # when a "more" last lifted it (a "less" pushed before that is stale)
        self.pending: list[tuple] = []    # held model updates, in the order they were read (apply_pending)
        self._holding = False             # inside step(defer=True): model updates go to ``pending``

    # ------------------------------------------------------------------ push
    def read_push(self, kin: Kinematics, wrench_at_lip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One admittance tick: the person's twist (at the lip, at the grip) from their wrench at the lip.

        The person holds the cup by its body: the admittance reads the push about the grip (the empty cup's
        centre of mass in the robot's model) and moves the cup as a rigid body about it. Read at the lip
        instead, a stop's upward pull on a steeply tilted cup has a moment that tilts it *further*
        (measured, population 0.2.2 person 46: 28 N up with 2.2 N m back at 1.1 rad read as +0.09 rad/s, a
        "more", and the cup tipped on to 1.4 rad while the person pulled it back).
        ``push_pivot`` = "grip": the cup turns about the grip (a rigid body held there; the lip swings and the
        hold twist brings it back); "lip": the same twist turns it about the lip (the pour point stays put)."""
        if self.admittance.compiled:         # control.compiled_stages: the same numbers, in one call
            return self.admittance.step_at_grip(wrench_at_lip, kin.sensor_pos, kin.cup_rot, self.cup_com, kin.lip_pos,
                                                self.push_pivot == "lip")
        grip = kin.sensor_pos + kin.cup_rot @ self.cup_com
        uh_grip = self.admittance.step(shift_wrench(wrench_at_lip, kin.lip_pos, grip))
        if self.push_pivot == "lip":        # the same twist, its rotation about the lip: the lip stays put
            return uh_grip, uh_grip
        return shift_twist(uh_grip, grip, kin.lip_pos), uh_grip

    def step(self, sensed: Sensed, defer: bool = False) -> Learnt:
        """Read this tick's push and learn from it. ``defer``: the belief's and the grid pace's updates on it
        wait in ``pending`` for ``apply_pending`` (the caller applies them before anything reads the belief or
        the pace: the next plan request, the next tick's learning); the rest (the classifier, the evidence's
        reading, the skills, the stream's bound) is done now. Held or not, the same updates run in the same
        order."""
        self._holding = defer
        try:
            t = sensed.t
            if sensed.uh is None:
                uh, uh_grip = self.read_push(sensed.kin, sensed.wrench)
            else:                                # the compiled sense call read it (SenseStage.attach_reflex_and_push)
                uh, uh_grip = sensed.uh, sensed.uh_grip
                self.admittance.flag_disturbance(sensed.push_force)
            pushed = any_nonzero(uh_grip)
            self.track_onset(t, pushed)
            event = self.classifier.push(uh_grip, self.admittance.disturbance)
            action = None
            replan = False
            if event is not None:
                action = self.read_evidence(t, event.action)
                if action is not None:
                    if self.pace is not None:       # before the goal update: the gap the person saw the push in
                        self._update(self._update_pace, action, self.observer.rate_g_s)
                    first = self._push_evidence == 0
                    x_e = self.evidence_amount(action)
                    if self.joint_pace:
                        self.joint_evidence(t, action, x_e, first)
                    else:
                        self._update(self.belief.update, self.obs_model, action, x_e)
                    self.evidence.append((t, action, x_e))
                    self.skills.observe_action(event.action, self.evidence_repeat_s, event.frequency_hz,
                                               event.amplitude)
                    replan = True
                elif event.action == "none" and self.observer.stalled:
                    self.skills.observe_stall(self.classifier.p.decision_s)
            if self.joint_pace:
                replan = self.apply_less(self.less_readings.see(t, self.observer.rate_g_s), t) or replan
            return Learnt(uh, uh_grip, pushed, action, replan)
        finally:
            self._holding = False

    def apply_pending(self) -> None:
        """Run the model updates ``step(defer=True)`` held, in the order they were read."""
        pending, self.pending = self.pending, []
        for update, args in pending:
            update(*args)

    def _update(self, update, *args) -> None:
        """A model update: held in ``pending`` inside ``step(defer=True)``, else now."""
        if self._holding:
            self.pending.append((update, args))
        else:
            update(*args)

    def _update_pace(self, action: str, rate_g_s: float) -> None:
        """The grid pace's update on a push, at the gap the belief shows before that push's update."""
        self.pace.update(action, rate_g_s, self.expected_gap_g())

    # -------------------------------------------------------------- evidence
    def track_onset(self, t: float, pushed: bool) -> None:
        """A push that follows ``ONSET_QUIET_S`` without one is a new push: note what the bowl held then."""
        if pushed:
            if t - self.last_push_t > ONSET_QUIET_S:
                self._new_onset(t)
            self.last_push_t = t

    def read_evidence(self, t: float, classified: str) -> str | None:
        """``_evidence``, and a change of action within one push starts a new onset (a stop straight after
        a held "less" was begun when the stop began, not when the less did)."""
        previous = self._push_action
        action = self._evidence(t, classified)
        if action is not None and previous is not None and action != previous:
            self._new_onset(t)
        return action

    def _evidence(self, t: float, action: str) -> str | None:
        """Turn the classifier's 10 Hz actions into belief evidence: one observation when a push starts
        or changes, then one more per ``evidence_repeat_s`` while it lasts (a held push is one message,
        not ten a second). A "more" while no stream flows is a "resume" ("not done yet")."""
        if action == "none":
            self._push_action = None
            return None
        if action == "more" and self.observer.rate_g_s < 1.0:
            action = "resume"
        if action != self._push_action or t - self._last_evidence_t >= self.evidence_repeat_s:
            self._push_action = action
            self._last_evidence_t = t
            return action
        return None

    def _new_onset(self, t: float) -> None:
        self._onset_g = self.observer.poured_g
        self._push_evidence = 0
        if self.joint_pace:
            self.less_readings.onset(t, self.observer.rate_g_s)

    def evidence_amount(self, action: str) -> float:
        """The poured amount a push is evidence at. With ``onset_evidence``: the amount when the push began,
        for a stop and for the first reading of any push (the person decided then; the classifier reads a
        push 0.1-0.5 s later, while the stream still runs, and a stop read late says the target is higher
        than it is); a held more/less read again later is read at the amount then (the person still
        holds it). Else the amount when the classifier reads it."""
        n = self._push_evidence
        self._push_evidence += 1
        if self.onset_evidence and (action == "stop" or n == 0):
            return self._onset_g
        return self.observer.poured_g

    def joint_evidence(self, t: float, action: str, x_e: float, first: bool) -> None:
        """A push read through the joint pace (belief.pace.JointPaceParams): the first reading of a "less"
        at the stream the person reacted to, once the scale shows it (scenarios.less_readings); every other
        push at once, at the rate now."""
        rate: float | None = self.observer.rate_g_s
        if action == "less" and first:
            rate = self.less_readings.read(t, x_e)
            if rate is None:
                return
        self._update(self.belief.update, self.obs_model, action, x_e, rate)
        self.bound_stream(t, action, rate)

    def bound_stream(self, t: float, action: str, rate_g_s: float | None) -> None:
        """``less_ceiling_g_s`` from a push read through the joint pace at ``t``: a "less" at a flowing stream r
        lowers it to r / a (a: the pace's tolerance), a "more" at a flowing stream lifts it (the person wants
        faster than that bound now). Any other push, or one without a stream, says nothing about the pace
        (JointPaceParams.speaks_to)."""
        pace = self.belief.pace
        if not pace.speaks_to(action, rate_g_s):
            return
        if action == "less":
            self.less_ceiling_g_s = min(self.less_ceiling_g_s, rate_g_s / pace.tolerance)
        elif action == "more":
            self.less_ceiling_g_s = math.inf
            self._lifted_t = t

    def apply_less(self, due: list[tuple[float, float]], t: float | None = None) -> bool:
        """Waiting "less" readings now due at ``t``: evidence at their peak stream. True if there were any (the
        plan stage should replan on them). Each was pushed ``wait_s`` before it falls due: if a "more" lifted
        the stream's bound since, that "less" is older than the person's last word and bounds nothing (it is
        still evidence: the belief does not care in which order it hears). None: no bound (a new pour)."""
        for x_e, peak in due:
            self._update(self.belief.update, self.obs_model, "less", x_e, peak)
            if t is not None and self._lifted_t <= t - self.less_readings.wait_s:
                self.bound_stream(t, "less", peak)
        return bool(due)

    def expected_gap_g(self) -> float:
        """E_belief[max(beta - poured, 0)] (g): what is left to pour, as the robot believes it."""
        return expected_left(*self.belief.compressed(32), self.observer.poured_g)

    # ------------------------------------------------------------- lifecycle
    def new_pour(self) -> bool:
        """A new pour: the admittance starts at rest; held updates are applied, and a "less" still waiting is
        read now (its window ended with the pour). True if that taught anything (replan)."""
        self.apply_pending()
        self.admittance.reset()
        taught = self.apply_less(self.less_readings.flush()) if self.joint_pace else False
        self.less_ceiling_g_s = math.inf          # the last pour's bound was for its gap
        self._lifted_t = -math.inf
        return taught

    def brake(self) -> None:
        """The overload reflex holds the arm: nothing winds up in the admittance meanwhile."""
        self.admittance.reset()
