"""The tick's first stage: sense and estimate.

From the raw readings (q, dq, F/T sample, scale) to what the later stages act on: the cup's pose and
tilt, the hand's measured twist and acceleration, the person's wrench at the lip with the payload's
gravity and inertia compensated, and the scale's pour observer with the material's flow gain (or volume
per gram) learnt online. Nothing here decides anything: where the stage is told to
(``attach_reflex_and_push``), its
compiled call goes on into the tick's next two steps, the overload reflex and the push read, whose objects
keep their state (control.reflex, control.admittance) and do those steps themselves on every other tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from control import compiled_stages
from control.admittance import Payload, WrenchEstimator
from control.reflex import OverloadReflex
from control.robot_model import Kinematics, RobotModel, tilt_angle
from planner.api import PourObserver
from planner.compiled_flow import FloatPourModel
from planner.flow_gain import FlowGainEstimator
from planner.pour_model import PourModelParams
from planner.volume_scale import VolumeScaleEstimator
from scenarios import compiled_sense

if TYPE_CHECKING:                      # (scenarios.learn imports this module: a hint only)
    from scenarios.learn import LearnStage

DQ_PLAUSIBLE_FACTOR = 10.0             # SenseStage.dq_plausible, in units of the fastest joint's rated speed


@dataclass(slots=True)
class Sensed:
    """What one tick's readings say about the arm, the cup and the push."""

    t: float
    kin: Kinematics
    tilt: float              # rad, the cup's tilt from upright
    twist: np.ndarray        # the hand's measured twist J(q) dq (world frame, at the lip)
    wrench: np.ndarray       # the person's wrench at the lip, payload compensated (world frame)
    load: float | None = None    # the wrench's largest share of a joint's torque limit (OverloadReflex.load,
                                 # with the model's limits as bound), where the compiled call worked it out
    # where the compiled call went on into the tick's next two steps (SenseStage.attach_reflex_and_push): whether the
    # overload reflex braked (None: it has not run), and else the push read (LearnStage.read_push's two
    # twists, and the filtered force for Admittance.flag_disturbance; None: not read)
    braked: bool | None = None
    uh: np.ndarray | None = None
    uh_grip: np.ndarray | None = None
    push_force: float = math.nan


class SenseStage:
    """Kinematics, the scale's observer and its flow learning, the hand's acceleration, the F/T wrench."""

    def __init__(self, model: RobotModel, pour_model: PourModelParams, observer: PourObserver,
                 wrench_estimator: WrenchEstimator, flow_gain: FlowGainEstimator, adapt_flow: bool,
                 volume: VolumeScaleEstimator | None, cup_empty_kg: float, cup_com: np.ndarray, dt: float,
                 compiled: bool | None = None) -> None:
        self.model = model
        # off: the readable numpy (the reference of control.compiled_stages); None: on where the twins are exact
        self._compiled = compiled_stages.use_twins(compiled)
        self.pour_model = pour_model
        self.observer = observer
        self.wrench_estimator = wrench_estimator
        self.flow_gain = flow_gain
        self.adapt_flow = adapt_flow        # off: the flow gain stays nominal
        self.volume = volume                # with it, its gain replaces the flow gain's (planner.volume_scale)
        self.cup_empty_kg = cup_empty_kg
        self.cup_com = cup_com
        self.dt = dt
        # a joint velocity reading past this (rad/s) is a sensor fault, not motion: ten times the fastest
        # joint's rated speed, which no push or shove reaches (the world's joints stay within their limits
        # under 100 N shoves, tests/test_safety.py); sensed as nothing (the tick brakes, counted blind), where
        # a finite 1e306 poisoned the hand's acceleration filter and braked the arm for seconds (review, s25)
        self.dq_plausible = DQ_PLAUSIBLE_FACTOR * float(np.max(model.dq_max))
        self._prev_twist = np.zeros(6)          # (both never rebound: the compiled call keeps them)
        self._accel = np.zeros(3)
        self._wrench_state = wrench_estimator.twin_state()
        observer.reserve(dt)
        self._fused: compiled_sense.FusedSense | None = None
        self._bound: tuple = ()             # the objects in the binding (checked each tick: _binding_objects)
        self._next: tuple[OverloadReflex, LearnStage] | None = None     # attach_reflex_and_push

    def attach_reflex_and_push(self, reflex: OverloadReflex, learn: LearnStage) -> None:
        """Let the compiled call go on into the tick's next two steps where it senses all of a tick: the
        overload reflex's update on the load, and unless it brakes, the learn stage's push read
        (LearnStage.read_push: its admittance, grip and pivot), on the reflex's and the admittance's own state
        arrays (Sensed.braked, .uh, .uh_grip). Both need their twins on (``compiled``). Everything bound is
        checked each tick (``_binding_objects``): an object, array or setting replaced from outside binds
        again. From then on ``step`` changes the reflex and the admittance on such ticks."""
        self._next = (reflex, learn)
        self.rebind()

    @property
    def compiled(self) -> bool:
        """Whether the stage runs its compiled twins (off: the readable Python). Set, it also drops the
        compiled call's binding, so that the next tick binds the stage as it is then."""
        return self._compiled

    @compiled.setter
    def compiled(self, on: bool) -> None:
        self._compiled = on
        self.rebind()

    def rebind(self) -> None:
        """Bind the compiled call afresh on the next tick: after a change to the stage's settings (dt, the cup,
        the learner, the observer's constants), which the binding holds from the tick it was made."""
        self._fused = None

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_fused"], state["_bound"] = None, ()      # a numba structref does not copy: bound again
        return state

    def _binding_objects(self) -> tuple:
        """What the binding is made from and must still be: the observer's arrays, the wrench estimator's
        switch, and where attached the reflex's and the admittance's params, arrays, constants and switches
        and the learn stage's grip and pivot (``_still_bound`` checks the same, in the same order)."""
        obs, est = self.observer, self.wrench_estimator
        here = (obs.state, obs.counts, obs.queue, est.compiled)
        if self._next is None:
            return here
        reflex, learn = self._next
        adm = learn.admittance
        return here + (reflex.p, reflex.state, reflex.counts, reflex.compiled, reflex.dt, adm.p, adm.filtered,
                       adm.twist, adm.offset, adm.compiled, adm.M, adm.D, adm.K, adm.alpha, adm.dt, adm.springy,
                       learn.cup_com, learn.push_pivot)

    def _still_bound(self) -> bool:
        """Whether the binding holds what ``_binding_objects`` gives now, each by identity (a value replaced
        from outside, even by an equal one, binds again)."""
        b, obs = self._bound, self.observer
        if not (b[0] is obs.state and b[1] is obs.counts and b[2] is obs.queue
                and b[3] is self.wrench_estimator.compiled):
            return False
        if self._next is None:
            return True
        reflex, learn = self._next
        adm = learn.admittance
        return (b[4] is reflex.p and b[5] is reflex.state and b[6] is reflex.counts and b[7] is reflex.compiled
                and b[8] is reflex.dt and b[9] is adm.p and b[10] is adm.filtered and b[11] is adm.twist
                and b[12] is adm.offset and b[13] is adm.compiled and b[14] is adm.M and b[15] is adm.D
                and b[16] is adm.K and b[17] is adm.alpha and b[18] is adm.dt and b[19] is adm.springy
                and b[20] is learn.cup_com and b[21] is learn.push_pivot)

    def _fused_sense(self) -> compiled_sense.FusedSense | None:
        """The stage's settings and state arrays for ``compiled_sense.sense_tick``, bound on first use and
        again after ``rebind`` or once anything in ``_binding_objects`` is not the bound one (the observer's
        readable update grew its ring, a switch or a setting changed from outside); None with the twins off
        (the stage's or the wrench estimator's) or a law the compiled one is not (``FloatPourModel.supports``)."""
        obs = self.observer
        if self._fused is not None and self._still_bound():
            return self._fused
        p, w = self.pour_model, self._wrench_state
        if not (self._compiled and self.wrench_estimator.compiled and FloatPourModel.supports(p) and obs.model is p):
            self._fused = None
            return None
        adapt = (compiled_sense.ADAPT_VOLUME if self.volume is not None else
                 compiled_sense.ADAPT_FLOW if self.adapt_flow else compiled_sense.ADAPT_NONE)
        self._fused = compiled_sense.FusedSense(
            *FloatPourModel(p).args, obs.fast_s, obs.slow_s, obs.slow_s - obs.fast_s,
            obs.fast_s + obs.scale_lag_s + obs.flight_s, obs.stall_fraction, obs.stall_model_rate_g_s,
            obs.measure_delay_s, obs.state, obs.counts, obs.queue, self.dt, adapt, float(self.cup_empty_kg),
            np.asarray(self.cup_com, float), math.pi * p.cup_radius_m ** 2, -0.5 * p.cup_height_m,
            self._prev_twist, self._accel, np.asarray(w[0], float), float(w[1]), float(w[2]), int(w[3]), *w[4:],
            np.asarray(self.model.tau_max, float), *self._next_step_fields())
        self._bound = self._binding_objects()
        return self._fused

    def _next_step_fields(self) -> tuple:
        """FusedSense's fields from ``reflex_and_push`` on (FUSED_SENSE_FIELDS' order): the reflex's and the
        admittance's constants and arrays, the learn stage's grip and pivot; stand-ins, and the steps off,
        where none is attached or a twin is off."""
        if self._next is None:
            v6 = np.zeros(6)
            return (False, 0.0, 0.0, 0.0, 0.0, 0.0, np.zeros(3), np.zeros(5, np.int64), 0.0, v6, v6, v6, False,
                    0.0, 0.0, 0.0, 0.0, 0.0, v6, v6, v6, np.zeros(3), False)
        reflex, learn = self._next
        adm = learn.admittance
        rp, ap = reflex.p, adm.p
        return (bool(reflex.compiled and adm.compiled), float(rp.trigger_share), float(rp.release_share),
                float(rp.steady_share), float(rp.release_s), float(reflex.dt), reflex.state, reflex.counts,
                float(adm.alpha), adm.M, adm.D, adm.K, adm.springy, float(ap.force_deadband_n),
                float(ap.torque_deadband_nm), float(ap.max_linear_speed), float(ap.max_angular_speed), float(adm.dt),
                adm.filtered, adm.twist, adm.offset, np.asarray(learn.cup_com, float), learn.push_pivot == "lip")

    def _contents(self) -> tuple[float, float]:
        """The estimated contents (kg) and the height of their centre of mass on the cup's axis (m)."""
        contents = self.observer.cup_g / 1000.0
        geom_r = self.pour_model.cup_radius_m
        h = self.observer.volume_scale * contents / self.pour_model.density_kg_m3 / (math.pi * geom_r ** 2)
        return contents, -0.5 * self.pour_model.cup_height_m + 0.5 * h

    def payload(self) -> Payload:
        """Cup + estimated contents, with their joint centre of mass in the cup frame."""
        contents, com_z = self._contents()
        if self.compiled:
            com = np.empty(3)
            total = compiled_stages.payload_com(self.cup_empty_kg, self.cup_com, contents, com_z, com)
            return Payload(total, com)
        com_contents = np.array([0.0, 0.0, com_z])
        total = self.cup_empty_kg + contents
        com = (self.cup_empty_kg * self.cup_com + contents * com_contents) / total
        return Payload(total, com)

    def step(self, t: float, q: np.ndarray, dq: np.ndarray, ft: np.ndarray, scale_g: float) -> Sensed | None:
        """This tick's readings sensed; None for a joint reading that is not finite (q) or not plausible (dq:
        not finite, or past ``dq_plausible``), with nothing changed, the robot model's last pose included (the
        tick brakes, RobotStack._blind). With the reflex and the push read attached (``attach_reflex_and_push``), a tick the compiled call senses whole also
        updates the reflex and, unless it brakes, the admittance: its Sensed carries their answers (braked,
        uh, uh_grip) and is the tick's, to be handed on once (LearnStage.step; a second step would not read
        the push again)."""
        kin = self.model.sensed_kinematics(q, dq, self.dq_plausible)     # with M(q), for the feed-forward
        if kin is None:
            return None
        obs, volume = self.observer, self.volume
        fused = self._fused_sense()
        # a fill or a gain set from outside as another type than float: this tick in the readable arithmetic
        if fused is None or type(obs.fill_g) is not float or type(obs.volume_scale) is not float \
                or type(obs.flow_gain) is not float:
            tilt = tilt_angle(kin.cup_rot)
            obs.update(scale_g, tilt, self.dt)
            self._adapt(t, tilt)
            return Sensed(t, kin, tilt, *self._tail(dq, ft, kin))
        # the volume scale's sample is due, or its (scale, gain) are not the observer's (set from outside):
        # the readable assignment must run this tick
        due_t = -math.inf if volume is None or obs.volume_scale != volume.scale or obs.flow_gain != volume.gain \
            else volume.next_t
        twist, wrench, uh, uh_grip = np.empty(6), np.empty(6), np.empty(6), np.empty(6)
        code, tilt, load, force = compiled_sense.sense_tick(
            fused, dq, kin.jacobian, np.asarray(ft, float), kin.cup_rot, kin.sensor_pos, kin.lip_pos,
            float(scale_g), t, due_t, obs.fill_g, obs.volume_scale, obs.flow_gain, twist, wrench, uh, uh_grip)
        if code == compiled_sense.PUSHED:              # Sensed's fields in order (keywords: ~0.4 us more a tick)
            return Sensed(t, kin, tilt, twist, wrench, load, False, uh, uh_grip, force)
        if code == compiled_sense.SENSED:
            return Sensed(t, kin, tilt, twist, wrench, load)
        if code == compiled_sense.BRAKED:
            return Sensed(t, kin, tilt, twist, wrench, load, braked=True)
        if code == compiled_sense.REFERENCE:
            obs.update(scale_g, tilt, self.dt)
        self._adapt(t, tilt)
        return Sensed(t, kin, tilt, *self._tail(dq, ft, kin))

    def _adapt(self, t: float, tilt: float) -> None:
        """The flow gain or the volume scale learns from the observer's reading."""
        obs = self.observer
        if self.volume is not None:
            obs.volume_scale, obs.flow_gain = self.volume.update(t, obs.rate_g_s, tilt, obs.cup_g, obs.stalled)
        elif self.adapt_flow:
            obs.flow_gain = self.flow_gain.update(obs.rate_g_s, obs.expected_g_s, obs.stalled, self.dt)

    def _tail(self, dq: np.ndarray, ft: np.ndarray, kin: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        """The hand's measured twist (its acceleration low-passed) and the person's wrench at the lip."""
        if self.compiled and self.wrench_estimator.compiled:     # control.compiled_stages: the same numbers
            twist, wrench, com = np.empty(6), np.empty(6), np.empty(3)
            contents, com_z = self._contents()
            compiled_stages.sense_tail(kin.jacobian, np.asarray(dq, float),
                                       self._prev_twist, self._accel, self.dt, twist, np.asarray(ft, float),
                                       kin.cup_rot, kin.sensor_pos, kin.lip_pos,
                                       self.cup_empty_kg, self.cup_com, contents, com_z, *self._wrench_state,
                                       com, wrench)
            self._prev_twist[:] = twist
            return twist, wrench
        twist = kin.jacobian @ dq
        a_raw = (twist[:3] - self._prev_twist[:3]) / self.dt
        self._accel += 0.2 * (a_raw - self._accel)           # 5 ms low-pass: little lag at shake frequencies
        self._prev_twist[:] = twist
        wrench = self.wrench_estimator.estimate(ft, kin.cup_rot, kin.sensor_pos, kin.lip_pos, self.payload(),
                                                self._accel)
        return twist, wrench

    def new_pour(self, fill_g: float) -> None:
        """The cup was refilled at rest: the observer starts from the new contents, the F/T bias is learnt
        again with the new load, the acceleration filter starts from rest."""
        self._prev_twist[:] = 0.0
        self._accel[:] = 0.0
        self.observer.refill(fill_g)
        self.wrench_estimator.rebias()
