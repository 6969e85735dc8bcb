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


class OverloadReflex:
    """Brake on torque-budget overload; counts triggers, steady releases and braked ticks."""

    def __init__(self, tau_max: np.ndarray, dt: float, params: ReflexParams | None = None,
                 compiled: bool | None = None) -> None:
        self.p = params or ReflexParams()
        # off: load() in numpy (the reference); None: on where the twins are exact (compiled_stages)
        self.compiled = compiled_stages.use_twins(compiled)
        self.tau_max = np.asarray(tau_max, float)
        self.dt = dt
        self.engaged = False
        self.yielding = False                # released to a steady push: the trigger is steady_share till calm
        self.triggers = 0
        self.steady_releases = 0
        self.braked_ticks = 0
        self.peak_share = 0.0                # largest load seen (share of a joint's torque limit)
        self._calm_s = 0.0
        self._steady_s = 0.0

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
        self.peak_share = max(self.peak_share, share)
        self._calm_s = self._calm_s + self.dt if share < self.p.release_share else 0.0
        self._steady_s = self._steady_s + self.dt if share < self.p.steady_share else 0.0
        if not self.engaged:
            if share > (self.p.steady_share if self.yielding else self.p.trigger_share):
                self.engaged = True
                self.triggers += 1
                self._steady_s = 0.0             # (the calm timer is 0 already: the load is over the trigger)
            elif self.yielding and self._calm_s >= self.p.release_s:
                self.yielding = False
        elif self._calm_s >= self.p.release_s:
            self.engaged = self.yielding = False
        elif self._steady_s >= self.p.release_s:
            self.engaged, self.yielding = False, True
            self.steady_releases += 1
        self.braked_ticks += self.engaged
        return self.engaged
