"""The robot side of one control tick: sensors in, joint command out.

Builds the robot's parts from its config and runs them as a pipeline of stages, each its own object:
sense (scenarios.sense: kinematics, F/T compensation, the scale's observer) -> the overload reflex ->
learn (scenarios.learn: admittance, push classification, goal and skill posteriors) -> plan
(scenarios.plan_client: the plan buffer beside the tick) -> shared control and joint command
(scenarios.command: yield, hold, slew, speed guard, whole-body QP). It is handed sensor readings only:
joint states, the raw F/T sample and the scale; never the world's truth.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from belief.actions import ClassifierParams, PushClassifier
from belief.observation import MODELS as OBSERVATION_MODELS
from belief.pace import JointPaceParams, PaceBelief
from belief.particles import GridBelief, ParticleBelief
from belief.lapse import LapsePrior
from belief.point import FixedGuess, PointEstimate
from belief.skills import SkillBelief
from control.admittance import Admittance, AdmittanceParams, Payload, WrenchEstimator
from control.reflex import OverloadReflex
from control.robot_model import RobotModel, ToolMount, tilt_angle
from control.speed_guard import SpeedGuard
from control.tracking import TrackingLog
from control.wbqp import QPParams, WholeBodyQP
from planner.api import Observation, Plan, Planner, PourObserver
from planner.flow_gain import FlowGainEstimator
from planner.mpc import MPCParams
from planner.pour_model import PourModelParams, onset_tilt
from planner.primitives import PRIMITIVE_CODES
from planner.service import LockstepPlanner, PlanSource, ProcessPlanner
from planner.volume_scale import VolumeScaleEstimator
from scenarios.command import HoldGains, JointCommand, SharedControl
from scenarios.learn import LearnStage, Learnt
from scenarios.plan_client import PlanClient
from scenarios.sense import Sensed, SenseStage


POLICIES = ("belief_mpc", "admittance_only", "fixed", "point_estimate", "oracle")
"""belief_mpc: ours (Bayes over beta + MPC); admittance_only: yields, never moves by itself; fixed: plans for the
prior's mean and never learns; point_estimate: plans for one estimate stepped by each push (belief.point);
oracle: ours told the person's target (the runner narrows its prior to it, ``scenarios.runner.oracle_prior``):
not a robot anyone can build, but the floor of pushing for any robot that learns beta, the rest being the
person's pace, stops and the planner."""


# What the "policy default" keys (None, or pace_model "auto") of RobotConfig mean. Ours since 0.4.0: the stop
# latch, the pace learnt jointly with beta, a 2 g/s floor. Chosen on the population's people 0-24 (sessions 8-9)
# and kept because it held on the 51 people it was not chosen on (people 25-75 of studies/population.toml,
# 14 % less pushing than the 0.3 default, Wilcoxon p 0.013; docs/population_history.md, the 0.4.2
# section). The baselines keep the settings they have been measured with since 0.3 (no latch, gap model,
# 8 g/s), so comparisons across versions stay paired.
# 0.4.1 adds the stop that waits below the onset (2.5 s = the session's quiet_s, how long the robot already
# assumes a person takes to object; the 0.15 rad margin from the onset's volume error): on the same 76 people,
# 0 % median change (most people never see it) but p 0.0001, later pours 5.7 -> 3.5 s, 15 % below
# point_estimate (p 0.01).
# 0.4.3 prices the person's resume push (push_weight 4e-3: a 6.3 g error, ~1.5 s of the person's time at ten
# times the robot's time weight, stated in 0.2.1 and not refitted) and learns the material's volume per gram
# with the flow gain (adapt_volume, planner.volume_scale, built in 0.3.7). Found on the oracle's people 13 and
# 17 (it stopped 2.2 g short of a known target and would not pour them unpriced; water 7.5 % lighter than
# nominal streamed 3x the planned trickle); on people 0-75, 4.8 % less pushing than 0.4.2 (p 0.0026; noisy
# people none worse off than admittance-only, 2 of 12 before); confirmed on people 76-111 (README "Population").
# 0.4.4 holds the lip within a few cm of its pour point against a push (hold_lip, control.shared_control; its
# 3 / 5 cm chosen a priori): on people 0-75 no change in pushing (0.0 %, p 0.69), spills 43 -> 6 g in all
# (runs over 1 g: 5 -> 2). hold_pour_tilt (a push to tilt further held near the pour tilt) stays off: 0.0 %
# median but p 0.033 towards more pushing, for a lower error of delayed people (population-0.4.4-hold).
# 0.4.5 lets a watching person stop the pour (expect_stop 0.9: the planner's prior that the person watches,
# 1 once they have pushed; planner.mpc._expected_cost conditions the watching branch on the targets the bowl
# has not passed and on the person slowing a fast stream before they stop it). 0.9 is the value the key was
# built with in 0.3.0, not refitted (README "Population").
POLICY_DEFAULTS = {"belief_mpc": {"stop_latch": True, "pace_model": "joint", "min_stream_g_s": 2.0,
                                  "stop_pause_s": 2.5, "push_weight": 4e-3, "adapt_volume": True,
                                  "hold_pour_tilt": False, "hold_lip": True, "expect_stop": 0.9}}
POLICY_DEFAULTS["oracle"] = POLICY_DEFAULTS["belief_mpc"]
BASELINE_DEFAULTS = {"stop_latch": False, "pace_model": "gap", "min_stream_g_s": 8.0, "stop_pause_s": 0.0,
                     "push_weight": 0.0, "adapt_volume": False, "hold_pour_tilt": False,
                     "hold_lip": False, "expect_stop": 0.0}


# The joint posterior's sample the planner reads the stream cap from (belief.particles pace_sample): the median
# of 256 equal-weight draws is within ~3 % of posterior mass of the exact median (0.5 / sqrt(256)).
PACE_SAMPLE = 256


def resolved(cfg: "RobotConfig") -> "RobotConfig":
    """``cfg`` with its policy-default keys filled in (POLICY_DEFAULTS). pace_model "auto" is the joint pace
    only where it applies (particles without resample-move); explicit values are kept as given."""
    base = POLICY_DEFAULTS.get(cfg.policy, BASELINE_DEFAULTS)
    changes: dict = {}
    for key, value in base.items():               # None: the policy's ("auto" for pace_model, below)
        if key != "pace_model" and getattr(cfg, key) is None:
            changes[key] = value
    if cfg.pace_model == "auto":
        joint_ok = cfg.belief == "particles" and not cfg.resample_move
        changes["pace_model"] = base["pace_model"] if joint_ok else "gap"
    return dataclasses.replace(cfg, **changes) if changes else cfg


def mpc_params(cfg: "RobotConfig") -> MPCParams:
    """The planner's parameters for a robot config (its policy defaults resolved)."""
    cfg = resolved(cfg)
    return MPCParams(solver=cfg.solver, push_weight=cfg.push_weight, min_rate_g_s=cfg.min_stream_g_s,
                     stop_share=cfg.expect_stop, compiled=cfg.mpc_compiled, stop_pause_s=cfg.stop_pause_s,
                     rollout=cfg.mpc_rollout)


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
    push_weight: float | None = None      # the planner's price of a person's push (MPCParams); None: policy's
    adapt_flow: bool = True               # learn a flow gain from the scale (planner.flow_gain)
    adapt_volume: bool | None = None      # learn the material's volume per gram with the gain (planner.volume_scale)
    resample_move: bool = False           # MH move step after resampling / on a surprising push (particles)
    min_stream_g_s: float | None = None   # the planner's slowest stream cap (MPCParams.min_rate_g_s); None: policy's
    expect_stop: float | None = None      # prior P(the person watches and stops an overshooting pour) (MPCParams.stop_share); None: policy's
    less_ceiling: bool = False            # after a "less" at r, this pour's stream cap is at most r / a (scenarios.learn)
    joint_stream_cap: bool = False        # the stream cap from the joint (beta, pace) posterior (planner.mpc.wanted_stream)
    stop_pause_s: float | None = None     # the robot's own stop waits this long below the onset (MPCParams.stop_pause_s)
    onset_evidence: bool = False          # a push is evidence at the amount when it began (RobotStack._evidence_amount)
    push_pivot: str = "grip"              # what a push's rotation turns the cup about: grip | lip (read_push)
    learn_pace: bool = False              # learn the person's approach time from more/less pushes (belief.pace)
    pace_model: str = "auto"              # auto | gap | joint: more/less read through the person's pace, learnt with beta
    stop_latch: bool | None = None        # a person's stop ends the pour until resume/more (scenarios.plan_client)
    hold_pour_tilt: bool | None = None    # a push to tilt further is held near the plan's pour tilt (shared_control)
    hold_lip: bool | None = None          # a push carrying the lip off its pour point is held a few cm out
    mpc_hz: float = 10.0
    planner: str = "lockstep"             # lockstep: solved in the tick, released after plan_latency_s; async: own process
    plan_latency_s: float = 0.0           # a plan computed at t takes over at t + this (lockstep planner)
    solver: str = "sqpmethod"
    mpc_compiled: bool = True             # the NLPs as compiled C where a compiler runs (planner.codegen): same plans
    mpc_rollout: str = "exact_tilt"       # the NLP's roll-out of a tilt-pour: exact_tilt | euler (MPCParams.rollout)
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


@dataclass(slots=True)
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
    blind_ticks: int = 0         # ticks with a NaN or infinite joint reading (q or dq): braked, nothing learnt
    stop_latches: int = 0        # pours ended by the person's stop (stop_latch)


class RobotStack:
    """Everything on the robot side, stepped once per control tick as a pipeline of stages:
    sense (scenarios.sense) -> overload reflex -> learn (scenarios.learn) -> plan (scenarios.plan_client)
    -> shared control -> joint command (scenarios.command)."""

    def __init__(self, cfg: RobotConfig, urdf_path: str, mount: ToolMount, home_q: np.ndarray,
                 pour_model: PourModelParams, fill_g: float, dt: float, rng: np.random.Generator,
                 armature: np.ndarray | None = None) -> None:
        cfg = resolved(cfg)
        self.cfg = cfg
        self.dt = dt
        self.model = RobotModel(urdf_path, mount)
        if armature is not None:
            self.model.set_armature(armature)
        self.adm_params = AdmittanceParams()
        self.wrench_estimator = WrenchEstimator(self.adm_params)
        self._admittance = Admittance(self.adm_params, dt)
        self._reflex = OverloadReflex(self.model.tau_max, dt)
        self.qp = WholeBodyQP(self.model.q_min, self.model.q_max, self.model.dq_max, self.model.ddq_max, home_q,
                              QPParams(backend=cfg.qp_backend))
        self.speed_guard = SpeedGuard(self.qp.v_cmd_max, self.qp.w_cmd_max, self.qp.ddq_max, dt)
        self.classifier = PushClassifier(ClassifierParams(), dt)
        if cfg.policy not in POLICIES:
            raise ValueError(f"unknown policy {cfg.policy!r} (allowed: {', '.join(POLICIES)})")
        self.belief = make_belief(cfg, rng)
        self.obs_model = OBSERVATION_MODELS[cfg.observation]()
        self.skills = SkillBelief(prior=(2.0, cfg.skill_prior_shake, cfg.skill_prior_tap, 0.5))
        self.pour_model = pour_model
        mpc = mpc_params(cfg)
        self.planner = Planner(pour_model, mpc, cfg.skill_weight) if cfg.policy != "admittance_only" else None
        self.observer = PourObserver(pour_model, fill_g)
        self.flow_gain = FlowGainEstimator()
        # with adapt_volume its gain replaces the flow gain's (planner.volume_scale)
        self.volume = (VolumeScaleEstimator(pour_model, delay_s=self.observer.measure_delay_s)
                       if cfg.adapt_volume else None)
        self.pace = PaceBelief() if cfg.learn_pace else None
        self.cup_com = np.array(cfg.cup_com_in_cup)
        self.tracking = TrackingLog()
        self.counters = RobotCounters()
        home = self.model.kinematics(np.asarray(home_q, float))
        self.sense = SenseStage(self.model, pour_model, self.observer, self.wrench_estimator, self.flow_gain,
                                cfg.adapt_flow, self.volume, cfg.cup_empty_kg, self.cup_com, dt)
        self.learn = LearnStage(self.admittance, self.classifier, self.belief, self.obs_model, self.skills,
                                self.pace, self.observer, self.cup_com, cfg.push_pivot, cfg.onset_evidence,
                                cfg.evidence_repeat_s)
        # the reflex and the push read in the sense stage's compiled call, where it senses a whole tick
        self.sense.attach_reflex_and_push(self.reflex, self.learn)
        self.shared = SharedControl(HoldGains(cfg.hold_gain_lin, cfg.hold_gain_rot, cfg.hold_speed_max,
                                              cfg.slew_lin, cfg.slew_rot), home.lip_pos, home.cup_rot, dt)
        self.command = JointCommand(self.model, self.qp, self.speed_guard, self.tracking, home_q,
                                    cfg.tracking_band_rad, dt)
        self.evidence = self.learn.evidence     # (t, action, poured estimate) of every update
        self.less_readings = self.learn.less_readings
        self._joint_pace = self.learn.joint_pace
        self._done_since: float | None = None
        self.pour_start_t = 0.0
        source: PlanSource | None = None              # last: a planner process starts only for a whole stack
        if self.planner is not None:
            source = (ProcessPlanner(pour_model, mpc, cfg.skill_weight, self.planner.mpc.K, self.planner)
                      if cfg.planner == "async" else LockstepPlanner(self.planner, cfg.plan_latency_s, dt))
        self.plan_client = PlanClient(source, cfg.mpc_hz, pour_model, cfg.stop_latch)
        self._background_done = True             # after_tick's work is done for the last tick (none yet)
        self._last_tilt = 0.0                    # the cup's tilt at the last tick with a joint reading
        self.late_background = 0                 # ticks that did it for a driver that had not called after_tick

    @property
    def reflex(self) -> OverloadReflex:
        """The overload reflex (read-only: the sense stage's compiled call holds it; change its ``p`` instead)."""
        return self._reflex

    @property
    def admittance(self) -> Admittance:
        """The push's admittance (read-only, as ``reflex``: the learn stage and the sense call hold it)."""
        return self._admittance

    @property
    def q_ref(self) -> np.ndarray:
        """The position reference sent with this tick's velocity command (scenarios.command)."""
        return self.command.q_ref

    @property
    def last_push_t(self) -> float:
        return self.learn.last_push_t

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
        return self.sense.payload()

    def _take_learnt(self, t: float, learnt: Learnt) -> None:
        """The learn stage's output into the plan stage: new evidence asks for a plan now, and a person's stop
        may latch the pour (stop_latch)."""
        if learnt.action is not None and self.plan_client.evidence(t, learnt.action, self.observer.poured_g):
            self.counters.stop_latches += 1
        if learnt.replan:
            self.plan_client.replan_now(t)

    def new_pour(self, t: float, fill_g: float, q: np.ndarray) -> None:
        """The cup was refilled (upright, at rest, at ``q``): learn the F/T bias again with the new load and
        start the motion state afresh there (what is learnt about the person is kept)."""
        self.command.reset(q)
        self.shared.reset()
        self.plan_client.new_pour(t)
        if self.learn.new_pour():
            self.plan_client.replan_now(t)
        self.sense.new_pour(fill_g)
        self.pour_start_t = t
        self._done_since = None

    # ------------------------------------------------------------------- tick
    def tick(self, t: float, q: np.ndarray, dq: np.ndarray, ft: np.ndarray, scale_g: float) -> TickInfo:
        """One 1 kHz tick: sense, reflex, learn, plan swap, shared control, joint command. Call ``after_tick``
        once the command is out (else the next tick does its work first, counted in ``late_background``)."""
        if not self._background_done:            # the last tick's driver did not call after_tick
            self.late_background += 1
            self._background()
        self._background_done = False
        q, dq = np.asarray(q, float), np.asarray(dq, float)
        sensed = self.sense.step(t, q, dq, ft, scale_g)
        if sensed is None:                       # a NaN or infinite joint reading
            return self._blind(q)
        kin, tilt = sensed.kin, sensed.tilt
        self._last_tilt = tilt
        self.tracking.measured(sensed.twist)
        if self._braked(sensed):
            return self._brake(t, q, tilt)
        # the belief's updates wait for after_tick where the planner is asked there (a process), else they
        # run here, before the request this tick may make (scenarios.learn)
        defer = self.plan_client.defers
        learnt = self.learn.step(sensed, defer)
        if self.admittance.disturbance:
            self.counters.disturbances += 1
        self._take_learnt(t, learnt)
        if self.plan_client.due(t, self.wrench_estimator.calibrated):
            self.plan_client.submit(t, lambda: self._observation(t, tilt), self.belief)
            self.counters.replans += 1
        self.plan_client.swap(t)
        plan = self.plan_client.plan
        cup_kg = self.observer.effective_cup_kg
        pour_tilt = plan.pour_tilt(t, cup_kg) if self.cfg.hold_pour_tilt else None
        ur = self.shared.step_plan(plan, t, cup_kg, learnt.uh, kin, tilt, pour_tilt, self.cfg.hold_lip)
        out = self.command.step(q, dq, kin, ur, learnt.uh, learnt.pushed)
        # positional, in TickInfo's field order (uh, ur, dq_cmd, tau_ff, tilt, primitive, fallback, pushing_action,
        # disturbance): keywords cost ~0.6 us more a tick
        return TickInfo(learnt.uh, ur, out.dq_cmd, out.tau_ff, tilt, PRIMITIVE_CODES[plan.name], out.fallback,
                        learnt.action, self.admittance.disturbance)

    def _braked(self, sensed: Sensed) -> bool:
        """The overload reflex's answer this tick: the compiled sense call's, where it ran the reflex
        (SenseStage.attach_reflex_and_push), else the reflex's own update on the sensed wrench."""
        if sensed.braked is not None:
            return sensed.braked
        return self.reflex.update(sensed.kin.jacobian, sensed.wrench, sensed.load)

    def after_tick(self) -> None:
        """Work that has no deadline, done once the tick's command is out and before anything changes the
        robot's state: the request to a planner process that the tick made (building the observation,
        compressing the belief, pickling, the pipe: ~0.3 ms of a 1 ms period) and the receipt of an answer
        that has arrived (unpickling, ~0.1 ms; the next tick swaps it in). A lockstep planner has neither:
        its solve is part of the tick that asks. Where the planner is asked here, the belief's updates on the
        push the tick read run here too, first (LearnStage.apply_pending: 0.3-0.9 ms for 5000 particles)."""
        self._background()
        self._background_done = True

    def _background(self) -> None:
        """The learning the tick held (before the request it feeds), then the plan client's sending and
        receiving."""
        if self.learn.pending:
            self.learn.apply_pending()
        self.plan_client.background()

    def _observation(self, t: float, tilt: float) -> Observation:
        """What the planner is told when it is asked for a plan: with a joint pace, the posterior medians of
        the person's approach time and slowest stream (and, with ``joint_stream_cap``, a sample of the joint
        posterior for the stream cap); with the grid pace, its approach time."""
        approach, slowest = None if self.pace is None else self.pace.median_s(), None
        sample = None
        if self._joint_pace:
            approach, slowest = self.belief.pace_quantiles(0.5)
            if self.cfg.joint_stream_cap:
                sample = self.belief.pace_sample(PACE_SAMPLE)
        return Observation(t=t, poured_g=self.observer.poured_g, cup_g=self.observer.cup_g, tilt=tilt,
                           stalled=self.observer.stalled, skill_prior=self.skills.posterior(),
                           flow_gain=self.observer.flow_gain, approach_s=approach, slowest_g_s=slowest,
                           volume_scale=self.observer.volume_scale, watch=self._watch(), pace_sample=sample,
                           stream_ceiling_g_s=self.learn.less_ceiling_g_s if self.cfg.less_ceiling else None)

    def _watch(self) -> float | None:
        """P(this person watches the pour and stops it past their target), for the planner's expected-stop
        model (``expect_stop`` > 0): its prior ``expect_stop`` until the person has pushed at all this session,
        then 1 (a person who never watches never pushes). None: the model is off."""
        if not self.cfg.expect_stop > 0.0:
            return None
        return 1.0 if self.learn.evidence else self.cfg.expect_stop

    def _blind(self, q: np.ndarray) -> TickInfo:
        """A NaN or infinite joint reading (q or dq), or an implausible joint speed (SenseStage.dq_plausible):
        brake (the QP's counted fallback) and leave every estimate as it was. Passed on, it made the tilt NaN, which the scale observer's law cannot take (the tick
        raised), and a NaN twist or pose poisoned the hand's acceleration filter, the F/T estimate and the
        admittance for the rest of the run, so that no push was read again (review of session 20)."""
        self.counters.blind_ticks += 1
        out = self.command.blind()
        zero = np.zeros(6)
        return TickInfo(uh=zero, ur=zero.copy(), dq_cmd=out.dq_cmd, tau_ff=out.tau_ff, tilt=self._last_tilt,
                        primitive=PRIMITIVE_CODES[self.plan.name], fallback=True)

    def _brake(self, t: float, q: np.ndarray, tilt: float) -> TickInfo:
        """Overload reflex: hold where the arm is, on the brakes, with nothing winding up meanwhile (a plan
        still in the planner is dropped: it was made for an arm that was moving; replan on release)."""
        self.plan_client.brake(t)
        self.learn.brake()
        self.command.reset(q)
        self.shared.reset()
        zero = np.zeros(7)
        return TickInfo(uh=np.zeros(6), ur=np.zeros(6), dq_cmd=zero, tau_ff=zero, tilt=tilt,
                        primitive=PRIMITIVE_CODES[self.plan.name], fallback=False, brake=True)

    def close(self) -> None:
        """Apply the learning a last tick held (a driver that never called after_tick: the belief the summary
        reads is then whole), and stop the planner process, if there is one (idempotent)."""
        self.learn.apply_pending()
        self.plan_client.close()

    def pour_finished(self, t: float, quiet_s: float) -> bool:
        """The robot's own view that the pour is over: it chose to stop, the cup has been upright with no
        stream for ``quiet_s`` and nobody pushed meanwhile (so the person had time to object)."""
        tilt = tilt_angle(self.model.cup_rotation)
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
        return t - self._done_since >= quiet_s and t - self.learn.last_push_t >= quiet_s
