"""Overload reflex: brake when a push needs more joint torque than the motors have.

The wrist joints of the Panda hold 12 N m: a 100 N shove at the hand back-drives joint 6 past its
velocity limit whatever the controller commands. As on the real arm (collision reflex), the robot
then stops and engages the joint brakes (the world models them as Coulomb friction, ``sim.scene``).
Trigger: the external wrench at the lip mapped to joint torques, ``tau = J^T w``, above ``trigger_share``
of any joint's torque limit. Release: below ``release_share`` of every limit for ``release_s`` (calm).

A braked arm cannot yield, so a person who pushes it (to stop a pour, say) keeps pushing: the load never
falls to ``release_share`` and the arm stays braked while they push (the population study of 0.4.1 had
runs braked for 20-60 s of a deliberate 25-30 N push, every policy alike). A shove is brief; a push the
motors can hold is not a danger. So the brakes also let go when the load has stayed below
``steady_share`` of every limit for ``release_s``, and the admittance yields to it; until the next calm,
only a load above ``steady_share`` brakes again. The share counts the external load only: the arm's own
gravity load comes on top (a quarter of joint 4's limit at the start pose), so a 0.75 push on joint 4 in
gravity's direction leaves its motor little margin. The simulated motors do not saturate, so no test here
sees that; the trigger (0.5) has the same blind spot. A person who keeps leaning above the calm share
(0.2) keeps the 0.75 trigger, so a shove between 0.5 and 0.75 meanwhile is not braked.
The simulated person's pushes peak at 0.26 of a limit (default scenario): the trigger has a 2x margin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control import compiled_stages


@dataclass(frozen=True)
class ReflexParams:
    trigger_share: float = 0.5
    release_share: float = 0.2
    release_s: float = 0.5
    steady_share: float = 0.75


# the reflex's state arrays (OverloadReflex.state / .counts), shared with its compiled twin
PEAK, CALM, STEADY = compiled_stages.REFLEX_PEAK, compiled_stages.REFLEX_CALM, compiled_stages.REFLEX_STEADY
ENGAGED, YIELDING, TRIGGERS, STEADY_RELEASES, BRAKED = (
    compiled_stages.REFLEX_ENGAGED, compiled_stages.REFLEX_YIELDING, compiled_stages.REFLEX_TRIGGERS,
    compiled_stages.REFLEX_STEADY_RELEASES, compiled_stages.REFLEX_BRAKED)


class OverloadReflex:
    """Brake on torque-budget overload; counts triggers, steady releases and braked ticks.

    Its state is two small arrays, ``state`` (the peak load, the calm and steady timers) and ``counts``
    (engaged, yielding, triggers, steady releases, braked ticks), updated in place by ``update`` and by the
    compiled sense call (scenarios.compiled_sense), which runs the twin ``compiled_stages.reflex_update``."""

    def __init__(self, tau_max: np.ndarray, dt: float, params: ReflexParams | None = None,
                 compiled: bool | None = None) -> None:
        self.p = params or ReflexParams()
        # off: load() and update() in Python (the reference); None: on where the twins are exact (compiled_stages)
        self.compiled = compiled_stages.use_twins(compiled)
        self.tau_max = np.asarray(tau_max, float)
        self.dt = dt
        self.state = np.zeros(3)
        self.counts = np.zeros(5, dtype=np.int64)

    @property
    def engaged(self) -> bool:
        return bool(self.counts[ENGAGED])

    @property
    def yielding(self) -> bool:
        """Released to a steady push: the trigger is steady_share till calm."""
        return bool(self.counts[YIELDING])

    @property
    def triggers(self) -> int:
        return int(self.counts[TRIGGERS])

    @property
    def steady_releases(self) -> int:
        return int(self.counts[STEADY_RELEASES])

    @property
    def braked_ticks(self) -> int:
        return int(self.counts[BRAKED])

    @property
    def peak_share(self) -> float:
        """The largest load seen (share of a joint's torque limit)."""
        return float(self.state[PEAK])

    def load(self, jacobian: np.ndarray, wrench: np.ndarray) -> float:
        """Largest share of a joint's torque limit the external wrench needs."""
        if self.compiled:                 # control.compiled_stages: the same number, one call
            return compiled_stages.joint_load(compiled_stages.blas_layout(jacobian), np.asarray(wrench, float),
                                              self.tau_max)
        return float(np.max(np.abs(jacobian.T @ wrench) / self.tau_max))

    def update(self, jacobian: np.ndarray, wrench: np.ndarray, load: float | None = None) -> bool:
        """One tick: True while the brakes must be on. ``load``: this tick's ``load(jacobian, wrench)`` where the
        caller has worked it out already (the compiled sense stage: the twin's number)."""
        share = self.load(jacobian, wrench) if load is None else load
        p = self.p
        if self.compiled:                 # control.compiled_stages: the same steps on the same arrays
            return compiled_stages.reflex_update(float(share), p.trigger_share, p.release_share, p.steady_share,
                                                 p.release_s, self.dt, self.state, self.counts)
        return self.update_reference(share)

    def update_reference(self, share: float) -> bool:
        """The readable definition of ``update`` on a load already worked out (same arrays, same numbers)."""
        p, s, c = self.p, self.state, self.counts
        peak, calm, steady = float(s[PEAK]), float(s[CALM]), float(s[STEADY])
        engaged, yielding = bool(c[ENGAGED]), bool(c[YIELDING])
        s[PEAK] = max(peak, share)
        calm = calm + self.dt if share < p.release_share else 0.0
        steady = steady + self.dt if share < p.steady_share else 0.0
        if not engaged:
            if share > (p.steady_share if yielding else p.trigger_share):
                engaged = True
                c[TRIGGERS] += 1
                steady = 0.0                 # (the calm timer is 0 already: the load is over the trigger)
            elif yielding and calm >= p.release_s:
                yielding = False
        elif calm >= p.release_s:
            engaged = yielding = False
        elif steady >= p.release_s:
            engaged, yielding = False, True
            c[STEADY_RELEASES] += 1
        s[CALM], s[STEADY] = calm, steady
        c[ENGAGED], c[YIELDING] = engaged, yielding
        c[BRAKED] += engaged
        return engaged
