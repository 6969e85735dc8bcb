"""From the raw wrist F/T reading to the twist u_h the person asks for.

Pipeline, each step a small function or class:
  1. ``WrenchEstimator``: sensor frame -> world frame; reject NaN and spikes
     (hold the last good sample and count it); remove the sensor bias
     (learnt while the robot is still and untouched at start); subtract the
     static load of cup + contents (mass from the robot's estimate, centre of
     mass from the cup geometry) and the payload's inertial force; shift the
     wrench from the sensor to the lip (the control point).
  2. ``Admittance``: exponential low-pass, deadband, virtual mass-damper(-spring)
     ``M du/dt + D u + K x = w`` (x: displacement since the reference was set; K = 0 by default,
     pure admittance), output saturated to the collaborative speed.

The bias is learnt again (``WrenchEstimator.rebias``) whenever the load changes in a way the payload
model may not know exactly (the cup refilled between pours): the robot holds still and untouched
for ``bias_samples`` ticks and whatever the model leaves unexplained goes into the bias.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control import compiled_stages
from control.vec3 import cross, norm

GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class AdmittanceParams:
    """All admittance parameters in one place (per axis: [vx vy vz wx wy wz])."""

    mass: tuple[float, ...] = (3.0, 3.0, 3.0, 0.15, 0.15, 0.15)          # kg, kg m^2
    damping: tuple[float, ...] = (60.0, 60.0, 60.0, 5.0, 5.0, 5.0)       # N s/m, N m s/rad
    stiffness: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)        # N/m, N m/rad (to the reference)
    filter_cutoff_hz: float = 30.0
    force_deadband_n: float = 2.0
    torque_deadband_nm: float = 0.25
    max_linear_speed: float = 0.25
    max_angular_speed: float = 1.0
    spike_force_n: float = 400.0          # a sample above this is a sensor fault, not a push
    spike_torque_nm: float = 60.0
    bias_samples: int = 200               # ticks averaged for the bias at start
    contact_force_n: float = 1.0          # |w| above this counts as "in contact" for metrics
    disturbance_force_n: float = 45.0     # a short push above this is a bump, not a correction
    disturbance_max_s: float = 0.15


@dataclass(frozen=True)
class Payload:
    """The robot's model of what hangs on the sensor (kg, sensor/cup frame)."""

    mass_kg: float
    com_in_cup: np.ndarray


def shift_wrench(wrench: np.ndarray, from_point: np.ndarray, to_point: np.ndarray) -> np.ndarray:
    """Same wrench expressed about another point (world-aligned): tau' = tau + (p_from - p_to) x f."""
    f, tau = wrench[:3], wrench[3:]
    return np.concatenate([f, tau + cross(from_point - to_point, f)])


def shift_twist(twist: np.ndarray, from_point: np.ndarray, to_point: np.ndarray) -> np.ndarray:
    """Same rigid-body twist seen at another point (world-aligned): v' = v + w x (p_to - p_from)."""
    v, w = twist[:3], twist[3:]
    return np.concatenate([v + cross(w, to_point - from_point), w])


class WrenchEstimator:
    """External wrench at the lip, world-aligned, from a raw sensor-frame reading.

    ``compiled`` (default: where the twins are exact, control.compiled_stages.agrees_with_numpy): ``estimate``
    runs control.compiled_stages's twin of ``estimate_reference`` (equal bit for bit,
    tests/test_compiled_stages.py); off: the readable Python below."""

    def __init__(self, params: AdmittanceParams, compiled: bool | None = None) -> None:
        self.p = params
        self.compiled = compiled_stages.use_twins(compiled)
        self.bias = np.zeros(6)
        self._bias_sum = np.zeros(6)
        self._counts = np.zeros(2, np.int64)      # (ticks in the bias, samples rejected): compiled_stages's slots
        self._last_good = np.zeros(6)

    def twin_state(self) -> tuple:
        """What ``compiled_stages.estimate_wrench`` takes after the payload's centre of mass and the hand's
        acceleration: gravity, the spike limits, the bias length, then the state arrays it updates in place
        (they are never rebound, so a caller may keep this tuple)."""
        return (GRAVITY, self.p.spike_force_n, self.p.spike_torque_nm, self.p.bias_samples, self.bias,
                self._bias_sum, self._counts, self._last_good)

    @property
    def rejected(self) -> int:
        """F/T samples rejected (NaN, infinite or spiking) and replaced by the last good one."""
        return int(self._counts[compiled_stages.REJECTED])

    @property
    def calibrated(self) -> bool:
        return self._counts[compiled_stages.BIAS_N] >= self.p.bias_samples

    def rebias(self) -> None:
        """Learn the bias again over the next ``bias_samples`` ticks (call while still and untouched)."""
        self._bias_sum[:] = 0.0
        self._counts[compiled_stages.BIAS_N] = 0

    def static_load(self, cup_rot: np.ndarray, payload: Payload) -> np.ndarray:
        """Wrench the payload's weight puts on the sensor, in the sensor frame (what it reads at rest)."""
        f_world = payload.mass_kg * GRAVITY
        r_world = cup_rot @ payload.com_in_cup
        # The sensor reads the support force: minus the load's wrench about the sensor.
        return -np.concatenate([cup_rot.T @ f_world, cup_rot.T @ cross(r_world, f_world)])

    def estimate(self, raw_sensor: np.ndarray, cup_rot: np.ndarray, sensor_pos: np.ndarray, lip_pos: np.ndarray,
                 payload: Payload, accel_world: np.ndarray) -> np.ndarray:
        """External wrench (person) at the lip in world axes. Never NaN."""
        if not self.compiled:
            return self.estimate_reference(raw_sensor, cup_rot, sensor_pos, lip_pos, payload, accel_world)
        out = np.empty(6)
        compiled_stages.estimate_wrench(np.asarray(raw_sensor, float), compiled_stages.blas_layout(cup_rot),
                                      np.asarray(sensor_pos, float), np.asarray(lip_pos, float),
                                      float(payload.mass_kg), np.asarray(payload.com_in_cup, float),
                                      np.asarray(accel_world, float), GRAVITY, self.p.spike_force_n,
                                      self.p.spike_torque_nm, self.p.bias_samples, self.bias, self._bias_sum,
                                      self._counts, self._last_good, out)
        return out

    def estimate_reference(self, raw_sensor: np.ndarray, cup_rot: np.ndarray, sensor_pos: np.ndarray,
                           lip_pos: np.ndarray, payload: Payload, accel_world: np.ndarray) -> np.ndarray:
        """The readable definition of ``estimate`` (same state, same numbers)."""
        raw = np.asarray(raw_sensor, float)
        if (not np.all(np.isfinite(raw)) or norm(raw[:3]) > self.p.spike_force_n
                or norm(raw[3:]) > self.p.spike_torque_nm):
            self._counts[compiled_stages.REJECTED] += 1
            raw = self._last_good
        else:
            self._last_good[:] = raw
        corrected = raw - self.static_load(cup_rot, payload)
        if not self.calibrated:
            self._bias_sum += corrected
            self._counts[compiled_stages.BIAS_N] += 1
            self.bias[:] = self._bias_sum / self._counts[compiled_stages.BIAS_N]
            return np.zeros(6)
        corrected = corrected - self.bias
        # Newton on the payload: m a = support + external + weight, and the static part is removed,
        # so external = m a - (rotated, corrected reading).
        f_ext = payload.mass_kg * accel_world - cup_rot @ corrected[:3]
        tau_ext = -(cup_rot @ corrected[3:])
        return shift_wrench(np.concatenate([f_ext, tau_ext]), sensor_pos, lip_pos)


def _deadband(v: np.ndarray, width: float) -> np.ndarray:
    """Shrink a vector's norm by ``width`` (zero inside): continuous, no jump at the edge."""
    n = norm(v)
    return v * (max(n - width, 0.0) / n) if n > width else np.zeros_like(v)


class Admittance:
    """Virtual mass-damper that turns the person's wrench into a twist.

    ``compiled`` (default: where the twins are exact, control.compiled_stages.agrees_with_numpy): ``step``
    runs control.compiled_stages's twin of ``step_reference`` (equal bit for bit); off: the readable Python."""

    def __init__(self, params: AdmittanceParams, dt: float, compiled: bool | None = None) -> None:
        self.p = params
        self.dt = dt
        self.compiled = compiled_stages.use_twins(compiled)
        self.M = np.array(params.mass)
        self.D = np.array(params.damping)
        self.K = np.array(params.stiffness)
        self.offset = np.zeros(6)        # displacement since the reference (twist integrated; small angles)
        self._springy = bool(np.any(self.K))
        self.alpha = 1.0 - np.exp(-2.0 * np.pi * params.filter_cutoff_hz * dt)
        self.filtered = np.zeros(6)
        self.twist = np.zeros(6)
        self._strong_s = 0.0
        self._weak_s = 1.0
        self.disturbance = False

    @property
    def springy(self) -> bool:
        """Whether the admittance has a spring to its reference (any stiffness), as bound at construction."""
        return self._springy

    def reset(self) -> None:
        self.filtered[:] = 0.0
        self.twist[:] = 0.0
        self.offset[:] = 0.0

    def set_reference(self) -> None:
        """The spring's rest point becomes the present pose."""
        self.offset[:] = 0.0

    def step(self, wrench: np.ndarray) -> np.ndarray:
        """One tick: filtered, dead-banded wrench -> saturated twist u_h (6,)."""
        if not self.compiled:
            return self.step_reference(wrench)
        p = self.p
        force = compiled_stages.admittance_step(np.asarray(wrench, float), self.alpha, self.M, self.D, self.K,
                                              self._springy, p.force_deadband_n, p.torque_deadband_nm,
                                              p.max_linear_speed, p.max_angular_speed, self.dt, self.filtered,
                                              self.twist, self.offset)
        self.flag_disturbance(force)
        return self.twist.copy()

    def step_at_grip(self, wrench_at_lip: np.ndarray, sensor_pos: np.ndarray, cup_rot: np.ndarray,
                     cup_com: np.ndarray, lip_pos: np.ndarray, about_lip: bool) -> tuple[np.ndarray, np.ndarray]:
        """The push read about the grip (sensor + R com) and its twist seen at the lip (or, ``about_lip``, the
        same twist), as scenarios.learn's read_push: ``step`` on the wrench shifted to the grip, in one
        compiled call (``compiled`` only). Returns (twist at the lip, twist at the grip)."""
        p = self.p
        uh, uh_grip = np.empty(6), np.empty(6)
        force = compiled_stages.push_at_grip(np.asarray(wrench_at_lip, float), sensor_pos, cup_rot, cup_com,
                                             lip_pos, self.alpha, self.M, self.D, self.K, self._springy,
                                             p.force_deadband_n, p.torque_deadband_nm, p.max_linear_speed,
                                             p.max_angular_speed, self.dt, self.filtered, self.twist, self.offset,
                                             about_lip, uh, uh_grip)
        self.flag_disturbance(force)
        return uh, uh_grip

    def step_reference(self, wrench: np.ndarray) -> np.ndarray:
        """The readable definition of ``step`` (same state, same numbers)."""
        self.filtered += self.alpha * (wrench - self.filtered)
        w = np.concatenate([_deadband(self.filtered[:3], self.p.force_deadband_n),
                            _deadband(self.filtered[3:], self.p.torque_deadband_nm)])
        self.flag_disturbance(norm(self.filtered[:3]))
        if self._springy:
            w = w - self.K * self.offset
        self.twist += self.dt / self.M * (w - self.D * self.twist)
        self.twist[:3] = _saturate(self.twist[:3], self.p.max_linear_speed)
        self.twist[3:] = _saturate(self.twist[3:], self.p.max_angular_speed)
        if self._springy:
            self.offset += self.twist * self.dt
        elif np.all(w == 0.0) and np.all(np.abs(self.twist) < 1e-5):
            self.twist[:] = 0.0          # exact rest, so "no push" is u_h == 0 bit for bit
        return self.twist.copy()

    def flag_disturbance(self, force: float) -> None:
        """A force above the bump level that started within the last ``disturbance_max_s`` is a bump. (Public:
        the compiled sense call reads the push and hands its filtered force's norm here.)"""
        if force > self.p.disturbance_force_n:
            self._strong_s += self.dt
        elif force < self.p.contact_force_n:
            self._strong_s = 0.0
        self.disturbance = 0.0 < self._strong_s <= self.p.disturbance_max_s


def _saturate(v: np.ndarray, limit: float) -> np.ndarray:
    n = norm(v)
    return v * (limit / n) if n > limit else v
