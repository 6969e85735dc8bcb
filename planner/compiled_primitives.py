"""The primitives' reference twist as compiled code (numba): ``Plan.twist`` for the 1 kHz tick.

A plan's twist in Python is a chain of small calls (the primitive, its pour model's return share, onset and
tilt laws, a new 6-array: ~5-9 us a tick). ``pack_plan`` lays one plan's primitive, start time and pour-model
constants out in a float array once, and ``plan_twist`` evaluates it: the same operations in the same order
as planner/primitives.py and planner/pour_model.py (Python's min/max, ``interp_float``'s steps, Python's float
divmod, libm's tanh, cos and sin as math calls them), equal bit for bit (tests/test_compiled_primitives.py).
The readable definitions stay where they are and are the reference; a plan this does not cover (a cup model
other than the exact one, a primitive of another kind, parameters the readable path computes otherwise: see
``pack_plan``) gets None from ``pack_plan`` and keeps its Python.
One file, no calls into other files' compiled functions (numba's disk cache checks only the file a function
is defined in); scenarios/compiled_reference.py calls it with its cache stamped by this file.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from planner import cup_model
from planner.api import Plan
from planner.primitives import PRIMITIVE_CODES, Hold, Shake, Stop, Tap, TiltPour

# The primitives' codes as literals: numba freezes a global into the machine code it caches, and that cache is
# checked against this file only, so codes read from primitives.py would go stale when it changes (review of
# session 26); the import fails instead if the two ever disagree.
HOLD, TILT_POUR, SHAKE, TAP, STOP = 0, 1, 2, 3, 4
if PRIMITIVE_CODES != {"hold": HOLD, "tilt_pour": TILT_POUR, "shake": SHAKE, "tap": TAP, "stop": STOP}:
    raise ImportError(f"planner.compiled_primitives: its codes are not primitives.PRIMITIVE_CODES {PRIMITIVE_CODES}")

# The packed plan's slots: what it is and when it started, the primitive's own parameters, its pour model's.
CODE, T0 = 0, 1
EXTRA_TILT, STOP_S = 2, 3                                   # TiltPour
HOLD_TILT, HOLD_S = 2, 3                                    # Stop
FREQUENCY, AMPLITUDE, DURATION = 2, 3, 4                    # Shake
COUNT, PERIOD, STRENGTH, PULSE = 2, 3, 4, 5                 # Tap
TILT_RATE, TILT_TAU, RETURN_RATE, RETURN_TAU, BLEND, DENSITY, REPOSE, CAPACITY = range(6, 14)
SLOTS = 14


_PLAIN = (float, int, np.float64)           # the numbers the readable primitives compute with as doubles


def _plain(*values) -> bool:
    return all(type(v) in _PLAIN for v in values)


def pack_plan(plan) -> np.ndarray | None:
    """``plan`` (planner.api.Plan) as ``plan_twist``'s float array; None where the twin does not cover it: a
    plan of another class (its own ``twist``), a primitive of another kind, a cup model other than the exact
    one, a parameter that is not a plain double (a float32 computes otherwise in the readable path), or one
    the readable path would divide by zero with (it raises; the twin would go on with a number)."""
    if type(plan) is not Plan:
        return None
    prim = plan.primitive
    out = np.zeros(SLOTS)
    if not _plain(plan.t0):
        return None
    out[T0] = plan.t0
    kind = type(prim)
    if kind is TiltPour or kind is Stop:
        m = prim.model
        laws = (m.tilt_rate_max, m.tilt_tau_s, m.return_rate_max, m.return_tau_s, m.blend_s, m.density_kg_m3)
        if m.head_model != "exact" or not _plain(*laws, m.repose_rad) or 0.0 in laws:
            return None
        out[[TILT_RATE, TILT_TAU, RETURN_RATE, RETURN_TAU, BLEND, DENSITY, REPOSE]] = (
            m.tilt_rate_max, m.tilt_tau_s, m.return_rate_max, m.return_tau_s, m.blend_s, m.density_kg_m3,
            m.repose_rad)
        out[CAPACITY] = cup_model.exact_cup_model(m.cup_radius_m, m.cup_height_m).capacity
        if kind is TiltPour:
            if not _plain(prim.extra_tilt, prim.stop_s):
                return None
            out[[CODE, EXTRA_TILT, STOP_S]] = TILT_POUR, prim.extra_tilt, prim.stop_s
        else:
            if not _plain(prim.hold_tilt, prim.hold_s):
                return None
            out[[CODE, HOLD_TILT, HOLD_S]] = STOP, prim.hold_tilt, prim.hold_s
    elif kind is Shake:
        if not _plain(prim.frequency_hz, prim.amplitude_m, prim.duration_s):
            return None
        out[[CODE, FREQUENCY, AMPLITUDE, DURATION]] = SHAKE, prim.frequency_hz, prim.amplitude_m, prim.duration_s
    elif kind is Tap:
        if type(prim.count) is not int or not _plain(prim.period_s, prim.strength_mps, prim.pulse_s) \
                or prim.period_s == 0.0 or prim.pulse_s == 0.0:
            return None
        out[[CODE, COUNT, PERIOD, STRENGTH, PULSE]] = TAP, prim.count, prim.period_s, prim.strength_mps, prim.pulse_s
    elif kind is Hold:
        out[CODE] = HOLD
    else:
        return None
    return out


def onset_knots(plan) -> tuple[np.ndarray, np.ndarray]:
    """The exact cup's onset table (fill share, tilt) that ``plan_twist`` interpolates (empty for a plan whose
    primitive has no pour model)."""
    m = getattr(plan.primitive, "model", None)
    if m is None or m.head_model != "exact":
        return np.zeros(0), np.zeros(0)
    return cup_model.exact_cup_model(m.cup_radius_m, m.cup_height_m).onset_knots


@njit(cache=True, error_model="numpy")
def _interp(x, xp, fp) -> float:
    """``cup_model.interp_float``: np.interp's steps for one float (xp increasing)."""
    if x != x:
        return x
    n = xp.shape[0]
    if x > xp[n - 1]:
        return fp[n - 1]
    if x < xp[0]:
        return fp[0]
    lo, hi = 0, n                      # bisect_right: the first knot past x
    while lo < hi:
        mid = (lo + hi) // 2
        if x < xp[mid]:
            hi = mid
        else:
            lo = mid + 1
    j = lo - 1
    if j == n - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    y = slope * (x - xp[j]) + fp[j]
    if y != y:
        y = slope * (x - xp[j + 1]) + fp[j + 1]
        if y != y and fp[j] == fp[j + 1]:
            y = fp[j]
    return y


@njit(cache=True, error_model="numpy")
def _return_rate(p, tilt) -> float:
    return -p[RETURN_RATE] * math.tanh(tilt / (p[RETURN_RATE] * p[RETURN_TAU]))


@njit(cache=True, error_model="numpy")
def plan_twist(p, onset_fill, onset_tilt, t, tilt, cup_kg, out) -> None:
    """``Plan.twist(t, tilt, cup_kg)`` of the packed plan ``p`` into ``out`` (6,). (An infinite time, which the
    tick's clock never gives, makes a shake's twist NaN here where the readable ``math.cos`` raises.)"""
    for i in range(6):
        out[i] = 0.0
    code = int(p[CODE])
    s = t - p[T0]                                       # the primitive's own time
    if code == TILT_POUR:
        x = (s - p[STOP_S]) / p[BLEND]                  # return_share: min(1, max(0, x)) as Python's
        m = x if x > 0.0 else 0.0
        share = m if m < 1.0 else 1.0
        w = 0.0
        if share < 1.0:
            onset = p[REPOSE] + _interp((cup_kg / p[DENSITY]) / p[CAPACITY], onset_fill, onset_tilt)
            target = onset + p[EXTRA_TILT]
            w += (1.0 - share) * (p[TILT_RATE] * math.tanh((target - tilt) / (p[TILT_RATE] * p[TILT_TAU])))
        if share > 0.0:
            w += share * _return_rate(p, tilt)
        out[3] = w
    elif code == STOP:
        above = tilt - p[HOLD_TILT] if s < p[HOLD_S] else tilt
        out[3] = _return_rate(p, above) if above > 0.0 else 0.0
    elif code == SHAKE:
        if s >= p[DURATION]:
            return
        w = 2.0 * math.pi * p[FREQUENCY]
        ramp = 1.0                                      # min(1.0, s / 0.1, (duration - s) / 0.1) as Python's
        a = s / 0.1
        if a < ramp:
            ramp = a
        b = (p[DURATION] - s) / 0.1
        if b < ramp:
            ramp = b
        out[1] = p[AMPLITUDE] * w * math.cos(w * s) * ramp
    elif code == TAP:
        k, phase = divmod(s, p[PERIOD])
        if k >= p[COUNT] or phase >= p[PULSE]:
            return
        out[2] = -p[STRENGTH] * math.sin(2.0 * math.pi * phase / p[PULSE])
