"""Pouring primitives: parameterised generators of the reference twist u_r.

Each primitive is a small frozen dataclass with explicit parameters and
bounds and one method, ``twist(t, tilt)``: the world-aligned twist at the
lip ``[vx vy vz wx wy wz]`` at time ``t`` since the plan started, given the
measured tilt. Tilt is about world x (positive pours). The executor adds
pose-holding feedback and limits the rate of change, so replans never make
the reference jump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.pour_model import PourModelParams, approach_rate, onset_tilt, return_rate, return_share


@dataclass(frozen=True)
class TiltPour:
    """Tilt to ``extra_tilt`` (rad) past the onset of the current fill, keep following the onset as the cup
    empties (a steady stream) until ``stop_s``, then return upright."""

    extra_tilt: float
    stop_s: float
    model: PourModelParams
    name: str = "tilt_pour"
    BOUNDS = {"extra_tilt": (0.0, 0.45), "stop_s": (0.0, 28.0)}

    def twist(self, t: float, tilt: float, cup_kg: float = 0.0) -> np.ndarray:
        share = return_share(self.model, t - self.stop_s)       # 0 while pouring, 1 once returning
        w = 0.0
        if share < 1.0:
            w += (1.0 - share) * approach_rate(self.model, tilt, onset_tilt(self.model, cup_kg) + self.extra_tilt)
        if share > 0.0:
            w += share * return_rate(self.model, tilt)
        return np.array([0.0, 0.0, 0.0, float(w), 0.0, 0.0])

    def pour_tilt(self, t: float, cup_kg: float = 0.0) -> float | None:
        """The tilt it pours at (rad) until its stop time; None from then on (it is returning upright)."""
        return onset_tilt(self.model, cup_kg) + self.extra_tilt if t < self.stop_s else None


@dataclass(frozen=True)
class Stop:
    """Return upright now (the stop time is 0; the return speed is the model's).

    With ``hold_s`` > 0 it first returns only to ``hold_tilt`` (below the onset: no stream) and waits there
    ``hold_s`` seconds before going upright, so that a person who wants more can say so and the robot
    resumes from near the onset instead of from upright. It never tilts up to the hold."""

    model: PourModelParams
    name: str = "stop"
    hold_tilt: float = 0.0
    hold_s: float = 0.0

    def twist(self, t: float, tilt: float, cup_kg: float = 0.0) -> np.ndarray:
        above = tilt - self.hold_tilt if t < self.hold_s else tilt
        w = return_rate(self.model, above) if above > 0.0 else 0.0
        return np.array([0.0, 0.0, 0.0, float(w), 0.0, 0.0])


@dataclass(frozen=True)
class Shake:
    """Lateral oscillation of amplitude ``amplitude_m`` at ``frequency_hz`` for ``duration_s``, tilt held."""

    frequency_hz: float
    amplitude_m: float
    duration_s: float
    name: str = "shake"
    BOUNDS = {"frequency_hz": (1.5, 5.0), "amplitude_m": (0.002, 0.008), "duration_s": (0.5, 3.0)}

    def twist(self, t: float, tilt: float, cup_kg: float = 0.0) -> np.ndarray:
        if t >= self.duration_s:
            return np.zeros(6)
        w = 2.0 * math.pi * self.frequency_hz
        ramp = min(1.0, t / 0.1, (self.duration_s - t) / 0.1)   # no velocity jump at start or end
        return np.array([0.0, self.amplitude_m * w * math.cos(w * t) * ramp, 0.0, 0.0, 0.0, 0.0])

    @property
    def accel_amplitude(self) -> float:
        return self.amplitude_m * (2.0 * math.pi * self.frequency_hz) ** 2


@dataclass(frozen=True)
class Tap:
    """``count`` knocks (down-and-back vertical pulses of speed ``strength_mps``), one every ``period_s``."""

    count: int
    period_s: float
    strength_mps: float
    pulse_s: float = 0.08
    name: str = "tap"
    BOUNDS = {"count": (1, 6), "period_s": (0.25, 0.6), "strength_mps": (0.04, 0.15)}

    def twist(self, t: float, tilt: float, cup_kg: float = 0.0) -> np.ndarray:
        k, phase = divmod(t, self.period_s)
        if k >= self.count or phase >= self.pulse_s:
            return np.zeros(6)
        return np.array([0.0, 0.0, -self.strength_mps * math.sin(2.0 * math.pi * phase / self.pulse_s), 0, 0, 0])

    @property
    def duration_s(self) -> float:
        return self.count * self.period_s

    @property
    def peak_accel(self) -> float:
        return self.strength_mps * 2.0 * math.pi / self.pulse_s


@dataclass(frozen=True)
class Hold:
    """Keep still (the robot yields to the person only)."""

    name: str = "hold"

    def twist(self, t: float, tilt: float, cup_kg: float = 0.0) -> np.ndarray:
        return np.zeros(6)


PRIMITIVE_CODES = {"hold": 0, "tilt_pour": 1, "shake": 2, "tap": 3, "stop": 4}
