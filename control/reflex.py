"""Overload reflex: brake when a push needs more joint torque than the motors have.

The wrist joints of the Panda hold 12 N m: a 100 N shove at the hand back-drives joint 6 past its
velocity limit whatever the controller commands. As on the real arm (collision reflex), the robot
then stops and engages the joint brakes (the world models them as Coulomb friction, ``sim.scene``).
Trigger: the external wrench at the lip mapped to joint torques, ``tau = J^T w``, above ``trigger_share``
of any joint's torque limit. Release: below ``release_share`` of every limit for ``release_s``.
The simulated person's pushes peak at 0.26 of a limit (default scenario): the trigger has a 2x margin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ReflexParams:
    trigger_share: float = 0.5
    release_share: float = 0.2
    release_s: float = 0.5


class OverloadReflex:
    """Brake on torque-budget overload; counts triggers and braked ticks."""

    def __init__(self, tau_max: np.ndarray, dt: float, params: ReflexParams | None = None) -> None:
        self.p = params or ReflexParams()
        self.tau_max = np.asarray(tau_max, float)
        self.dt = dt
        self.engaged = False
        self.triggers = 0
        self.braked_ticks = 0
        self.peak_share = 0.0                # largest load seen (share of a joint's torque limit)
        self._calm_s = 0.0

    def load(self, jacobian: np.ndarray, wrench: np.ndarray) -> float:
        """Largest share of a joint's torque limit the external wrench needs."""
        return float(np.max(np.abs(jacobian.T @ wrench) / self.tau_max))

    def update(self, jacobian: np.ndarray, wrench: np.ndarray) -> bool:
        """One tick: True while the brakes must be on."""
        share = self.load(jacobian, wrench)
        self.peak_share = max(self.peak_share, share)
        if not self.engaged and share > self.p.trigger_share:
            self.engaged = True
            self.triggers += 1
            self._calm_s = 0.0
        elif self.engaged:
            self._calm_s = self._calm_s + self.dt if share < self.p.release_share else 0.0
            if self._calm_s >= self.p.release_s:
                self.engaged = False
        self.braked_ticks += self.engaged
        return self.engaged
