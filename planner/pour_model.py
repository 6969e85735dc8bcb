"""The robot's own model of pouring: the world's flow laws with nominal parameters.

``simulate_tilt_pour`` rolls the tilt-pour primitive forward (approach the
onset tilt plus an extra tilt, hold until the stop time, return upright) with the same tilt
dynamics the primitive generator produces, and integrates the outflow from
``sim.flow_laws``. It is written once and runs on floats (for checks) or on
CasADi symbols (inside the MPC's NLP).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from planner import compiled_flow, cup_model
from sim import flow_laws as fl


@dataclass(frozen=True)
class PourModelParams:
    """Nominal material and cup parameters the robot believes in (SI units)."""

    granular: bool
    density_kg_m3: float
    cup_radius_m: float
    cup_height_m: float
    discharge_coeff: float = 0.6
    lip_width_m: float = 0.02
    repose_rad: float = 0.0
    beverloo_c: float = 0.58
    beverloo_k: float = 1.5
    grain_diameter_m: float = 0.0
    shake_threshold_mps2: float = 4.0
    shake_rate_per_s: float = 3.0
    tap_threshold_mps2: float = 8.0
    tap_probability: float = 0.5
    smooth_m: float = 1e-4           # hinge smoothing width used by the NLP
    tilt_rate_max: float = 0.5       # rad/s, primitive approach speed
    tilt_tau_s: float = 0.4          # s, time constant near the target tilt
    return_rate_max: float = 0.8     # rad/s, return-upright speed
    return_tau_s: float = 0.25
    blend_s: float = 0.3             # s, pour-to-return blend of the tilt rate
    head_model: str = "side_wall"    # side_wall | exact (planner.cup_model)


_FLOATS = (float, int, np.float64)


def mass_rate(p: PourModelParams, cup_kg: Any, tilt: Any, smooth: float | None = None, gain: Any = 1.0) -> Any:
    """Outflow (kg/s) for contents ``cup_kg`` at ``tilt`` under the nominal parameters, times ``gain`` (the
    robot's online estimate of how much faster the real material flows than its nominal law; 1 = nominal).
    On plain numbers with the exact head model: planner.compiled_flow's twin (the same number, ~1 us)."""
    if type(cup_kg) in _FLOATS and type(tilt) in _FLOATS and type(gain) in _FLOATS:
        model = _LAST_FLOAT_MODEL[1] if _LAST_FLOAT_MODEL[0] is p else _float_model(p)
        if model is not None:
            rate = model.mass_rate(cup_kg, tilt, smooth, gain)
            if rate is not None:
                return rate
    return mass_rate_reference(p, cup_kg, tilt, smooth, gain)


# The last parameters asked for and their compiled model: the tick asks with one PourModelParams object, and
# the lru_cache's key is a hash of all its fields (~0.8 us a call here).
_LAST_FLOAT_MODEL: list = [None, None]


def _float_model(p: PourModelParams) -> compiled_flow.FloatPourModel | None:
    """The compiled twin for ``p`` (None where it does not apply), remembered as the last one asked for."""
    model = _cached_float_model(p)
    _LAST_FLOAT_MODEL[:] = [p, model]
    return model


@lru_cache(maxsize=32)
def _cached_float_model(p: PourModelParams) -> compiled_flow.FloatPourModel | None:
    return compiled_flow.FloatPourModel(p) if compiled_flow.FloatPourModel.supports(p) else None


def mass_rate_reference(p: PourModelParams, cup_kg: Any, tilt: Any, smooth: float | None = None,
                        gain: Any = 1.0) -> Any:
    """The readable definition of ``mass_rate`` (floats, numpy arrays or CasADi symbols)."""
    s = p.smooth_m if smooth is None else smooth
    volume = cup_kg / p.density_kg_m3
    head = cup_model.head_over_lip(p.head_model, volume, tilt, p.cup_radius_m, p.cup_height_m, p.repose_rad)
    return gain * fl.outflow(head, p.granular, p.density_kg_m3, p.discharge_coeff, p.lip_width_m, p.beverloo_c,
                             p.beverloo_k, p.grain_diameter_m, s)


def onset_tilt(p: PourModelParams, cup_kg: Any) -> Any:
    """Nominal onset tilt (rad) for contents ``cup_kg`` (float or CasADi symbol). On a plain number with the
    exact cup: its float interpolation straight away (the same number as through ``cup_model.onset_tilt``,
    without its dispatch and cache lookups: the tick asks once a tick)."""
    if type(cup_kg) in _FLOATS and p.head_model == "exact":
        cup = _LAST_CUP[1] if _LAST_CUP[0] is p else _cup_of(p)
        return p.repose_rad + cup.onset_float(float(cup_kg / p.density_kg_m3))
    return cup_model.onset_tilt(p.head_model, cup_kg / p.density_kg_m3, p.cup_radius_m, p.cup_height_m,
                                p.repose_rad)


# The last parameters asked for an onset and their exact cup (as _LAST_FLOAT_MODEL, for the same reason).
_LAST_CUP: list = [None, None]


def _cup_of(p: PourModelParams) -> cup_model.ExactCupModel:
    cup = cup_model.exact_cup_model(p.cup_radius_m, p.cup_height_m)
    _LAST_CUP[:] = [p, cup]
    return cup


# The tilt laws' tanh: on plain numbers libm's (math.tanh), the function CasADi evaluates in the MPC's roll-out
# (std::tanh), so the tick executes the tilt law the planner planned with; numpy's own SIMD tanh (numpy 2.x,
# AVX2) differs from it in the last bit on ~30 % of arguments. It is also the one numba's math.tanh calls, so
# a compiled twin of a primitive (planner/compiled_primitives.py) is equal to the readable one bit for bit.
# Changed in 0.4.10 from numpy's (a behaviour change in the last bit; the population was re-measured).


def approach_rate(p: PourModelParams, tilt: Any, target: Any) -> Any:
    """Tilt rate (rad/s) of the approach phase: saturated at ``tilt_rate_max``, first order near the target."""
    if type(tilt) in _FLOATS and type(target) in _FLOATS:     # libm's tanh (see above)
        return p.tilt_rate_max * math.tanh((target - tilt) / (p.tilt_rate_max * p.tilt_tau_s))
    ops = fl.backend(tilt) if not isinstance(tilt, (int, float)) else fl.backend(target)
    return p.tilt_rate_max * ops.tanh((target - tilt) / (p.tilt_rate_max * p.tilt_tau_s))


def return_rate(p: PourModelParams, tilt: Any) -> Any:
    """Tilt rate (rad/s) of the return-upright phase."""
    if type(tilt) in _FLOATS:                                   # libm's tanh (see above)
        return -p.return_rate_max * math.tanh(tilt / (p.return_rate_max * p.return_tau_s))
    return -p.return_rate_max * fl.backend(tilt).tanh(tilt / (p.return_rate_max * p.return_tau_s))


def return_share(p: PourModelParams, since_stop_s: float) -> float:
    """How far the switch from pouring to returning has gone: a linear blend over ``blend_s``, so the
    reference tilt rate stays continuous at the stop time."""
    return min(1.0, max(0.0, since_stop_s / p.blend_s))


# The roll-out's time grid (``simulate_tilt_pour``): the approach to the onset, the pour after it, the return.
APPROACH_STEPS = 1                              # over the time to reach the onset (no stream: exact tilt step)
POUR_STEPS = 16                                 # over the rest of the stop time
RETURN_STEPS_S = (0.1,) * 4 + (0.4, 0.6, 1.0)   # s, fine while the stream dies away, then coarse; 2.4 s in all


def tilt_step(p: PourModelParams, target: Any, tilt: Any, decay: Any, returning: bool = False) -> Any:
    """The tilt after a step of the primitive's tilt law towards a target held fixed, exactly: for
    theta' = r tanh((T - theta) / a), a = r tau, sinh((T - theta) / a) decays as exp(-t / tau), so
    theta(t) = T - a asinh(sinh((T - theta_0) / a) exp(-t / tau)) (``decay`` = exp(-dt / tau)). Stable for any
    step, where an explicit step longer than 2 tau oscillates. ``returning``: the return law (T = 0)."""
    r, tau = (p.return_rate_max, p.return_tau_s) if returning else (p.tilt_rate_max, p.tilt_tau_s)
    a = r * tau
    gap = (target - tilt) / a
    decayed = fl.backend(gap).sinh(gap) * decay
    return target - a * fl.backend(decayed).asinh(decayed)


def simulate_tilt_pour(p: PourModelParams, cup_kg: Any, tilt0: Any, extra_tilt: Any, t_stop: Any,
                       smooth: float | None = None, gain: Any = 1.0) -> Any:
    """Mass (kg) poured by: approach ``onset(fill) + extra_tilt`` from ``tilt0`` for ``t_stop`` s (the target
    follows the onset as the cup empties, so the stream stays steady), then return upright.

    24 steps: APPROACH_STEPS over the time the tilt needs to reach the onset at its top speed, POUR_STEPS over
    the rest of the stop time, then RETURN_STEPS_S. Each step moves the tilt by the tilt law's exact step
    towards the target at the step's middle contents (``tilt_step``), and the contents by the stream at the
    step's middle tilt and middle contents (the last step's stream carried half a step on): one head and one
    onset evaluation a step, as an explicit step has. Against the 40 + 16 explicit steps it replaces
    (``simulate_tilt_pour_euler``), about a tenth of the error for half the steps (tests/test_rollout.py)."""
    ops = fl.backend(cup_kg) if not isinstance(cup_kg, (int, float)) else fl.backend(t_stop)
    # Total on all inputs (the NLP's line search may probe outside the bounds).
    t_stop = ops.fmax(t_stop, 0.0)
    extra_tilt = ops.fmin(ops.fmax(extra_tilt, -1.0), 1.5)
    approach = ops.fmin(ops.fmax(onset_tilt(p, cup_kg) - tilt0, 0.0) / p.tilt_rate_max, t_stop)
    pour = t_stop - approach

    def decays(dt: Any, tau: float) -> tuple[Any, Any]:
        """exp(-dt / (2 tau)) and exp(-dt / tau): a law's decay over half a step and a whole one."""
        e = math.exp if isinstance(dt, float) else fl.backend(dt).exp
        return e(-0.5 * dt / tau), e(-dt / tau)

    # (step, share of the return law in the tilt rate: the primitive's blend, return_share; the approach
    # law's decays, the return law's): the decays once per distinct step.
    steps = []
    for dt, n in ((approach / APPROACH_STEPS, APPROACH_STEPS), (pour / POUR_STEPS, POUR_STEPS)):
        steps += [(dt, 0.0, decays(dt, p.tilt_tau_s), None)] * n
    since_stop = 0.0
    for dt in RETURN_STEPS_S:
        steps.append((dt, return_share(p, since_stop + 0.5 * dt), decays(dt, p.tilt_tau_s),
                      decays(dt, p.return_tau_s)))
        since_stop += dt

    def tilt_after(tilt: Any, target: Any, share: float, on: tuple, back: tuple | None, half: int) -> Any:
        """The tilt half-way (``half`` 0) or all the way (1) through a step: the approach law towards ``target``,
        the return law, or their blend (each exact for its fixed target)."""
        if share <= 0.0:
            return tilt_step(p, target, tilt, on[half])
        returned = tilt_step(p, 0.0, tilt, back[half], returning=True)
        if share >= 1.0:
            return returned
        return (1.0 - share) * tilt_step(p, target, tilt, on[half]) + share * returned

    m, tilt, poured, rate = cup_kg, tilt0, 0.0 * cup_kg, 0.0 * cup_kg
    for dt, share, on, back in steps:
        mid_m = ops.fmax(m - 0.5 * dt * rate, 0.0)                # the contents at the step's middle
        target = onset_tilt(p, mid_m) + extra_tilt if share < 1.0 else None   # upright-bound: no target
        rate = mass_rate(p, mid_m, tilt_after(tilt, target, share, on, back, 0), smooth, gain)
        dm = ops.fmin(rate * dt, ops.fmax(m, 0.0))                 # never more than the cup holds
        poured, m = poured + dm, m - dm
        tilt = tilt_after(tilt, target, share, on, back, 1)
    return poured


def simulate_tilt_pour_euler(p: PourModelParams, cup_kg: Any, tilt0: Any, extra_tilt: Any, t_stop: Any,
                             n_hold: int = 40, n_return: int = 16, return_s: float = 2.4,
                             smooth: float | None = None, gain: Any = 1.0) -> Any:
    """``simulate_tilt_pour`` by explicit steps (the MPC's roll-out up to 0.4.8, ``MPCParams.rollout =
    "euler"``; with many steps, the reference the roll-out is tested against)."""
    ops = fl.backend(cup_kg) if not isinstance(cup_kg, (int, float)) else fl.backend(t_stop)
    # Total on all inputs (the NLP's line search may probe outside the bounds).
    t_stop = ops.fmax(t_stop, 0.0)
    extra_tilt = ops.fmin(ops.fmax(extra_tilt, -1.0), 1.5)
    dt_hold = t_stop / n_hold
    dt_ret = return_s / n_return
    poured = 0.0 * cup_kg
    tilt, m = tilt0, cup_kg
    for k in range(n_hold + n_return):
        dt = dt_hold if k < n_hold else dt_ret
        # An explicit step never takes more than the cup holds.
        dm = ops.fmin(mass_rate(p, m, tilt, smooth, gain) * dt, ops.fmax(m, 0.0))
        poured = poured + dm
        m = m - dm
        if k < n_hold:
            rate = approach_rate(p, tilt, onset_tilt(p, m) + extra_tilt)
        else:   # the same blend as the primitive: share = time since the stop / blend_s
            share = return_share(p, (k - n_hold + 1) * dt_ret)
            rate = (1 - share) * approach_rate(p, tilt, onset_tilt(p, m) + extra_tilt) + share * return_rate(p, tilt)
        tilt = tilt + rate * dt
    return poured
