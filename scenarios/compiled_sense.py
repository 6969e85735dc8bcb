"""The sense stage as one compiled call (numba): ``SenseStage.step`` after Pinocchio's kinematics.

The cup's tilt, the scale's observer
(``planner.api.PourObserver.update``, with the nominal law's stream from planner/compiled_flow.py), the
contents' centre of mass (``SenseStage._contents``), the hand's motion, payload and wrench
(``control.compiled_stages.sense_tail``) and the wrench's joint load (``OverloadReflex.load``, the twin
``joint_load``): the same operations in the same order,
equal to the readable path bit for bit (tests/test_compiled_sense.py). In Python they were ~25 us of the
tick's flow (a timer between SenseStage.step's lines, session 24): a dozen small calls, each converting its
arguments. The stage's settings (dt, the cup, the learner, the observer's constants) are bound with its
state arrays on the first tick (``SenseStage._fused_sense``).

It spans two rooms (planner's observer and law, control's wrench), so it lives here and its disk cache is
stamped with both files (scenarios.numba_cache). It stops where the rare or the learnt part begins and says
so (``sense_tick``'s codes): the flow gain's and the volume scale's updates stay Python (the volume scale
samples every 20 ms; the tick goes on in the compiled call in between).

Where it senses a whole tick and the stage has attached them (``SenseStage.attach_reflex_and_push``), it goes on into
the tick's next two steps on the load it worked out: the overload reflex (``OverloadReflex.update``, the twin
``compiled_stages.reflex_update`` on the reflex's arrays) and, unless that brakes, the push read
(``LearnStage.read_push``, the twin ``push_at_grip`` on the admittance's arrays): steps of the tick's flow
that were a 21-argument call and the reflex's Python (~3-5 us by a review's stage timer, session 25). On every other tick those objects do it
themselves (RobotStack.tick, LearnStage.step), bit for bit the same (tests/test_compiled_sense.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.experimental import structref

from control import compiled_stages
from control.compiled_stages import joint_load, push_at_grip, reflex_update, sense_tail
from planner import api, compiled_flow
from planner.compiled_flow import mass_rate_exact
from scenarios.numba_cache import cached_with

# sense_tick's codes: how far it went
SENSED = 0       # all of it: the observer, the contents, the wrench (Sensed's twist and wrench written), its load
OBSERVED = 1     # the observer's reading is in; the flow gain or the volume scale learns next (Python), then the rest
REFERENCE = 2    # nothing written: the observer's readable update must take this reading (a full ring, contents
                 # the compiled law does not take, a zero volume scale, a NaN held tilt), then the rest in Python
BRAKED = 3       # SENSED, and the overload reflex (bound: ``reflex_and_push``) engaged on the load: no push read
PUSHED = 4       # SENSED, the reflex let the arm move and the push is read (``uh``, ``uh_grip`` written)

# which learner follows the observer (``FusedSense.adapt``)
ADAPT_NONE, ADAPT_FLOW, ADAPT_VOLUME = 0, 1, 2

_SCALE, _FAST, _SLOW, _STALL_T, _RATE, _POURED, _TILT, _EXPECTED = (
    api.SCALE, api.FAST, api.SLOW, api.STALL_T, api.RATE, api.POURED, api.TILT, api.EXPECTED)
_DROPOUTS, _HEAD, _QUEUED = api.DROPOUTS, api.HEAD, api.QUEUED


@structref.register
class FusedSenseType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class FusedSense(structref.StructRefProxy):
    """The sense stage's constants and the arrays of its state, by name (one pointer to unbox per call):
    the nominal law's table and constants (planner.compiled_flow.FloatPourModel's, in its order), the
    observer's constants and its ``state`` / ``counts`` / ``queue`` arrays, the stage's ``dt``, its
    ``adapt`` learner, the cup's mass, centre of mass and cross-section, the hand's last twist and
    acceleration, the wrench estimator's constants and state arrays, the joints' torque limits (the
    overload reflex's load). With ``reflex_and_push`` (SenseStage.attach_reflex_and_push): the overload
    reflex's constants and state arrays and the admittance's (LearnStage.read_push's grip and pivot too), the
    tick's next two steps. The arrays are the Python objects' own (SenseStage binds again when they are not
    the bound ones)."""


FUSED_SENSE_FIELDS = (
    "values", "t0", "t1", "capacity", "d_fill", "d_tilt", "density", "repose", "granular", "discharge_coeff",
    "lip_width", "beverloo_c", "beverloo_k", "grain_d", "g",
    "fast_s", "slow_s", "rate_span_s", "lead_s", "stall_fraction", "stall_rate", "delay_s",
    "state", "counts", "queue",
    "dt", "adapt", "cup_kg", "cup_com", "cup_area", "com_base", "prev_twist", "accel",
    "gravity", "spike_force", "spike_torque", "bias_samples", "bias", "bias_sum", "wrench_counts", "last_good",
    "tau_max",
    "reflex_and_push", "reflex_trigger", "reflex_release", "reflex_steady", "reflex_release_s", "reflex_dt", "reflex_state",
    "reflex_counts", "adm_alpha", "adm_mass", "adm_damping", "adm_stiffness", "adm_springy", "adm_force_db",
    "adm_torque_db", "adm_max_lin", "adm_max_ang", "adm_dt", "adm_filtered", "adm_twist", "adm_offset",
    "grip_com", "about_lip")
structref.define_proxy(FusedSense, FusedSenseType, list(FUSED_SENSE_FIELDS))


@njit(error_model="numpy")
def _max0(x):
    """Python's max(x, 0.0): x unless 0.0 > x (a NaN and -0.0 pass through)."""
    return 0.0 if 0.0 > x else x


@njit(error_model="numpy")
def _observe(k, scale_g, tilt, fill_g, volume_scale, flow_gain):
    """``PourObserver.update`` on its arrays; False (nothing written) where its readable update must run."""
    s, n, queue = k.state, k.counts, k.queue
    dt = k.dt
    dropout = not np.isfinite(scale_g)
    if dropout:
        scale_g = s[_SCALE]
    if not np.isfinite(tilt):
        tilt = s[_TILT]
        if not np.isfinite(tilt):       # only if written from outside: the head table's index needs a number
            return False
    fast = s[_FAST] + dt / k.fast_s * (scale_g - s[_FAST])
    slow = s[_SLOW] + dt / k.slow_s * (scale_g - s[_SLOW])
    rate = (fast - slow) / k.rate_span_s
    poured = fast + _max0(rate) * k.lead_s
    cup_g = _max0(fill_g - poured)
    queued, cap = n[_QUEUED], queue.shape[0]
    if queued >= cap:
        return False
    now = 0.0
    if cup_g > 10.0:
        cup_kg = volume_scale * cup_g / 1000.0
        if not np.isfinite(cup_kg) or volume_scale == 0.0:     # (the readable update raises on the zero)
            return False
        now = 1000.0 * mass_rate_exact(k.values, k.t0, k.t1, k.capacity, k.d_fill, k.d_tilt, k.density, k.repose,
                                       k.granular, k.discharge_coeff, k.lip_width, k.beverloo_c, k.beverloo_k,
                                       k.grain_d, k.g, cup_kg, tilt, 0.0, 1.0) / volume_scale
    if dropout:
        n[_DROPOUTS] += 1
    s[_TILT] = tilt
    s[_SCALE] = scale_g
    s[_FAST] = fast
    s[_SLOW] = slow
    s[_RATE] = rate
    s[_POURED] = poured
    head = n[_HEAD]
    queue[(head + queued) % cap] = now
    queued += 1
    expected = 0.0
    if queued * dt > k.delay_s:
        expected = queue[head]
        n[_HEAD] = (head + 1) % cap
        queued -= 1
    n[_QUEUED] = queued
    s[_EXPECTED] = expected
    expected *= flow_gain
    starved = expected > k.stall_rate and rate < k.stall_fraction * expected
    s[_STALL_T] = s[_STALL_T] + dt if starved else 0.0
    return True


def _sense_tick(k, dq, jacobian, raw, cup_rot, sensor_pos, lip_pos, scale_g, t, volume_due_t, fill_g,
                volume_scale, flow_gain, twist, wrench, uh, uh_grip):
    """``SenseStage.step`` after the kinematics: the tilt, the observer and (unless a learner is due:
    OBSERVED) the contents, ``sense_tail`` (``twist`` and ``wrench`` written, the last twist kept) and the
    push's joint load (``OverloadReflex.load``); with ``reflex_and_push``, then the tick's next two steps on it: the
    overload reflex (``OverloadReflex.update``: BRAKED) and, if it lets the arm move, the push read
    (``LearnStage.read_push``: PUSHED, ``uh`` and ``uh_grip`` written). Returns (code, tilt, load, force);
    the load is NaN where the call stopped before it, the force (the filtered push's norm, for
    ``Admittance.flag_disturbance``) unless PUSHED."""
    tilt = math.atan2(-cup_rot[1, 2], cup_rot[2, 2])
    if not _observe(k, scale_g, tilt, fill_g, volume_scale, flow_gain):
        return REFERENCE, tilt, np.nan, np.nan
    if k.adapt == ADAPT_FLOW or (k.adapt == ADAPT_VOLUME and not t < volume_due_t):
        return OBSERVED, tilt, np.nan, np.nan
    contents = _max0(fill_g - k.state[_POURED]) / 1000.0
    h = volume_scale * contents / k.density / k.cup_area
    com = np.empty(3)
    sense_tail(jacobian, dq, k.prev_twist, k.accel, k.dt, twist, raw, cup_rot, sensor_pos, lip_pos, k.cup_kg,
               k.cup_com, contents, k.com_base + 0.5 * h, k.gravity, k.spike_force, k.spike_torque,
               k.bias_samples, k.bias, k.bias_sum, k.wrench_counts, k.last_good, com, wrench)
    k.prev_twist[:] = twist
    load = joint_load(jacobian, wrench, k.tau_max)
    if not k.reflex_and_push:
        return SENSED, tilt, load, np.nan
    if reflex_update(load, k.reflex_trigger, k.reflex_release, k.reflex_steady, k.reflex_release_s, k.reflex_dt,
                     k.reflex_state, k.reflex_counts):
        return BRAKED, tilt, load, np.nan
    force = push_at_grip(wrench, sensor_pos, cup_rot, k.grip_com, lip_pos, k.adm_alpha, k.adm_mass, k.adm_damping,
                         k.adm_stiffness, k.adm_springy, k.adm_force_db, k.adm_torque_db, k.adm_max_lin,
                         k.adm_max_ang, k.adm_dt, k.adm_filtered, k.adm_twist, k.adm_offset, k.about_lip, uh, uh_grip)
    return PUSHED, tilt, load, force


sense_tick = cached_with(njit(error_model="numpy")(_sense_tick), compiled_stages, compiled_flow, api)
