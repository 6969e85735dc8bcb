"""The robot side of one control tick: sensors in, joint command out.

Wires control (kinematics, wrench estimation, admittance, whole-body QP),
belief (push classification, goal and skill posteriors) and planner
(receding-horizon MPC over primitives). It is handed sensor readings only:
joint states, the raw F/T sample and the scale; never the world's truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from belief.actions import ClassifierParams, PushClassifier
from belief.observation import MODELS as OBSERVATION_MODELS
from belief.pace import JointPaceParams, PaceBelief
from belief.particles import GridBelief, ParticleBelief
from belief.lapse import LapsePrior
from belief.point import FixedGuess, PointEstimate
from belief.skills import SkillBelief
from control.admittance import Admittance, AdmittanceParams, Payload, WrenchEstimator, shift_twist, shift_wrench
from control.reflex import OverloadReflex
from control.robot_model import Kinematics, RobotModel, ToolMount, tilt_angle
from control.shared_control import yield_to_push
from control.speed_guard import SpeedGuard
from control.tracking import TrackingLog
from control.vec3 import norm
from control.wbqp import QPParams, WholeBodyQP
from planner.api import Observation, Plan, Planner, PourObserver
from planner.flow_gain import FlowGainEstimator
from planner.mpc import MPCParams, expected_left
from planner.pour_model import PourModelParams, onset_tilt
from planner.primitives import PRIMITIVE_CODES
from planner.service import LockstepPlanner, PlanSource, ProcessPlanner
from planner.volume_scale import VolumeScaleEstimator
from scenarios.less_readings import LessReadings
from scenarios.plan_client import PlanClient


ONSET_QUIET_S = 0.2     # a push that follows this long without one is a new push

POLICIES = ("belief_mpc", "admittance_only", "fixed", "point_estimate")
"""belief_mpc: ours (Bayes over beta + MPC); admittance_only: yields, never moves by itself; fixed: plans for the
prior's mean and never learns; point_estimate: plans for one estimate stepped by each push (belief.point)."""


def make_belief(cfg: "RobotConfig", rng: np.random.Generator):
    """The policy's belief over beta: particles or the exact grid for ours, a point for the baselines."""
    if cfg.policy == "fixed":
        return FixedGuess(cfg.prior_min_g, cfg.prior_max_g)
    if cfg.policy == "point_estimate":
        return PointEstimate(cfg.prior_min_g, cfg.prior_max_g)
    lapse = LapsePrior() if cfg.lapse == "joint" else None
    pace = JointPaceParams() if cfg.pace_model == "joint" else None
    if cfg.belief == "grid":
        if pace is not None:
            raise ValueError("pace_model = 'joint' needs belief = 'particles' (the grid has no pace dimension)")
        return GridBelief(cfg.prior_min_g, cfg.prior_max_g, max(cfg.particles, 200), lapse=lapse)
    return ParticleBelief(cfg.prior_min_g, cfg.prior_max_g, cfg.particles, rng, lapse=lapse, move=cfg.resample_move,
                          pace=pace)


@dataclass(frozen=True)
class RobotConfig:
    policy: str = "belief_mpc"            # one of POLICIES
    prior_min_g: float = 50.0
    prior_max_g: float = 350.0
    particles: int = 500
    belief: str = "particles"             # particles | grid
    observation: str = "sigmoid"          # sigmoid | boltzmann
    lapse: str = "off"                    # off | joint: lapse rate inferred with beta (belief.lapse)
    push_weight: float = 0.0              # the planner's price of a person's push (planner.mpc.MPCParams)
    adapt_flow: bool = True               # learn a flow gain from the scale (planner.flow_gain)
    adapt_volume: bool = False            # learn the material's volume per gram with the gain (planner.volume_scale)
    resample_move: bool = False           # MH move step after resampling / on a surprising push (particles)
    min_stream_g_s: float = 8.0           # the planner's slowest stream cap (planner.mpc.MPCParams.min_rate_g_s)
    expect_stop: float = 0.0              # the planner's share of people who stop an overshooting pour (MPCParams.stop_share)
    onset_evidence: bool = False          # a push is evidence at the amount when it began (RobotStack._evidence_amount)
    push_pivot: str = "grip"              # what a push's rotation turns the cup about: grip | lip (read_push)
    learn_pace: bool = False              # learn the person's approach time from more/less pushes (belief.pace)
    pace_model: str = "gap"               # gap | joint: more/less read through the person's pace, learnt with beta
    stop_latch: bool = False              # a person's stop ends the pour until resume/more (scenarios.plan_client)
    mpc_hz: float = 10.0
    planner: str = "lockstep"             # lockstep: solved in the tick, released after plan_latency_s; async: own process
    plan_latency_s: float = 0.0           # a plan computed at t takes over at t + this (lockstep planner)
    solver: str = "sqpmethod"
    qp_backend: str = "osqp"
    skill_prior_shake: float = 0.5        # prior pseudo-counts of the un-jamming skills
    skill_prior_tap: float = 0.5
    skill_weight: float = 0.3             # exponent w of (p_max / p(skill))^w among the un-jamming skills
    cup_empty_kg: float = 0.15
    cup_com_in_cup: tuple[float, float, float] = (0.0, 0.0, -0.033)
    hold_gain_lin: float = 2.0            # 1/s, pull of the lip back to its pour point
    hold_gain_rot: float = 3.0            # 1/s, pull of roll/yaw back to upright-in-plane
    hold_speed_max: float = 0.1
    slew_lin: float = 6.0                 # m/s^2, rate limit of the reference twist
    slew_rot: float = 8.0                 # rad/s^2
    tracking_band_rad: float = 0.003       # q_ref never runs further than this from the measured q
    evidence_repeat_s: float = 1.0        # a held push counts again as evidence after this long
    upright_rad: float = 0.2              # tilt below which the cup counts as upright


@dataclass
class TickInfo:
    """What the robot did this tick (for the trace)."""

    uh: np.ndarray
    ur: np.ndarray
    dq_cmd: np.ndarray
    tau_ff: np.ndarray
    tilt: float
    primitive: int
    fallback: bool
    pushing_action: str | None = None
    disturbance: bool = False
    brake: bool = False                   # the overload reflex holds the arm on its brakes


@dataclass
class RobotCounters:
    disturbances: int = 0
    replans: int = 0
    stop_latches: int = 0        # pours ended by the person's stop (stop_latch)


class RobotStack:
    """Everything on the robot side, stepped once per control tick."""

    def __init__(self, cfg: RobotConfig, urdf_path: str, mount: ToolMount, home_q: np.ndarray,
                 pour_model: PourModelParams, fill_g: float, dt: float, rng: np.random.Generator,
                 armature: np.ndarray | None = None) -> None:
        self.cfg = cfg
        self.dt = dt
        self.model = RobotModel(urdf_path, mount)
        if armature is not None:
            self.model.set_armature(armature)
        self.adm_params = AdmittanceParams()
        self.wrench_estimator = WrenchEstimator(self.adm_params)
        self.admittance = Admittance(self.adm_params, dt)
        self.reflex = OverloadReflex(self.model.tau_max, dt)
        self.qp = WholeBodyQP(self.model.q_min, self.model.q_max, self.model.dq_max, self.model.ddq_max, home_q,
                              QPParams(backend=cfg.qp_backend))
        self.speed_guard = SpeedGuard(self.qp.v_cmd_max, self.qp.w_cmd_max, self.qp.ddq_max, dt)
        pos = self.qp.joint_limits[1]
        self._q_ref_lo, self._q_ref_hi = pos.lo_q, pos.hi_q     # the position limit's inner line (same arrays)
        self.classifier = PushClassifier(ClassifierParams(), dt)
        if cfg.policy not in POLICIES:
            raise ValueError(f"unknown policy {cfg.policy!r} (allowed: {', '.join(POLICIES)})")
        self.belief = make_belief(cfg, rng)
        self.obs_model = OBSERVATION_MODELS[cfg.observation]()
        self.skills = SkillBelief(prior=(2.0, cfg.skill_prior_shake, cfg.skill_prior_tap, 0.5))
        self.pour_model = pour_model
        mpc = MPCParams(solver=cfg.solver, push_weight=cfg.push_weight, min_rate_g_s=cfg.min_stream_g_s,
                        stop_share=cfg.expect_stop)
        self.planner = Planner(pour_model, mpc, cfg.skill_weight) if cfg.policy != "admittance_only" else None
        self.observer = PourObserver(pour_model, fill_g)
        self.flow_gain = FlowGainEstimator()
        # with adapt_volume its gain replaces the flow gain's (planner.volume_scale)
        self.volume = (VolumeScaleEstimator(pour_model, delay_s=self.observer.measure_delay_s)
                       if cfg.adapt_volume else None)
        self.pace = PaceBelief() if cfg.learn_pace else None
        self.cup_com = np.array(cfg.cup_com_in_cup)
        self.q_ref = np.asarray(home_q, float).copy()
        home = self.model.kinematics(self.q_ref)
        self.home_lip = home.lip_pos
        self.home_rot = home.cup_rot
        self._ur = np.zeros(6)
        self._slew_step = np.array([cfg.slew_lin] * 3 + [cfg.slew_rot] * 3) * dt
        self._prev_twist = np.zeros(6)
        self._dq_cmd = np.zeros(7)
        self._accel = np.zeros(3)
        self.counters = RobotCounters()
        self.tracking = TrackingLog()
        self.evidence: list[tuple[float, str, float]] = []     # (t, action, poured estimate) of every update
        self._push_action: str | None = None
        self._last_evidence_t = -math.inf
        self._done_since: float | None = None
        self.last_push_t = -math.inf
        self._onset_g = 0.0
        self._joint_pace = getattr(self.belief, "pace", None) is not None     # more/less read through the pace
        self.less_readings = LessReadings(self.observer.measure_delay_s)
        self._push_evidence = 0
        self.pour_start_t = 0.0
        source: PlanSource | None = None              # last: a planner process starts only for a whole stack
        if self.planner is not None:
            source = (ProcessPlanner(pour_model, mpc, cfg.skill_weight, self.planner.mpc.K, self.planner)
                      if cfg.planner == "async" else LockstepPlanner(self.planner, cfg.plan_latency_s, dt))
        self.plan_client = PlanClient(source, cfg.mpc_hz, pour_model, cfg.stop_latch)

    # ------------------------------------------------------------ plan stage
    @property
    def plans(self) -> PlanSource | None:
        """Where plans come from (planner.service); None for admittance-only."""
        return self.plan_client.source

    @property
    def plan(self) -> Plan:
        """The plan the tick follows now (set: what a test or a tool makes it follow until the next swap)."""
        return self.plan_client.plan

    @plan.setter
    def plan(self, plan: Plan) -> None:
        self.plan_client.plan = plan

    @property
    def _next_plan_t(self) -> float:
        return self.plan_client.next_t

    # ---------------------------------------------------------------- helpers
    def payload(self) -> Payload:
        """Cup + estimated contents, with their joint centre of mass in the cup frame."""
        contents = self.observer.cup_g / 1000.0
        geom_r = self.pour_model.cup_radius_m
        h = self.observer.volume_scale * contents / self.pour_model.density_kg_m3 / (math.pi * geom_r ** 2)
        com_contents = np.array([0.0, 0.0, -0.5 * self.pour_model.cup_height_m + 0.5 * h])
        total = self.cfg.cup_empty_kg + contents
        com = (self.cfg.cup_empty_kg * self.cup_com + contents * com_contents) / total
        return Payload(total, com)

    def _hold_twist(self, lip_pos: np.ndarray, cup_rot: np.ndarray, tilt: float) -> np.ndarray:
        """Pull the lip back to its pour point and the cup's roll/yaw back to the pour plane (tilt left free).
        The soft side of the QP's hard pour-plane band."""
        c = self.cfg
        v = c.hold_gain_lin * (self.home_lip - lip_pos)
        n = norm(v)
        if n > c.hold_speed_max:
            v *= c.hold_speed_max / n
        r_des = pin.utils.rpyToMatrix(tilt, 0.0, 0.0) @ self.home_rot
        err = pin.log3(r_des @ cup_rot.T)
        err[0] = 0.0
        return np.concatenate([v, c.hold_gain_rot * err])

    def _track_onset(self, t: float, pushed: bool) -> None:
        """A push that follows ``ONSET_QUIET_S`` without one is a new push: note what the bowl held then."""
        if pushed:
            if t - self.last_push_t > ONSET_QUIET_S:
                self._new_onset(t)
            self.last_push_t = t

    def _read_evidence(self, t: float, classified: str) -> str | None:
        """``_evidence``, and a change of action within one push starts a new onset (a stop straight after
        a held "less" was begun when the stop began, not when the less did)."""
        previous = self._push_action
        action = self._evidence(t, classified)
        if action is not None and previous is not None and action != previous:
            self._new_onset(t)
        return action

    def _new_onset(self, t: float) -> None:
        self._onset_g = self.observer.poured_g
        self._push_evidence = 0
        if self._joint_pace:
            self.less_readings.onset(t, self.observer.rate_g_s)

    def _evidence_amount(self, action: str) -> float:
        """The poured amount a push is evidence at. With ``onset_evidence``: the amount when the push began,
        for a stop and for the first reading of any push (the person decided then; the classifier reads a
        push 0.1-0.5 s later, while the stream still runs, and a stop read late says the target is higher
        than it is); a held more/less read again later is read at the amount then (the person still
        holds it). Else the amount when the classifier reads it."""
        n = self._push_evidence
        self._push_evidence += 1
        if self.cfg.onset_evidence and (action == "stop" or n == 0):
            return self._onset_g
        return self.observer.poured_g

    def _joint_evidence(self, t: float, action: str, x_e: float, first: bool) -> None:
        """A push read through the joint pace (belief.pace.JointPaceParams): the first reading of a "less"
        at the stream the person reacted to, once the scale shows it (scenarios.less_readings); every other
        push at once, at the rate now."""
        rate: float | None = self.observer.rate_g_s
        if action == "less" and first:
            rate = self.less_readings.read(t, x_e)
            if rate is None:
                return
        self.belief.update(self.obs_model, action, x_e, rate_g_s=rate)

    def _apply_less(self, t: float, due: list[tuple[float, float]]) -> None:
        """Waiting "less" readings now due: evidence at their peak stream, and a replan on them."""
        for x_e, peak in due:
            self.belief.update(self.obs_model, "less", x_e, rate_g_s=peak)
        if due:
            self.plan_client.next_t = t

    def _expected_gap_g(self) -> float:
        """E_belief[max(beta - poured, 0)] (g): what is left to pour, as the robot believes it."""
        return expected_left(*self.belief.compressed(32), self.observer.poured_g)

    def read_push(self, kin: Kinematics, wrench_at_lip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One admittance tick: the person's twist (at the lip, at the grip) from their wrench at the lip.

        The person holds the cup by its body: the admittance reads the push about the grip (the empty cup's
        centre of mass in the robot's model) and moves the cup as a rigid body about it. Read at the lip
        instead, a stop's upward pull on a steeply tilted cup has a moment that tilts it *further*
        (measured, population 0.2.2 person 46: 28 N up with 2.2 N m back at 1.1 rad read as +0.09 rad/s, a
        "more", and the cup tipped on to 1.4 rad while the person pulled it back).
        ``push_pivot`` = "grip": the cup turns about the grip (a rigid body held there; the lip swings and the
        hold twist brings it back); "lip": the same twist turns it about the lip (the pour point stays put)."""
        grip = kin.sensor_pos + kin.cup_rot @ self.cup_com
        uh_grip = self.admittance.step(shift_wrench(wrench_at_lip, kin.lip_pos, grip))
        if self.cfg.push_pivot == "lip":        # the same twist, its rotation about the lip: the lip stays put
            return uh_grip, uh_grip
        return shift_twist(uh_grip, grip, kin.lip_pos), uh_grip

    def _slew(self, target: np.ndarray) -> np.ndarray:
        step = self._slew_step
        self._ur = self._ur + np.clip(target - self._ur, -step, step)
        return self._ur

    def new_pour(self, t: float, fill_g: float, q: np.ndarray) -> None:
        """The cup was refilled (upright, at rest, at ``q``): learn the F/T bias again with the new load and
        start the motion state afresh there (what is learnt about the person is kept)."""
        self.q_ref = np.asarray(q, float).copy()
        self.admittance.reset()
        self.qp.reset()
        self.speed_guard.reset()
        self._ur[:] = 0.0
        self._dq_cmd = np.zeros(7)
        self._prev_twist = np.zeros(6)
        self._accel = np.zeros(3)
        self.plan_client.new_pour(t)
        if self._joint_pace:
            self._apply_less(t, self.less_readings.flush())
        self.observer.refill(fill_g)
        self.wrench_estimator.rebias()
        self.pour_start_t = t
        self._done_since = None

    # ------------------------------------------------------------------- tick
    def tick(self, t: float, q: np.ndarray, dq: np.ndarray, ft: np.ndarray, scale_g: float) -> TickInfo:
        kin = self.model.kinematics(q)
        tilt = tilt_angle(kin.cup_rot)
        self.observer.update(scale_g, tilt, self.dt)
        if self.volume is not None:
            self.observer.volume_scale, self.observer.flow_gain = self.volume.update(
                t, self.observer.rate_g_s, tilt, self.observer.cup_g, self.observer.stalled)
        elif self.cfg.adapt_flow:
            self.observer.flow_gain = self.flow_gain.update(self.observer.rate_g_s, self.observer.expected_g_s,
                                                            self.observer.stalled, self.dt)
        twist_meas = kin.jacobian @ dq
        self.tracking.measured(twist_meas)
        a_raw = (twist_meas[:3] - self._prev_twist[:3]) / self.dt
        self._accel += 0.2 * (a_raw - self._accel)       # 5 ms low-pass: little lag at shake frequencies
        self._prev_twist = twist_meas
        wrench = self.wrench_estimator.estimate(ft, kin.cup_rot, kin.sensor_pos, kin.lip_pos, self.payload(),
                                                self._accel)
        if self.reflex.update(kin.jacobian, wrench):
            return self._brake(t, q, tilt)
        uh, uh_grip = self.read_push(kin, wrench)
        pushed = bool(np.any(uh_grip))
        self._track_onset(t, pushed)
        event = self.classifier.push(uh_grip, self.admittance.disturbance)
        action = None
        if self.admittance.disturbance:
            self.counters.disturbances += 1
        if event is not None:
            action = self._read_evidence(t, event.action)
            if action is not None:
                if self.pace is not None:       # before the goal update: the gap the person saw the push in
                    self.pace.update(action, self.observer.rate_g_s, self._expected_gap_g())
                first = self._push_evidence == 0
                x_e = self._evidence_amount(action)
                if self._joint_pace:
                    self._joint_evidence(t, action, x_e, first)
                else:
                    self.belief.update(self.obs_model, action, x_e)
                self.evidence.append((t, action, x_e))
                self.skills.observe_action(event.action, self.cfg.evidence_repeat_s, event.frequency_hz,
                                           event.amplitude)
                if self.plan_client.evidence(t, action, self.observer.poured_g):     # replan now
                    self.counters.stop_latches += 1
            elif event.action == "none" and self.observer.stalled:
                self.skills.observe_stall(self.classifier.p.decision_s)

        if self._joint_pace:
            self._apply_less(t, self.less_readings.see(t, self.observer.rate_g_s))
        if self.plan_client.due(t, self.wrench_estimator.calibrated):
            self.plan_client.submit(t, self._observation(t, tilt), self.belief)
            self.counters.replans += 1
        self.plan_client.swap(t)
        u_plan = yield_to_push(self.plan.twist(t, tilt, self.observer.effective_cup_kg), uh)
        ur = self._slew(u_plan + self._hold_twist(kin.lip_pos, kin.cup_rot, tilt))
        give = self.speed_guard.give(kin.jacobian, dq, self._dq_cmd)     # the servos' give under a pull
        asked = ur + uh
        u = self.speed_guard.target(asked, give)
        res = self.qp.solve(q, kin.jacobian, u, self.dt, cup_rot=kin.cup_rot)
        dq_cmd = res.dq
        if not res.fallback:               # the give must not carry the hand too fast
            dq_cmd = self.speed_guard.limit(res.dq, kin.jacobian, dq, self._dq_cmd, self.qp.rows(), give)
            if dq_cmd is not res.dq:
                self.qp.reset(dq_cmd)      # the next tick's acceleration box is about what was sent
        if not res.fallback and not pushed:            # free motion: log how well the twist is realised
            self.tracking.commanded(asked, kin.jacobian @ dq_cmd)   # against the unshaped target
        band = self.cfg.tracking_band_rad
        # q_ref follows the measured q within a band (a push is yielded to, not fought) but never leaves the
        # position limit's inner line: otherwise a sustained push drags q_ref, and the joint with it, past
        # the limit a band at a time (measured: 25 N down for 6 s took joint 4 0.18 mrad past its URDF limit).
        self.q_ref = np.clip(np.clip(self.q_ref + dq_cmd * self.dt, q - band, q + band), self._q_ref_lo,
                             self._q_ref_hi)
        tau_ff = self.model.feedforward_torque(q, (dq_cmd - self._dq_cmd) / self.dt)
        self._dq_cmd = dq_cmd
        return TickInfo(uh=uh, ur=ur.copy(), dq_cmd=dq_cmd, tau_ff=tau_ff, tilt=tilt,
                        primitive=PRIMITIVE_CODES[self.plan.name], fallback=res.fallback, pushing_action=action,
                        disturbance=self.admittance.disturbance)

    def _observation(self, t: float, tilt: float) -> Observation:
        """What the planner is told when it is asked for a plan: with a joint pace, the posterior medians of
        the person's approach time and slowest stream; with the grid pace, its approach time."""
        approach, slowest = None if self.pace is None else self.pace.median_s(), None
        if self._joint_pace:
            approach, slowest = self.belief.pace_quantiles(0.5)
        return Observation(t=t, poured_g=self.observer.poured_g, cup_g=self.observer.cup_g, tilt=tilt,
                           stalled=self.observer.stalled, skill_prior=self.skills.posterior(),
                           flow_gain=self.observer.flow_gain, approach_s=approach, slowest_g_s=slowest,
                           volume_scale=self.observer.volume_scale)

    def _brake(self, t: float, q: np.ndarray, tilt: float) -> TickInfo:
        """Overload reflex: hold where the arm is, on the brakes, with nothing winding up meanwhile (a plan
        still in the planner is dropped: it was made for an arm that was moving; replan on release)."""
        self.plan_client.brake(t)
        self.admittance.reset()
        self.qp.reset()
        self.speed_guard.reset()
        self._ur[:] = 0.0
        self._dq_cmd = np.zeros(7)
        self.q_ref = q.copy()
        zero = np.zeros(7)
        return TickInfo(uh=np.zeros(6), ur=np.zeros(6), dq_cmd=zero, tau_ff=zero, tilt=tilt,
                        primitive=PRIMITIVE_CODES[self.plan.name], fallback=False, brake=True)

    def _evidence(self, t: float, action: str) -> str | None:
        """Turn the classifier's 10 Hz actions into belief evidence: one observation when a push starts
        or changes, then one more per ``evidence_repeat_s`` while it lasts (a held push is one message,
        not ten a second). A "more" while no stream flows is a "resume" ("not done yet")."""
        if action == "none":
            self._push_action = None
            return None
        if action == "more" and self.observer.rate_g_s < 1.0:
            action = "resume"
        if action != self._push_action or t - self._last_evidence_t >= self.cfg.evidence_repeat_s:
            self._push_action = action
            self._last_evidence_t = t
            return action
        return None

    def close(self) -> None:
        """Stop the planner process, if there is one (idempotent)."""
        self.plan_client.close()

    def pour_finished(self, t: float, quiet_s: float) -> bool:
        """The robot's own view that the pour is over: it chose to stop, the cup has been upright with no
        stream for ``quiet_s`` and nobody pushed meanwhile (so the person had time to object)."""
        tilt = tilt_angle(self.model.data.oMf[self.model.cup_frame].rotation)
        if self.planner is not None:       # our policy brings the cup upright itself
            resting = self.plan.name == "stop" and tilt < self.cfg.upright_rad
        else:                              # the baseline holds where the person left it: below the onset will do
            resting = tilt < onset_tilt(self.pour_model, self.observer.effective_cup_kg) - 0.03
        done = self.observer.scale_g >= 1.0 and abs(self.observer.rate_g_s) < 0.5 and resting
        if not done:
            self._done_since = None
            return False
        if self._done_since is None:
            self._done_since = t
        return t - self._done_since >= quiet_s and t - self.last_push_t >= quiet_s
