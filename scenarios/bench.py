"""``pour bench``: timing of the hot paths, median/p95/p99 after a warm-up (mink-style rows).

- qp:     one control step (kinematics + QP build/update + solve) along a pouring-like motion (a
          tilt sweep with a lateral wobble), for the persistent OSQP workspace (C API, hot start: the
          default), the same through OSQP's Python bindings, daqp via qpsolvers, and pink's solve_ik
          with daqp on the same model and targets (pink tracks the twist as a moving frame target; it
          has its own limits, not our acceleration and speed limits); plus the OSQP path on a motion
          pushed 20x over the limits a third of the time. Each row says how much faster than pink.
- belief: one particle update vs particle count (10^2 .. 10^6).
- mpc:    one full replan (all candidates) for sqpmethod+qrqp (interpreted and compiled to C) and ipopt on a set of beliefs,
          with MPCParams' defaults (the baselines' planner); `_ours`: interpreted with ours' resolved parameters.
- tick:   the robot's whole control tick in the default scenario's closed loop, with and without a
          replan in it.
- granular: the particle check of the reduced granular model (not part of ``all``).
- study:  study throughput on the process pool with 1 and 2 workers (not part of ``all``; ``--steps`` is
          the number of people).
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np


def _stats(name: str, samples_s: list[float], **extra) -> dict:
    us = np.array(samples_s) * 1e6
    return {"name": name, "median_us": round(float(np.median(us)), 2), "p95_us": round(float(np.percentile(us, 95)), 2),
            "p99_us": round(float(np.percentile(us, 99)), 2), "n": int(len(us)), **extra}


def _time(fn: Callable[[int], None], n: int, warmup: int = 50) -> list[float]:
    for i in range(warmup):
        fn(i)
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        fn(i)
        out.append(time.perf_counter() - t0)
    return out


def machine() -> dict:
    return {"python": platform.python_version(), "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(), "system": platform.system()}


def _qp_twist(i: int, saturating: bool, rng: np.random.Generator | None = None) -> np.ndarray:
    """The benchmark motion: a tilt sweep with a lateral wobble; ``saturating`` pushes it 20x over the
    limits for a third of the time (as a hard shove would), so the QP's active set keeps changing."""
    t = i * 0.001
    twist = np.array([0.0, 0.02 * np.sin(3 * t), 0.0, 0.5 * np.sin(0.5 * t), 0.0, 0.0])
    if saturating and i % 300 > 200:
        twist = twist * 20 + rng.normal(0, 0.1, 6)
    return twist


def bench_qp(steps: int) -> list[dict]:
    from control.osqp_path import OsqpSettings
    from control.robot_model import RobotModel, ToolMount, panda_urdf_path
    from control.wbqp import QPParams, WholeBodyQP
    from sim.cup import CupGeometry
    from sim.scene import SceneLayout

    layout = SceneLayout(cup=CupGeometry())
    model = RobotModel(panda_urdf_path(), ToolMount(layout.mount_rotation, layout.cup.lip_in_cup()))
    home = np.array(layout.home_q)
    variants = (("qp_step_osqp", QPParams(), False),
                ("qp_step_osqp_bindings", QPParams(osqp=OsqpSettings(use_c_api=False)), False),
                ("qp_step_daqp", QPParams(backend="daqp"), False),
                ("qp_step_osqp_saturating", QPParams(), True))
    rows = []
    for name, params, saturating in variants:
        qp = WholeBodyQP(model.q_min, model.q_max, model.dq_max, model.ddq_max, home, params)
        q = home.copy()
        rng = np.random.default_rng(0)

        def step(i: int) -> None:
            nonlocal q
            kin = model.kinematics(q)
            res = qp.solve(q, kin.jacobian, _qp_twist(i, saturating, rng), 0.001, cup_rot=kin.cup_rot)
            q = q + res.dq * 0.001

        times = _time(step, steps)
        extra = {"fallbacks": qp.stats.fallbacks}
        if params.backend == "osqp":
            ticks = qp.osqp.hot_started + qp.osqp.searches
            extra.update(c_api=qp.osqp.uses_c_api, hot_start_share=round(qp.osqp.hot_started / max(ticks, 1), 4),
                         searches=qp.osqp.searches, admm_answers=qp.osqp.admm_answers)
        rows.append(_stats(name, times, **extra))
    rows.append(_bench_pink(model, home, steps))
    pink = rows[-1]["median_us"]
    for r in rows[:-1]:
        r["x_faster_than_pink"] = round(pink / r["median_us"], 2)
    return rows


def _bench_pink(model, home: np.ndarray, steps: int) -> dict:
    """pink's solve_ik (daqp) on the same Panda + lip frame, tracking the same twist as a moving frame target."""
    import pink
    import pinocchio as pin
    from pink.tasks import FrameTask, PostureTask

    conf = pink.Configuration(model.model, model.model.createData(), home.copy())
    task = FrameTask("cup_lip", position_cost=1.0, orientation_cost=0.3)
    posture = PostureTask(cost=1e-3)
    posture.set_target(home)
    dt = 0.001

    def step(i: int) -> None:
        twist = _qp_twist(i, False)
        pose = conf.get_transform_frame_to_world("cup_lip")
        task.set_target(pin.SE3(pin.exp3(twist[3:] * dt) @ pose.rotation, pose.translation + twist[:3] * dt))
        v = pink.solve_ik(conf, [task, posture], dt, solver="daqp")
        conf.integrate_inplace(v, dt)

    return _stats("qp_step_pink_daqp", _time(step, steps))


def bench_belief(steps: int) -> list[dict]:
    """One Bayes update (kernel + product + normalise + ESS, resampling included when ESS < N/2) cycling
    more/less/resume at 100-150 g poured; the exact grid (float64, log domain) at 2001 points for scale."""
    from belief.kernels import kernel_for
    from belief.observation import SigmoidGapModel
    from belief.particles import GridBelief, ParticleBelief

    model = SigmoidGapModel()
    actions = ("more", "less", "resume")
    rows = []
    for n in (100, 1000, 10_000, 100_000, 1_000_000):
        b = ParticleBelief(50.0, 350.0, n, np.random.default_rng(0))
        k = max(20, min(steps, 2_000_000 // n))
        times = _time(lambda i: b.update(model, actions[i % 3], 100.0 + i % 50), k, warmup=5)
        rows.append(_stats(f"belief_update_{n}", times, particles=n, resamples=b.resamples,
                           kernel=type(kernel_for(model, 1)).__name__))
    g = GridBelief(50.0, 350.0, 2001)
    rows.append(_stats("grid_update_2001", _time(lambda i: g.update(model, actions[i % 3], 100.0 + i % 50),
                                                 min(steps, 2000)), particles=2001, kernel="exact float64"))
    return rows


def bench_mpc(steps: int) -> list[dict]:
    import dataclasses

    from belief.particles import GridBelief, ParticleBelief
    from planner.api import Observation, Planner
    from planner.mpc import MPCParams
    from scenarios.robot import RobotConfig, mpc_params
    from scenarios.runner import robot_pour_model
    from scenarios.schema import default_scenario_path, load
    from sim.cup import CupGeometry

    pm = robot_pour_model(load(default_scenario_path()), CupGeometry())
    rng = np.random.default_rng(0)
    rows = []

    ours = mpc_params(RobotConfig())          # ours: push price, 2 g/s floor, expected stop; compiled by default
    setups = {"mpc_replan_sqpmethod": MPCParams(), "mpc_replan_sqpmethod_compiled": MPCParams(compiled=True),
              "mpc_replan_ipopt": MPCParams(solver="ipopt"),
              "mpc_replan_sqpmethod_ours": ours,
              "mpc_replan_sqpmethod_ours_interpreted": dataclasses.replace(ours, compiled=False)}
    for name, params in setups.items():
        planner = Planner(pm, params)
        beliefs = [ParticleBelief(50, 350, 500, rng) for _ in range(4)]
        obs = [Observation(0.0, x, 400.0 - x, tilt) for x, tilt in ((0.0, 0.0), (40.0, 1.5), (90.0, 1.6), (130.0, 1.0))]
        n = max(20, min(steps, 300))
        times = _time(lambda i: planner.plan(beliefs[i % 4], obs[i % 4]), n, warmup=8)
        rows.append(_stats(name, times, compiled=planner.mpc.compiled,
                           failures=planner.mpc.stats.failures,
                           gap_pct_max=round(_optimality_gap(planner, GridBelief), 3)))
    return rows


def _optimality_gap(planner, grid_belief) -> float:
    """Largest relative gap (%) of the tilt-pour NLP against a 91 x 126 grid over its two parameters,
    on narrow, wide and bimodal beliefs from two starting states."""
    worst = 0.0
    for centers, width in (((160.0,), 5.0), ((200.0,), 60.0), ((120.0, 260.0), 8.0)):
        b = grid_belief(50.0, 350.0, 1501)
        b.logw = np.log(sum(np.exp(-0.5 * ((b.beta - c) / width) ** 2) for c in centers) + 1e-300)
        b.logw -= np.log(np.exp(b.logw).sum())
        for x0, tilt in ((0.0, 0.0), (60.0, 1.5)):
            from planner.api import Observation

            planner.plan(b, Observation(0.0, x0, 400.0 - x0, tilt))
            pts, w = b.compressed(planner.mpc.K)
            p = planner.mpc.tilt_parameters(x0, 400.0 - x0, tilt, pts, w)
            cand = planner.mpc.plan_tilt_pour(p)
            d, t = np.meshgrid(np.linspace(0, planner.mpc.tilt_ubx[0], 91),
                               np.linspace(0, planner.mpc.tilt_ubx[1], 126))
            z = np.vstack([d.ravel(), t.ravel()])
            import casadi as ca

            cols = ca.repmat(ca.DM(p), 1, z.shape[1])
            cost = np.asarray(planner.mpc.tilt_cost.map(z.shape[1])(z, cols)[0]).ravel()
            rate = np.asarray(planner.mpc.tilt_rate.map(z.shape[1])(z, cols)).ravel()
            best = float(np.min(cost[rate <= float(p[4]) + 1e-9]))
            worst = max(worst, 100.0 * (cand.cost - best) / max(best, 1e-12))
    return worst


def bench_granular(steps: int) -> list[dict]:
    """The high-fidelity check (sim.granular_check): one run of ~300 MuJoCo spheres poured from the cup,
    about a minute. Timing row = one MuJoCo step of the particle scene; the comparison as extra keys."""
    import mujoco

    from sim.granular_check import GranularSetup, build_scene, compare

    model, _, _ = build_scene(GranularSetup())
    data = mujoco.MjData(model)
    for _ in range(300):                         # let the pile form, so contacts are realistic
        mujoco.mj_step(model, data)
    row = _stats("granular_mujoco_step", _time(lambda i: mujoco.mj_step(model, data), min(steps, 200), warmup=5))
    row.update(compare(GranularSetup()))
    print("granular check:", json.dumps({k: v for k, v in row.items() if not k.endswith("_us")}))
    return [row]


def bench_tick(steps: int) -> list[dict]:
    """The robot's whole 1 kHz tick (``RobotStack.tick``: F/T compensation, admittance, classifier,
    belief update on a push, plan swap, QP, feed-forward torque) in the default scenario's closed loop,
    with the world stepped between ticks but not timed, for both planners. Lockstep: a replan runs inside
    its tick (reported apart). Async: the planner is in its own process; every tick is reported, and the
    ticks that asked for a plan or swapped a plan in apart; the belief's update on a push, the request and
    the answer's receipt run after the tick's command (``RobotStack.after_tick``, off the deadline), timed
    apart (see benchmarks/README.md). Each loop's readings are then fed to a fresh stack with no world
    stepped (``ReplayIO``: the tick as a controller runs it, with only the replay's reads and writes between
    ticks), reported as ``*_replayed``; always after the world's loop, so a drifting machine's phase can
    differ between the two (benchmarks/between_ticks.py interleaves its cases)."""
    rows = _tick_rows("lockstep", steps)
    rows += _tick_rows("async", steps)
    return rows


@dataclass
class _TickTimes:
    """One driven loop's tick and after_tick times (s), by kind of tick."""

    plain: list = field(default_factory=list)        # neither asked for a plan nor swapped one in
    replan: list = field(default_factory=list)       # asked for a plan
    arrived: list = field(default_factory=list)      # swapped a plan in
    every: list = field(default_factory=list)
    sent: list = field(default_factory=list)         # after_tick of the ticks that asked
    after: list = field(default_factory=list)
    between: list = field(default_factory=list)      # what ran before each read (``_drive``'s ``between``)


def _drive(planner: str, steps: int, io: Callable[[object], object],
           between: Callable[[object, int], None] | None = None) -> _TickTimes:
    """Build the default scenario's stack and run ``steps`` ticks through ``io`` (scenarios.robot_io), timing
    each tick and its after_tick, not the read or the write: a ``SimIO`` steps the world between ticks (in
    its read), a ``ReplayIO`` only hands back a recording's frames (three array copies) and compares the
    commands (the world is built, ~6 ms, and never stepped). ``io`` is a function of the world built, so
    that a SimIO wraps this stack's own world. ``between(world, k)``, if given, runs before the k-th read
    (timed apart: benchmarks/between_ticks.py)."""
    from scenarios.pacing import hold_gc, release_gc
    from scenarios.robot_io import command_of
    from scenarios.runner import build
    from scenarios.schema import default_scenario_path, load

    world, robot, _ = build(load(default_scenario_path()).replace("robot", planner=planner))
    out = _TickTimes()
    gc_was_enabled = None
    try:
        io = io(world)
        gc_was_enabled, _ = hold_gc()            # as a paced run holds it (scenarios.pacing)
        for k in range(steps):
            if between is not None:
                t0 = time.perf_counter()
                between(world, k)
                out.between.append(time.perf_counter() - t0)
            f = io.read()
            before, plan = robot.counters.replans, robot.plan
            t0 = time.perf_counter()
            info = robot.tick(f.t, f.q, f.dq, f.ft, f.scale_g)
            t1 = time.perf_counter()
            robot.after_tick()
            out.after.append(time.perf_counter() - t1)
            dt = t1 - t0
            out.every.append(dt)
            if robot.counters.replans > before:
                out.replan.append(dt)
                out.sent.append(out.after[-1])
            elif robot.plan is not plan:
                out.arrived.append(dt)
            else:
                out.plain.append(dt)
            io.write(command_of(robot, info))
    finally:
        if gc_was_enabled is not None:
            release_gc(gc_was_enabled)
        robot.close()
    return out


def _tick_rows(planner: str, steps: int) -> list[dict]:
    from scenarios.robot_io import Recording, RecordingIO, ReplayIO, SimIO

    recording = Recording()
    world_run = _drive(planner, steps, lambda world: RecordingIO(SimIO(world), recording))
    replay = ReplayIO(recording)
    replayed = _drive(planner, steps, lambda world: replay)
    skip = min(200, len(world_run.plain) // 4)   # the first ticks load numba's cache and set up OSQP
    if planner == "lockstep":
        # the replay is the same loop (lockstep is deterministic): its commands equal the world run's
        same = replay.reproduced
        rows = [_stats("robot_tick_no_replan", world_run.plain[skip:]),
                _stats("robot_tick_no_replan_replayed", replayed.plain[skip:], commands_identical=same)]
        if len(world_run.replan) > 1:            # the first replan builds and warms the NLPs
            rows.append(_stats("robot_tick_with_replan", world_run.replan[1:]))
    else:
        rows = [_stats("robot_tick_async_all", world_run.every[skip:]),
                _stats("robot_tick_async_all_replayed", replayed.every[skip:]),
                _stats("robot_tick_async_plain", world_run.plain[skip:]),
                _stats("robot_after_tick_async_all", world_run.after[skip:])]
        if world_run.replan:
            rows.append(_stats("robot_tick_async_sends", world_run.replan))
            rows.append(_stats("robot_after_tick_async_sends", world_run.sent))
        if world_run.arrived:
            rows.append(_stats("robot_tick_async_swaps", world_run.arrived))
    return [{**row, "gc": "held"} for row in rows]


def bench_realtime(runs: int) -> list[dict]:
    """``runs`` paced real-time runs of the default scenario (``pour run --realtime``: 1 kHz against the wall
    clock, the planner in its own process), one after the other. One row: the time from each tick's start
    to its command (pooled over the runs), with each run's deadline misses, its miss share, the largest
    lateness, the loop's median, and what the person pushed and the pour's error."""
    from scenarios.runner import run_episode
    from scenarios.schema import default_scenario_path, load
    from scenarios.summary import summarise

    s = load(default_scenario_path()).replace("robot", planner="async")
    per_run, command_s = [], []
    for _ in range(runs):
        res = run_episode(s, realtime=True)
        rt, summary = res.extra["realtime"], summarise(res)
        per_run.append({"ticks": rt["ticks"], "misses": rt["deadline_misses"], "miss_share": rt["miss_share"],
                        "max_late_ms": rt["max_late_ms"], "loop_median_us": rt["loop_median_us"],
                        "robot_tick_median_us": rt["robot_tick_median_us"],
                        "interaction_s": summary["interaction_s"], "rel_error": summary["rel_error"]})
        command_s += res.extra["realtime_command_s"]
    shares = [r["miss_share"] for r in per_run]
    return [_stats("realtime_command", command_s, runs=per_run, miss_share_max=max(shares),
                   miss_share_median=float(np.median(shares)))]


BENCH_STUDY = """
[study]
name = "bench-study"
base = "rice_150g"
people = {people}
seed = 5
[policies]
belief_mpc = {{}}
admittance_only = {{}}
[base]
duration_s = 20.0
[base.robot]
particles = 2000
[vary]
"person.target_g" = {{ dist = "uniform", lo = 60.0, hi = 200.0 }}
"""


def bench_study(people: int) -> list[dict]:
    """Study throughput on the process pool: simulated seconds per wall second per worker with 1 and 2
    workers on the same small study (people x {belief_mpc, admittance_only}, 20 s pours), and the
    speed-up from 1 to 2 workers. Each row's median_us is the median wall time of one run."""
    import tempfile
    import tomllib
    from pathlib import Path

    from scenarios.ledger import Ledger
    from scenarios.study_run import run_study
    from scenarios.study_spec import parse

    text = BENCH_STUDY.format(people=people)
    spec = parse(tomllib.loads(text), "<bench study>", text)
    rows, walls = [], {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            res = run_study(spec, Path(tmp), workers=workers)
            with Ledger(tmp) as ledger:
                done = [r for r in ledger.rows() if r.status == "done"]
            sim_s = sum(r.summary["task_s"] for r in done)
            walls[workers] = res.wall_s
            rows.append(_stats(f"study_run_wall_{workers}_worker", [r.wall_s for r in done],
                               sim_s_per_wall_s_per_worker=round(sim_s / res.wall_s / workers, 3),
                               study_wall_s=round(res.wall_s, 2), runs=len(done)))
    rows[-1]["speedup_1_to_2_workers"] = round(walls[1] / walls[2], 3)
    return rows


BENCHES = {"qp": (bench_qp, 3000), "tick": (bench_tick, 15000), "belief": (bench_belief, 500), "mpc": (bench_mpc, 200),
           "granular": (bench_granular, 200), "study": (bench_study, 4), "realtime": (bench_realtime, 3)}


def run(which: str, steps: int | None = None) -> list[dict]:
    """One benchmark, or all of them except the minute-long ones (granular, study, realtime)."""
    names = [b for b in BENCHES if b not in ("granular", "study", "realtime")] if which == "all" else [which]
    rows = []
    for name in names:
        fn, default = BENCHES[name]
        rows += fn(steps or default)
    return rows


def print_table(rows: list[dict]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="pour bench")
    vs_pink = any("x_faster_than_pink" in r for r in rows)
    for col in ("name", "median_us", "p95_us", "p99_us", "n") + (("x faster than pink",) if vs_pink else ()):
        table.add_column(col, justify="right" if col != "name" else "left")
    for r in rows:
        cells = [r["name"], f"{r['median_us']:.1f}", f"{r['p95_us']:.1f}", f"{r['p99_us']:.1f}", str(r["n"])]
        if vs_pink:
            cells.append(f"{r['x_faster_than_pink']:.1f}" if "x_faster_than_pink" in r else "")
        table.add_row(*cells)
    Console().print(table)
    for r in rows:
        for k, run in enumerate(r.get("runs", []) if r["name"] == "realtime_command" else []):
            print(f"paced run {k + 1}: {run['misses']} of {run['ticks']} commands late ({100 * run['miss_share']:.3f} %), "
                  f"largest {run['max_late_ms']} ms, loop {run['loop_median_us']} us median, pushed "
                  f"{run['interaction_s']} s, error {100 * run['rel_error']:.2f} %")
        if "sim_s_per_wall_s_per_worker" in r:
            extra = f", speed-up 1 -> 2 workers x{r['speedup_1_to_2_workers']}" if "speedup_1_to_2_workers" in r else ""
            print(f"{r['name']}: {r['runs']} runs in {r['study_wall_s']} s, "
                  f"{r['sim_s_per_wall_s_per_worker']} simulated s per wall s per worker{extra}")


def compare(old: list[dict], new: list[dict], threshold: float = 0.10) -> list[dict]:
    """Rows present in both runs with the new/old ratio of median and p99; ``regressed`` when the
    median got slower by more than ``threshold`` (a fraction)."""
    before = {r["name"]: r for r in old}
    out = []
    for r in new:
        if r["name"] not in before:
            continue
        b = before[r["name"]]
        ratio = r["median_us"] / b["median_us"] if b["median_us"] else float("inf")
        out.append({"name": r["name"], "old_median_us": b["median_us"], "new_median_us": r["median_us"],
                    "median_ratio": round(ratio, 3),
                    "p99_ratio": round(r["p99_us"] / b["p99_us"], 3) if b["p99_us"] else float("inf"),
                    "regressed": ratio > 1.0 + threshold})
    return out


def print_compare(rows: list[dict]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="pour bench compare (new / old)")
    for col in ("name", "old median_us", "new median_us", "median x", "p99 x", ""):
        table.add_column(col, justify="left" if col == "name" else "right")
    for r in rows:
        table.add_row(r["name"], f"{r['old_median_us']:.1f}", f"{r['new_median_us']:.1f}", f"{r['median_ratio']:.2f}",
                      f"{r['p99_ratio']:.2f}", "slower" if r["regressed"] else "")
    Console().print(table)
