"""The episode runner: builds world and robot from a scenario and steps them together.

Only this module sees both sides. Each tick: the world steps with the last
joint command (the person pushes inside it), the robot gets the sensor part
of the readout and returns the next command; the trace records both the
robot's view and the world's truth.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from belief.particles import mass_within
from control.robot_model import ToolMount, panda_urdf_path
from planner.pour_model import PourModelParams
from scenarios.robot import RobotConfig, RobotStack
from scenarios.pacing import Pacer
from scenarios.robot_io import Recording, RecordingIO, SimIO, command_of
from scenarios.schema import Scenario
from scenarios.stalls import StallRecorder
from scenarios.trace import Trace
from sim.cup import CupGeometry
from sim.materials import BUILTIN, Material, material
from sim.hand import HandParams
from sim.person import Person, PersonParams
from sim.scale import ScaleParams
from sim.scene import ARMATURE, TIMESTEP_S, SceneLayout
from sim.world import SensorFaults, World

CONTACT_FORCE_N = 1.0
CONTACT_TORQUE_NM = 0.1
BELIEF_BINS = 60
RECORD_TICKS = 100          # the run records the belief every this many ticks (belief_times, convergence_s)


@dataclass
class PourResult:
    index: int
    start_s: float
    end_s: float
    target_g: float
    poured_g: float
    spill_g: float
    interaction_s: float
    human_work_j: float
    convergence_s: float | None
    finished: bool


@dataclass
class EpisodeResult:
    scenario: Scenario
    pours: list[PourResult]
    trace: Trace
    belief_times: np.ndarray
    belief_hist: np.ndarray          # (snapshots, BELIEF_BINS)
    belief_edges: np.ndarray
    robot: RobotStack
    world: World
    wall_s: float
    extra: dict = field(default_factory=dict)


def world_material(s: Scenario) -> Material:
    return material(s["material"]["name"], **s.material_overrides)


def robot_pour_model(s: Scenario, cup: CupGeometry) -> PourModelParams:
    """The robot's nominal model: the built-in material by name (never the scenario's true overrides) and
    its own cup's geometry (shape and head model)."""
    m = BUILTIN[s["material"]["name"]]
    return PourModelParams(granular=m.granular, density_kg_m3=m.density_kg_m3, cup_radius_m=cup.radius_m,
                           cup_height_m=cup.height_m, discharge_coeff=m.discharge_coeff, lip_width_m=m.lip_width_m,
                           repose_rad=m.repose_rad, beverloo_c=m.beverloo_c, beverloo_k=m.beverloo_k,
                           grain_diameter_m=m.grain_diameter_m, shake_threshold_mps2=m.shake_threshold_mps2,
                           shake_rate_per_s=m.shake_rate_per_s, tap_threshold_mps2=m.tap_threshold_mps2,
                           tap_probability=m.tap_probability, head_model=cup.head_model)


def person_params(s: Scenario) -> PersonParams:
    p = s["person"]
    model = p["model"]
    delay = p["delay_s"] if p["delay_s"] is not None else (0.6 if model == "delayed" else 0.2)
    noise = p["noise"] if p["noise"] is not None else (0.1 if model == "noisy" else 0.0)
    hand = HandParams(kind=p["hand"], rise_s=p["hand_rise_s"], jitter_deg=p["hand_jitter_deg"],
                      off_axis=p["hand_off_axis"], grip_load_n=p["hand_grip_load_n"], tremor_hz=p["hand_tremor_hz"],
                      tremor_share=p["hand_tremor_share"])
    direct = ("patience_s", "push_torque_nm", "finish_s", "min_rate_g_s", "max_rate_g_s", "anticipation_s",
              "stop_force_n", "stop_torque_nm", "stop_hold_s", "shake_force_n", "shake_hz", "shake_s", "stall_s",
              "scale_bias_g")
    return PersonParams(model=model, target_g=p["target_g"], delay_s=delay, noise=noise,
                        change_target_g=p["change_target_g"], change_at_s=p["change_at_s"], hand=hand,
                        **{k: p[k] for k in direct})


ORACLE_BAND = 0.002
"""Half-width of the oracle's prior, a share of the target: within the person's own 0.5 % stop band."""


def oracle_prior(s: Scenario) -> tuple[float, float]:
    """The ``oracle`` policy's prior: the amount the person wants the scale to show (their first target
    less their reading bias), +- ORACLE_BAND. The only place a robot is told the person's hidden target."""
    p = s["person"]
    wanted = p["target_g"] - p["scale_bias_g"]
    return wanted * (1.0 - ORACLE_BAND), wanted * (1.0 + ORACLE_BAND)


def build(s: Scenario, policy: str | None = None) -> tuple[World, RobotStack, Person]:
    """World and robot for a scenario (fresh random streams from its seed)."""
    seed = s[""]["seed"]
    world_rng, robot_rng = (np.random.default_rng(x) for x in np.random.SeedSequence(seed).spawn(2))
    c = s["cup"]
    cup = CupGeometry(radius_m=c["radius_m"], height_m=c["height_m"], empty_mass_kg=c["empty_mass_kg"],
                      head_model=c["head_model"])
    layout = SceneLayout(cup=cup)
    urdf = panda_urdf_path()
    person = Person(person_params(s), TIMESTEP_S, world_rng)
    f = s["faults"]
    world = World(urdf, layout, world_material(s), c["fill_g"], person, world_rng,
                  scale=ScaleParams(dropout_prob=f["scale_dropout"]),
                  faults=SensorFaults(nan_at_s=tuple(f["ft_nan_at_s"]), spike_at_s=tuple(f["ft_spike_at_s"])))
    r = {**s["robot"], "policy": policy or s["robot"]["policy"]}
    if r["policy"] == "oracle":
        r["prior_min_g"], r["prior_max_g"] = oracle_prior(s)
    # Every [robot] key is a RobotConfig field of the same name (a new key fails here until it is one).
    cfg = RobotConfig(**r, cup_empty_kg=cup.empty_mass_kg,
                      cup_com_in_cup=(0.0, 0.0, -0.3 * cup.height_m))
    mount = ToolMount(rotation=layout.mount_rotation, lip_in_cup=cup.lip_in_cup())
    robot = RobotStack(cfg, str(urdf), mount, np.array(layout.home_q), robot_pour_model(s, cup), c["fill_g"],
                       world.dt, robot_rng, armature=np.array(ARMATURE))
    return world, robot, person


def _convergence(times: np.ndarray, mass: np.ndarray, level: float = 0.9) -> float | None:
    """First time after which the posterior mass near the target stays >= level to the end."""
    if len(mass) == 0 or mass[-1] < level:
        return None
    below = np.nonzero(mass < level)[0]
    return float(times[0] if len(below) == 0 else times[below[-1] + 1])


@dataclass
class EpisodeHooks:
    """Calls into a run from outside it (the live viewer): ``on_build`` once the world and robot exist,
    ``on_tick`` after every tick; ``on_tick`` returning False ends the run there (the window was closed),
    and the pours so far are the result."""

    on_build: Callable[[World, RobotStack, Person], None] | None = None
    on_tick: Callable[[World, RobotStack, object, object], bool] | None = None


def run_episode(s: Scenario, policy: str | None = None,
                progress: Callable[[float, float], None] | None = None,
                hooks: EpisodeHooks | None = None, recording: Recording | None = None,
                realtime: bool = False) -> EpisodeResult:
    """Run every pour of a scenario; never raises on run-time faults (they are counted). The robot sees the
    world only through the hardware boundary (scenarios.robot_io); ``recording``: filled with the robot's
    sensor stream and commands, for a replay; ``realtime``: pace every tick to the wall clock (with the
    planner in its own process: set ``[robot] planner = "async"``) and count deadline misses."""
    world, robot, person = build(s, policy)
    pacer = Pacer(world.dt) if realtime else None
    try:
        return _run(s, world, robot, person, progress, hooks, recording, pacer)
    finally:
        try:
            robot.close()
        finally:                               # the collector comes back even if the close is interrupted
            if pacer is not None:
                pacer.release()


def _run(s: Scenario, world: World, robot: RobotStack, person: Person, progress, hooks: EpisodeHooks | None,
         recording: Recording | None, pacer: Pacer | None) -> EpisodeResult:
    on_tick = hooks.on_tick if hooks is not None else None
    if hooks is not None and hooks.on_build is not None:
        hooks.on_build(world, robot, person)
    stopped = False
    dt = world.dt
    duration = s[""]["duration_s"]
    pours_n = s["session"]["pours"]
    quiet = s["session"]["quiet_s"]
    fill = s["cup"]["fill_g"]
    max_ticks = int(round(pours_n * duration / dt)) + 2
    trace = Trace(max_ticks)
    edges = np.linspace(robot.cfg.prior_min_g, robot.cfg.prior_max_g, BELIEF_BINS + 1)
    b_times, b_hist = [], []
    results: list[PourResult] = []
    wall0 = time.perf_counter()
    sim_io = SimIO(world)
    io = sim_io if recording is None else RecordingIO(sim_io, recording)
    t_global = 0.0
    stalls = StallRecorder()
    for k in range(pours_n):
        if k > 0:
            world.refill(fill)                  # the arm is back at its start pose, at rest
            person.new_pour()
            robot.new_pour(t_global, fill, world.q)
            sim_io.reset(t_global)
            if recording is not None:
                recording.pour_starts.append((recording.ticks, t_global, fill, world.q.copy()))
        start = t_global
        interaction = work = 0.0
        mass_t, mass_v = [], []
        pending: tuple[np.ndarray, np.ndarray, float] | None = None   # the last record's (beta, weights,
                                                                     # target), copied, not yet computed
        settle_at, asked_last = 0, False
        finished = False
        ticks = int(round(duration / dt))
        if pacer is not None:
            pacer.new_pour()
        for i in range(ticks):
            if pacer is not None:
                pacer.begin()
            frame = io.read()
            rd = sim_io.truth
            t_global = frame.t
            asks = robot.counters.replans
            if pacer is None:
                info = robot.tick(t_global, frame.q, frame.dq, frame.ft, frame.scale_g)
            else:
                began = time.perf_counter()
                info = robot.tick(t_global, frame.q, frame.dq, frame.ft, frame.scale_g)
                pacer.robot_took(time.perf_counter() - began)
            io.write(command_of(robot, info))
            if pacer is not None:
                pacer.commanded()               # the deadline is the command's; the rest of the tick has none
            robot.after_tick()
            w = rd.person_wrench
            touching = np.linalg.norm(w[:3]) > CONTACT_FORCE_N or np.linalg.norm(w[3:]) > CONTACT_TORQUE_NM
            if touching:
                interaction += dt
            work += abs(float(w @ rd.cup_twist)) * dt
            trace.add(t_global, k, rd, info, robot, touching)
            stalls.tick(t_global, k, world.pour.jammed, robot.plan.name, person.mode)
            if on_tick is not None and on_tick(world, robot, rd, info) is False:
                stopped = True
                break
            asked = robot.counters.replans != asks            # this tick asked for a plan (after its command)
            if pending is not None and i >= settle_at and not asked and not asked_last:
                _settle(pending, edges, mass_v, b_hist)      # not on a tick that asks, nor the one after it
                pending = None
            asked_last = asked
            if i % RECORD_TICKS == 0:           # the record's belief, copied; what it shows, computed later
                mass_t.append(t_global)
                if pending is not None:                      # none free since the last record: now, then
                    _settle(pending, edges, mass_v, b_hist)
                pending = (robot.belief.beta.copy(), robot.belief.weights.copy(), person.target_g(t_global - start))
                settle_at = i + RECORD_TICKS // 4
                b_times.append(t_global)
                if progress is not None:
                    progress(k * duration + (i + 1) * dt, pours_n * duration)
                finished = robot.pour_finished(t_global, quiet)
            if not finished and i + 1 < ticks:
                sim_io.advance()                # the world moves on while the controller waits
            if pacer is not None:
                pacer.end()
            if finished:
                break
        world.pour.land_all()
        target = person.target_g(t_global - start)
        if pending is not None:
            _settle(pending, edges, mass_v, b_hist)
        conv = _convergence(np.array(mass_t), np.array(mass_v))
        results.append(PourResult(index=k, start_s=start, end_s=t_global, target_g=target,
                                  poured_g=1000.0 * world.pour.bowl_kg, spill_g=1000.0 * world.pour.spill_kg,
                                  interaction_s=interaction, human_work_j=work,
                                  convergence_s=None if conv is None else conv - start, finished=finished))
        if stopped:
            break
    return EpisodeResult(scenario=s, pours=results, trace=trace, belief_times=np.array(b_times),
                         belief_hist=np.array(b_hist), belief_edges=edges, robot=robot, world=world,
                         wall_s=time.perf_counter() - wall0,
                         extra={"stalls": stalls.episodes, "realtime": None if pacer is None else pacer.summary(),
                                "realtime_command_s": None if pacer is None else list(pacer.command_s)})


def _settle(pending: tuple[np.ndarray, np.ndarray, float], edges: np.ndarray, mass_v: list[float],
            hist: list[np.ndarray]) -> None:
    """What a belief record shows: the mass within 5 % of the person's target then, and the histogram. The
    loop copies the belief's beta and weights at the record's tick (~10 us for 5000 particles) and calls this
    (~150 us) a quarter of the way to the next record or later, on a tick that neither asks the planner for a
    plan (~300-400 us of a paced loop after the command) nor follows one that did: a paced run's requests can
    fall on the tick before a record, and the two in a row had made the next tick miss its deadline (12 of 29
    misses in one default run, session 22). One record waits at a time: memory O(particles)."""
    beta, weights, target = pending
    mass_v.append(mass_within(beta, weights, target, 0.05))
    hist.append(_histogram(beta, weights, edges))


def _histogram(beta: np.ndarray, weights: np.ndarray, edges: np.ndarray) -> np.ndarray:
    h, _ = np.histogram(np.clip(beta, edges[0], edges[-1]), bins=edges, weights=weights)
    return h

