"""How a real hand turns an intention into a wrench on the cup.

The person decides *what* to do (``sim.person``: more, less, stop, shake); the hand decides the
wrench that reaches the cup. An ``ideal`` hand applies the textbook pattern exactly (a pure torque
about the tilt axis for more/less, a vertical pull plus torque for stop, a lateral sine for shake),
switched on and off in one tick. A ``realistic`` hand adds what hands do (each constant's reason
beside it in ``HandParams``):

- **ramps**: the push's envelope rises and falls with a first-order time constant instead of a step;
- **direction jitter**: every new push is aimed a little off the intended axes (a fresh random
  rotation of the wrench per push);
- **off-axis components**: a torque applied through a grip at the cup's side comes with a net force,
  and no push is a pure couple: a per-push random wrench proportional to the push's size;
- **grip load**: the hand on the cup rests part of its weight on it (a downward force while touching);
- **physiological tremor**: an 8-12 Hz oscillation whose size is a small share of the force exerted.

All random draws come from the person's generator; the ideal hand draws nothing, so scenarios that
do not ask for a realistic hand are bit-identical to a world without this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

HANDS = ("ideal", "realistic")
LEVER_M = 0.08           # a grip at the cup's side: torque / lever ~ the force of the same push


@dataclass(frozen=True)
class HandParams:
    kind: str = "ideal"
    # Human force pulses rise to their peak in ~0.1-0.3 s for sub-maximal isometric pushes (Gordon &
    # Ghez 1987, "Trajectory control in targeted force impulses"): a first-order time constant of
    # 0.05-0.1 s reaches 95 % in 0.15-0.3 s.
    rise_s: float = 0.08
    # Direction error of a hand's force aimed along an axis: ~5-15 deg (force-direction accuracy
    # studies of the arm, e.g. Lee et al. 2010 on directional force control); one draw per push.
    jitter_deg: float = 8.0
    # Off-axis part of a push (share of its size, Gaussian per component, one draw per push).
    off_axis: float = 0.15
    # Weight of a resting hand: a hand is ~0.6 % of body mass (~0.4 kg, Winter's anthropometric tables);
    # resting a small part of it on the cup loads it by ~0.5-1.5 N.
    grip_load_n: float = 0.8
    # Physiological tremor: 8-12 Hz (Elble & Koller 1990, "Tremor"), force tremor a few per cent of the
    # force exerted in a steady push.
    tremor_hz: float = 10.0
    tremor_share: float = 0.03


def _random_rotation(rng: np.random.Generator, std_rad: float) -> np.ndarray:
    """A rotation by a random axis and a Gaussian angle (Rodrigues)."""
    axis = rng.standard_normal(3)
    axis /= max(float(np.linalg.norm(axis)), 1e-12)
    angle = std_rad * float(rng.standard_normal())
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


class Hand:
    """Shapes the person's intended wrench into the wrench their hand applies (world axes)."""

    def __init__(self, params: HandParams, dt: float, rng: np.random.Generator) -> None:
        if params.kind not in HANDS:
            raise ValueError(f"hand kind {params.kind!r} is not one of {', '.join(HANDS)}")
        self.p = params
        self.dt = dt
        self.rng = rng
        self.level = 0.0                      # push envelope in [0, 1]
        self._pattern = np.zeros(6)           # the last push's intended wrench (held while it fades out)
        self._rot = np.eye(3)
        self._off = np.zeros(6)
        self._tremor_axis = np.zeros(6)
        self._tremor_phase = 0.0
        self._mode = "none"
        self._size = 0.0

    def reset(self) -> None:
        self.level = 0.0
        self._pattern[:] = 0.0
        self._mode = "none"

    def _new_push(self, size_n: float) -> None:
        p, rng = self.p, self.rng
        self._rot = _random_rotation(rng, math.radians(p.jitter_deg))
        self._off = p.off_axis * size_n * rng.standard_normal(6) * np.array([1.0] * 3 + [LEVER_M] * 3)
        axis = rng.standard_normal(6)
        self._tremor_axis = axis / max(float(np.linalg.norm(axis)), 1e-12)
        self._tremor_phase = float(rng.uniform(0.0, 2.0 * math.pi))

    def apply(self, mode: str, intended: np.ndarray, t: float, size_n: float) -> np.ndarray:
        """The applied wrench for this tick, given the person's mode, the ideal wrench of that mode and
        the push's nominal size as a force at the grip (N; a torque counts as torque / ``LEVER_M``)."""
        if self.p.kind == "ideal":
            return intended
        pushing = mode != "none"
        if pushing and mode != self._mode:
            self._new_push(size_n)
            self._size = size_n
        self._mode = mode
        if pushing:
            self._pattern = intended
        target = 1.0 if pushing else 0.0
        self.level += min(1.0, self.dt / self.p.rise_s) * (target - self.level)
        if self.level < 1e-3 and not pushing:
            self.level = 0.0
            return np.zeros(6)
        w = np.empty(6)
        w[:3] = self._rot @ self._pattern[:3]
        w[3:] = self._rot @ self._pattern[3:]
        w += self._off
        w[2] -= self.p.grip_load_n
        tremor = self.p.tremor_share * self._size * math.sin(2.0 * math.pi * self.p.tremor_hz * t + self._tremor_phase)
        w += tremor * self._tremor_axis * np.array([1.0] * 3 + [LEVER_M] * 3)
        return self.level * w
